"""Runtime wiring for ``hil record``: devices -> taps -> MCAP, simulators when configured.

Composition only. The config's device tables (``[encoders]``, ``[ultrasound]``: every kind
registered in :mod:`hil.devices`) say which transports to open (a CAN config string or
``sim:slcan`` / ``sim:virtual``; a serial port path or URL, or ``sim:pty``); the simulators
come from :mod:`hil_mocks.sim.rig`, transports from :mod:`drivers.transport` with a
:class:`logs.taps.RecorderTap` (raw ``/can/rx``, ``/can/tx``, ``/ultrasound/serial/rx``), and
each device's decoded events go to its topics (``/odometry/wheels``, ``/ultrasound/range``)
through the device kind's own conversion. Health counters (and the simulators' injected-fault
counts) go to ``/diagnostics`` as JSON in a ``foxglove.Log`` every ``diagnostics_interval_s``,
at level WARNING once any device counts a fault.

A device whose transport cannot be opened at start is an error (:class:`DeviceMissingError`,
one line naming it) unless its table says ``optional = true``: then it starts closed, its driver
logs one warning and retries with back-off.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

from foxglove_schemas_protobuf.Log_pb2 import Log

from drivers.device import Device, DeviceHealth
from drivers.errors import DeviceMissingError, TransportError
from hil.config import ConfigFileError
from hil.devices import DEVICE_KINDS, DeviceContext, DeviceKind
from hil_base.checks import Real
from hil_base.clock import Clock, SystemClock
from hil_base.ratelimit import RateLimitedLog
from hil_mocks.sim.rig import SimRig
from logs import Recorder
from logs.recorder import MessageListener
from logs.taps import RecorderTap

LOG = logging.getLogger(__name__)

BASE_KEYS = {"record", "sim"}
RECORD_KEYS = {"duration_s", "diagnostics_interval_s", "progress_interval_s"}
DRAIN_QUIET_S = 0.2  # after the simulators stop: drivers idle this long = all read
DRAIN_MAX_S = 3.0
WRITE_ERROR_LOG_INTERVAL_S = 10.0  # at most one log line per failing topic and interval


def _table(cfg: Mapping[str, Any], key: str, known: set[str] | None = None) -> dict[str, Any]:
    value = cfg.get(key, {})
    if not isinstance(value, Mapping):
        raise ConfigFileError(f"[{key}] must be a table")
    if known is not None and set(value) - known:
        raise ConfigFileError(f"unknown keys in [{key}]: {sorted(set(value) - known)}")
    return dict(value)


def _seconds(rec: Mapping[str, Any], key: str, default: float | None) -> float | None:
    value = rec.get(key, default)
    rule = Real("s", gt=0, optional=default is None)
    try:
        out: float | None = rule.check(value)
    except ValueError as exc:
        raise ConfigFileError(f"[record] {key} must be {exc}, got {value!r}") from None
    return out


@dataclass(frozen=True)
class RecordPlan:
    """The checked config of one recording session: ``devices`` maps each enabled device
    table (``"encoders"``, ``"ultrasound"``, ...) to its table."""

    duration_s: float | None
    diagnostics_interval_s: float
    progress_interval_s: float
    sim: dict[str, Any]
    devices: dict[str, dict[str, Any]]

    @property
    def encoders(self) -> dict[str, Any] | None:
        return self.devices.get("encoders")

    @property
    def ultrasound(self) -> dict[str, Any] | None:
        return self.devices.get("ultrasound")

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> RecordPlan:
        known = BASE_KEYS | set(DEVICE_KINDS)
        unknown = set(cfg) - known
        if unknown:
            raise ConfigFileError(f"unknown config tables: {sorted(unknown)} (known: "
                                  f"{sorted(known)})")
        rec = _table(cfg, "record", RECORD_KEYS)
        devices: dict[str, dict[str, Any]] = {}
        for name, kind in DEVICE_KINDS.items():
            table = _table(cfg, name)
            enabled = table.get("enabled", bool(table))
            if not isinstance(enabled, bool):
                raise ConfigFileError(f"[{name}] enabled must be true or false, got {enabled!r}")
            if enabled:
                kind(table)  # every key checked now, before anything is opened
                devices[name] = table
        if not devices:
            tables = ", ".join(f"[{name}]" for name in DEVICE_KINDS)
            raise ConfigFileError(f"nothing to record: no device table ({tables})")
        diag = _seconds(rec, "diagnostics_interval_s", 1.0)
        progress = _seconds(rec, "progress_interval_s", 0.5)
        assert diag is not None and progress is not None
        return cls(
            duration_s=_seconds(rec, "duration_s", None),
            diagnostics_interval_s=diag,
            progress_interval_s=progress,
            sim=_table(cfg, "sim"),
            devices=devices,
        )


class RecordSession:
    """Devices live to MCAP. Context manager; :meth:`close` is idempotent and loses nothing
    already received (drivers stopped first, then the simulators, then the recorder)."""

    #: the ``name`` of the ``/diagnostics`` log messages
    diagnostics_name = "hil.record"

    def __init__(self, plan: RecordPlan, out_path: str | Path, *,
                 clock: Clock | None = None, metadata: Mapping[str, str] | None = None,
                 rig_factory: Callable[[int], SimRig] | None = None) -> None:
        """``metadata``: the log's ``hil.recorder`` metadata; ``rig_factory(start_ns)``: makes
        the simulators' rig instead of the ``[sim]`` table's (``hil run`` on a field world)."""
        self.plan = plan
        self.metadata = dict(metadata or {})
        self.rig_factory = rig_factory
        self.out_path = Path(out_path)
        self.clock = clock or SystemClock()
        self._lock = threading.Lock()
        self.kinds: list[DeviceKind[Any]] = [DEVICE_KINDS[name](table)
                                             for name, table in plan.devices.items()]
        self._labels: dict[str, str] = {}
        for kind in self.kinds:
            self._labels.update(kind.topics)
        #: messages written per label ("odometry", "ranges", ...), diagnostics, write errors
        self.counts: dict[str, int] = dict.fromkeys(
            [*self._labels.values(), "diagnostics", "write_errors"], 0)
        self.recorder: Recorder | None = None
        self.tap: RecorderTap | None = None
        self.rig: SimRig | None = None
        #: health key ("encoders", "rangefinder", ...) -> driver
        self.devices: dict[str, Device] = {}
        self._write_log = RateLimitedLog(LOG, WRITE_ERROR_LOG_INTERVAL_S)
        self._closed = False
        #: called with every message the recorder writes (:meth:`logs.Recorder.add_listener`;
        #: ``--live-view``: :class:`hil.live_view.FoxgloveLiveView`)
        self.message_listeners: list[MessageListener] = []

    def device(self, health_key: str) -> Device | None:
        return self.devices.get(health_key)

    # ---------------------------------------------------------------------------- open
    def open(self) -> RecordSession:
        try:
            self._open()
        except BaseException:
            self.close()
            raise
        return self

    def _open(self) -> None:
        simulated = [kind for kind in self.kinds if kind.simulated]
        if simulated:
            if self.rig_factory is not None:
                self.rig = self.rig_factory(self.clock.now_ns())
            else:
                self.rig = SimRig(self.plan.sim, start_ns=self.clock.now_ns(),
                                  encoder_backend=None)
            for kind in simulated:
                kind.attach_simulator(self.rig)
        self.out_path.parent.mkdir(parents=True, exist_ok=True)
        self.recorder = Recorder(self.out_path, overwrite=True, metadata=self.metadata or None)
        for listener in self.message_listeners:
            self.recorder.add_listener(listener)
        self.tap = RecorderTap(self.recorder, clock=self.clock)
        ctx = DeviceContext(clock=self.clock, tap=self.tap, publish=self.publish, rig=self.rig)
        for kind in self.kinds:
            transport: Any = None
            if not kind.optional:
                try:
                    transport = kind.open_transport(ctx)
                except TransportError as exc:
                    raise DeviceMissingError(
                        f"[{kind.table}] {exc} (set optional = true in [{kind.table}] to "
                        "record without it)") from exc
            driver = kind.build(ctx, transport)
            self.devices[kind.health_key] = driver
            driver.start()
        if self.rig is not None:
            self._start_rig()  # after the drivers opened their ports: nothing sent into the void

    def _start_rig(self) -> None:
        assert self.rig is not None
        self.rig.start()

    # -------------------------------------------------------------------------- events
    def publish(self, topic: str, message: Any, *, log_time_ns: int,
                publish_time_ns: int | None = None) -> bool:
        """Write one decoded message; a failure is counted and logged (rate-limited)."""
        rec = self.recorder
        if rec is None:
            return False
        try:
            rec.write(topic, message, log_time_ns=log_time_ns, publish_time_ns=publish_time_ns)
        except Exception as exc:
            with self._lock:
                self.counts["write_errors"] += 1
                total = self.counts["write_errors"]
            self._write_log.log(logging.WARNING, (topic, type(exc)),
                                "cannot write %s (%d write errors so far): %s: %s", topic, total,
                                type(exc).__name__, exc)
            return False
        label = self._labels.get(topic)
        if label is not None:
            with self._lock:
                self.counts[label] += 1
        return True

    # ----------------------------------------------------------------------- reporting
    def _snapshots(self) -> dict[str, DeviceHealth]:
        return {key: drv.health() for key, drv in self.devices.items()}

    def health(self, snapshots: Mapping[str, DeviceHealth] | None = None) -> dict[str, Any]:
        with self._lock:
            out: dict[str, Any] = {"session": dict(self.counts)}
        for key, snap in (snapshots if snapshots is not None else self._snapshots()).items():
            out[key] = snap.as_dict()
        if self.tap is not None:
            out["tap"] = {"frames": self.tap.frames, "chunks": self.tap.chunks,
                          "errors": self.tap.errors}
        if self.rig is not None:
            out["injected_faults"] = self.rig.fault_counts()
            if self.rig.runner.error is not None:
                out["simulator_error"] = repr(self.rig.runner.error)
        return out

    def fault_count(self) -> int:
        """Faults counted by all devices (their own definition of a fault)."""
        return sum(snap.fault_count() for snap in self._snapshots().values())

    def write_diagnostics(self) -> None:
        now = self.clock.now_ns()
        snapshots = self._snapshots()
        report = self.health(snapshots)
        bad = sum(snap.fault_count() for snap in snapshots.values())
        log = Log(level=Log.Level.WARNING if bad else Log.Level.INFO,
                  message=json.dumps(report, sort_keys=True, default=str),
                  name=self.diagnostics_name)
        log.timestamp.FromNanoseconds(now)
        if self.publish("/diagnostics", log, log_time_ns=now):
            with self._lock:
                self.counts["diagnostics"] += 1

    def check_output(self) -> None:
        """Raise the recorder's first failed write (an OSError: a full disk, a removed drive):
        nothing recorded after it would reach the log."""
        rec = self.recorder
        if rec is not None and rec.failure is not None:
            raise rec.failure

    # -------------------------------------------------------------------------- close
    def _progress_marks(self) -> tuple[int, ...]:
        return tuple(drv.health().activity() for drv in self.devices.values())

    def _drain(self) -> None:
        """Wait until the drivers read nothing new for ``DRAIN_QUIET_S`` (at most DRAIN_MAX_S)."""
        deadline = time.monotonic() + DRAIN_MAX_S
        marks = self._progress_marks()
        quiet_since = time.monotonic()
        while time.monotonic() < deadline:
            time.sleep(0.02)
            now_marks = self._progress_marks()
            if now_marks != marks:
                marks, quiet_since = now_marks, time.monotonic()
            elif time.monotonic() - quiet_since >= DRAIN_QUIET_S:
                return

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self.rig is not None:
            self.rig.runner.stop()  # no new data; then let the drivers drain what is in flight
            self._drain()
        for drv in self.devices.values():
            drv.stop()
        if self.recorder is not None and not self.recorder.closed:
            self.write_diagnostics()  # final counters
        for drv in self.devices.values():
            drv.shutdown()
        if self.rig is not None:
            self.rig.close()
        if self.recorder is not None:
            self.recorder.close()

    def __enter__(self) -> RecordSession:
        return self.open()

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
