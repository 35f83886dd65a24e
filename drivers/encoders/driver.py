"""Wheel-encoder driver: CAN frames in, odometry events out, bus health counted.

Public API (stable)::

    EncoderDriverConfig(geometry, dbc_path=None, mapping=None, max_gap_s=0.5,
                        nominal_period_s=None, max_frame_age_s=None, max_consecutive_errors=3,
                        reopen_initial_s=0.1, reopen_max_s=5.0, set_bus_filters=True,
                        max_wheel_speed_mps=1.0, bridge_heading_psd_rad2ps=0.5)
    EncoderDriverConfig.from_config(config: Mapping) -> EncoderDriverConfig
    BusState(StrEnum): ACTIVE, PASSIVE, BUS_OFF, CLOSED; FrameSignal(Enum): NONE, BUS_OFF
    EncoderDriver(bus: can.BusABC | None, clock: Clock, config, *,
                  bus_factory: Callable[[], can.BusABC] | None = None,
                  on_event: Callable[[OdometryEvent], None] | None = None,
                  on_status: Callable[[EncoderStatus], None] | None = None)
        .configure() .activate() .deactivate() .shutdown()   # context manager: activate/shutdown
        .poll(timeout_s=0.0) -> list[OdometryEvent]          # deterministic, no thread
        .start() / .stop()                                   # receive thread for live use
        .health() -> EncoderHealth                           # snapshot for /diagnostics
    EncoderHealth.fault_count() / .activity() / .as_dict()   # drivers.device.DeviceHealth

The driver owns its bus: it shuts it down on ``shutdown()`` and when the bus fails. Faults:

- recoverable: ``can.CanOperationError`` / ``can.CanTimeoutError`` from ``recv`` (counted
  ``recv_errors``); ``max_consecutive_errors`` of them in a row are treated as fatal;
- fatal: bus-off (``bus.state == can.BusState.ERROR`` or a bus-off error frame), any other
  ``can.CanError`` / ``OSError`` from ``recv``: the bus is shut down and reopened with
  ``bus_factory`` after an exponential back-off measured on the injected clock
  (``reopen_initial_s``, doubling, capped at ``reopen_max_s``; reset once a frame decodes), by
  :class:`drivers.lifecycle.ReopeningDriver`; the odometry is told of the outage and bridges it
  from the board's absolute counters when it can (docs/drivers.md, "Outages");
- bad frames: checksum failures, undecodable frames, counter gaps, stale frames, error frames are
  counted, never raised.

Logging: a bus that goes down logs one WARNING line (its reason, the back-off); receive errors
that recover before becoming fatal log one rate-limited WARNING when the streak ends.

Error frames are classified after Linux ``include/uapi/linux/can/error.h``: class bit
``CAN_ERR_BUSOFF`` (0x40) = bus-off; ``CAN_ERR_CRTL`` (0x04) with data[1] bits
``RX_PASSIVE`` (0x10) / ``TX_PASSIVE`` (0x20) = error-passive.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, replace
from enum import Enum, StrEnum
from typing import Any

import can

from drivers.encoders.codec import BoardFrameDecoder, EncoderStatus
from drivers.encoders.mapping import DbcWheelDecoder, WheelSignalMapping
from drivers.encoders.odometry import (
    BRIDGE_HEADING_PSD,
    MAX_WHEEL_SPEED_MPS,
    DiffDriveGeometry,
    DiffDriveOdometry,
    OdometryEvent,
)
from drivers.encoders.samples import WheelFrameDecoder, WheelSample
from drivers.errors import ChecksumError, ConfigError, DecodeError
from drivers.lifecycle import ReopeningDriver, ReopenPolicy
from hil_base.checks import Flag, Integer, Nested, Real, Text, check_fields, rule
from hil_base.clock import Clock
from hil_base.ratelimit import RateLimitedLog

LOG = logging.getLogger(__name__)

CAN_ERR_CRTL = 0x00000004
CAN_ERR_BUSOFF = 0x00000040
CAN_ERR_CRTL_PASSIVE = 0x10 | 0x20  # RX_PASSIVE | TX_PASSIVE, data[1]
MAX_FRAMES_PER_POLL = 4096  # bound one poll so stop() and back-off stay responsive
RECOVERED_LOG_INTERVAL_S = 10.0  # at most one "receive errors, recovered" line per interval
BOARD_PERIOD_S = 0.01  # the built-in board sends ENCODER_TICKS at 100 Hz (encoders/codec.py)


class BusState(StrEnum):
    """The bus as the driver last saw it (``EncoderHealth.bus_state``)."""

    ACTIVE = "active"
    PASSIVE = "passive"
    BUS_OFF = "bus_off"
    CLOSED = "closed"


class FrameSignal(Enum):
    """What one received frame tells the receive loop about the bus."""

    NONE = "none"
    BUS_OFF = "bus_off"  # a bus-off error frame: the bus must be closed and reopened


_CONFIG_KEYS = frozenset({
    "geometry", "dbc", "mapping", "max_gap_s", "nominal_period_s", "max_frame_age_s",
    "max_consecutive_errors", "reopen_initial_s", "reopen_max_s", "set_bus_filters",
    "max_wheel_speed_mps", "bridge_heading_psd_rad2ps",
})


@dataclass(frozen=True, slots=True)
class EncoderDriverConfig:
    """Everything the encoder driver needs besides its bus and clock."""

    geometry: DiffDriveGeometry = rule(Nested(DiffDriveGeometry))
    dbc_path: str | None = rule(Text(optional=True), None)  # user DBC; None = the board
    mapping: WheelSignalMapping | None = rule(Nested(WheelSignalMapping, optional=True), None)
    #: longer silences are outages: bridged from the counters when trustworthy, else a resync
    max_gap_s: float = rule(Real("s", gt=0), 0.5)
    #: None: the DBC message's cycle time (board: 0.01 s); a DBC message without one: unknown,
    #: lost frames then counted from a rolling counter only
    nominal_period_s: float | None = rule(Real("s", gt=0, optional=True), None)
    #: frames older than this vs the clock are stale; None: no limit
    max_frame_age_s: float | None = rule(Real("s", gt=0, optional=True), None)
    max_consecutive_errors: int = rule(Integer(ge=1), 3)
    reopen_initial_s: float = rule(Real("s", gt=0), 0.1)
    reopen_max_s: float = rule(Real("s", gt=0), 5.0)
    set_bus_filters: bool = rule(Flag(), True)
    #: top wheel surface speed: bounds the travel an outage can hide (counter wrap rule)
    max_wheel_speed_mps: float = rule(Real("m/s", gt=0), MAX_WHEEL_SPEED_MPS)
    #: heading diffusion assumed over a bridged outage (covariance inflation)
    bridge_heading_psd_rad2ps: float = rule(Real("rad^2/s", ge=0), BRIDGE_HEADING_PSD)

    def __post_init__(self) -> None:
        check_fields(self, ConfigError, "encoder driver")
        if (self.mapping is None) != (self.dbc_path is None):
            raise ConfigError("a user DBC needs both 'dbc' and 'mapping'")
        if self.reopen_max_s < self.reopen_initial_s:
            raise ConfigError(f"encoder driver: reopen_max_s must be >= reopen_initial_s "
                              f"({self.reopen_initial_s} s), got {self.reopen_max_s} s")

    @property
    def reopen_policy(self) -> ReopenPolicy:
        return ReopenPolicy(self.reopen_initial_s, self.reopen_max_s)

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> EncoderDriverConfig:
        """Keys: geometry (table), dbc, mapping (table), and the optional fields by name;
        unknown keys are refused."""
        if "geometry" not in config:
            raise ConfigError("encoder config: missing table 'geometry'")
        unknown = set(config) - _CONFIG_KEYS
        if unknown:
            raise ConfigError(f"encoder config: unknown keys {sorted(unknown)} (known: "
                              f"{sorted(_CONFIG_KEYS)})")
        mapping = config.get("mapping")
        dbc = config.get("dbc")
        defaults = {f: getattr(_DEFAULTS, f) for f in (
            "max_gap_s", "nominal_period_s", "max_frame_age_s", "max_consecutive_errors",
            "reopen_initial_s", "reopen_max_s", "set_bus_filters", "max_wheel_speed_mps",
            "bridge_heading_psd_rad2ps")}
        if not isinstance(config["geometry"], Mapping):
            raise ConfigError("encoder config: 'geometry' must be a table")
        if mapping is not None and not isinstance(mapping, Mapping):
            raise ConfigError("encoder config: 'mapping' must be a table")
        return cls(
            geometry=DiffDriveGeometry.from_config(config["geometry"]),
            dbc_path=dbc,
            mapping=WheelSignalMapping.from_config(mapping) if mapping else None,
            **{k: config.get(k, v) for k, v in defaults.items()},
        )


_DEFAULTS = EncoderDriverConfig(geometry=DiffDriveGeometry(wheel_radius_m=1.0, track_width_m=1.0))


@dataclass(frozen=True, slots=True)
class EncoderHealth:
    """Counters and bus state at one instant (for /diagnostics)."""

    frames: int
    decoded: int
    events: int
    checksum_failures: int
    decode_errors: int
    counter_gaps: int
    duplicates: int
    stale: int
    resyncs: int
    ignored: int
    error_frames: int
    error_passive_frames: int
    bus_off_events: int
    recv_errors: int
    fatal_errors: int
    reopen_count: int
    reopen_failures: int
    board_fault_frames: int
    callback_errors: int
    loop_errors: int
    bus_state: BusState
    board_status: EncoderStatus | None
    outages: int = 0
    bridged_outages: int = 0

    def fault_count(self) -> int:
        """Checksum failures, undecodable frames, frames lost (counter gaps), receive errors."""
        return self.checksum_failures + self.decode_errors + self.counter_gaps + self.recv_errors

    def frame_error_count(self) -> int:
        """Checksum failures, decode errors and counter gaps (``WheelOdometry.error_count``)."""
        return self.checksum_failures + self.decode_errors + self.counter_gaps

    def activity(self) -> int:
        return self.frames

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(slots=True)
class EncoderCounters:
    """The driver's own counts (odometry and bus counts are kept where they happen)."""

    frames: int = 0
    decoded: int = 0
    events: int = 0
    checksum_failures: int = 0
    decode_errors: int = 0
    stale_age: int = 0  #: frames older than max_frame_age_s
    ignored: int = 0
    error_frames: int = 0
    error_passive_frames: int = 0
    bus_off_events: int = 0
    recv_errors: int = 0
    board_fault_frames: int = 0
    callback_errors: int = 0


class EncoderDriver(ReopeningDriver[OdometryEvent, can.BusABC]):
    """Reads wheel frames from a python-can bus and emits :class:`OdometryEvent`."""

    link_name = "CAN bus"

    def __init__(
        self,
        bus: can.BusABC | None,
        clock: Clock,
        config: EncoderDriverConfig,
        *,
        bus_factory: Callable[[], can.BusABC] | None = None,
        on_event: Callable[[OdometryEvent], None] | None = None,
        on_status: Callable[[EncoderStatus], None] | None = None,
        label: str | None = None,
    ) -> None:
        if bus is None and bus_factory is None:
            raise ConfigError("EncoderDriver needs a bus or a bus_factory")
        super().__init__(bus, clock, factory=bus_factory, policy=config.reopen_policy,
                         label=label)
        self.config = config
        self._on_event = on_event
        self._on_status = on_status
        self._decoder: WheelFrameDecoder = BoardFrameDecoder()
        self._odometry: DiffDriveOdometry | None = None
        self._consecutive_errors = 0
        self._last_recv_error = ""
        self._passive = False
        self._board_status: EncoderStatus | None = None
        self._n = EncoderCounters()
        self._recovered_log = RateLimitedLog(LOG, RECOVERED_LOG_INTERVAL_S)

    @property
    def bus(self) -> can.BusABC | None:
        """The bus currently open (None while waiting to reopen)."""
        return self._transport

    # lifecycle hooks ----------------------------------------------------------------------
    def _on_configure(self) -> None:
        cfg = self.config
        period = cfg.nominal_period_s
        if cfg.mapping is not None and cfg.dbc_path is not None:
            decoder = DbcWheelDecoder(cfg.dbc_path, cfg.mapping)
            for note in decoder.dbc_notes:  # what had to be relaxed to read a car's DBC
                LOG.warning("%s: %s", cfg.dbc_path, note)
            cycle_ms = decoder.message.cycle_time
            if period is None and cycle_ms:
                period = cycle_ms / 1000.0
            self._decoder = decoder  # no cycle time, none configured: period unknown (None)
        elif period is None:
            period = BOARD_PERIOD_S
        self._odometry = DiffDriveOdometry(
            cfg.geometry, max_gap_s=cfg.max_gap_s, nominal_period_s=period,
            max_wheel_speed_mps=cfg.max_wheel_speed_mps,
            bridge_heading_psd_rad2ps=cfg.bridge_heading_psd_rad2ps)

    # transport hooks ----------------------------------------------------------------------
    def _prepare_transport(self, transport: can.BusABC) -> None:
        if self.config.set_bus_filters:
            filters: list[can.typechecking.CanFilter] = [
                {"can_id": i, "can_mask": 0x1FFFFFFF if i > 0x7FF else 0x7FF}
                for i in sorted(self._decoder.arbitration_ids)
            ]
            transport.set_filters(filters)
        self._passive = False
        self._consecutive_errors = 0

    def _release_transport(self, transport: can.BusABC) -> None:
        transport.shutdown()

    def _on_link_lost(self) -> None:
        if self._odometry is not None:
            self._odometry.mark_outage()

    def _interface_state(self, bus: can.BusABC) -> can.BusState | None:
        try:
            return bus.state
        except (NotImplementedError, can.CanError, OSError):
            return None

    # receive ------------------------------------------------------------------------------
    def _poll(self, timeout_s: float) -> list[OdometryEvent]:
        events: list[OdometryEvent] = []
        bus = self._link_transport()
        if bus is None:
            return events
        n = self._n
        for i in range(MAX_FRAMES_PER_POLL):
            try:
                msg = bus.recv(timeout_s if i == 0 else 0.0)
            except (can.CanOperationError, can.CanTimeoutError) as exc:
                n.recv_errors += 1
                self._consecutive_errors += 1
                self._last_recv_error = str(exc)
                LOG.debug("CAN receive error %d in a row: %s", self._consecutive_errors, exc)
                if self._consecutive_errors >= self.config.max_consecutive_errors:
                    self._consecutive_errors = 0
                    self._link_failed(f"{self.config.max_consecutive_errors} receive errors in "
                                      f"a row: {exc}")
                return events
            except (can.CanError, OSError) as exc:
                n.recv_errors += 1
                self._link_failed(f"receive failed: {exc}")
                return events
            if msg is None:
                break
            if self._consecutive_errors:
                self._recovered_log.log(
                    logging.WARNING, "recovered", "%s: %d receive errors in a row, recovered "
                    "(last: %s)", self.label, self._consecutive_errors, self._last_recv_error)
                self._consecutive_errors = 0
            if self._handle(msg, events) is FrameSignal.BUS_OFF:
                self._link_failed("bus-off error frame")
                return events
        if self._interface_state(bus) is can.BusState.ERROR:
            n.bus_off_events += 1
            self._link_failed("interface reports bus-off")
        return events

    def _handle(self, msg: can.Message, events: list[OdometryEvent]) -> FrameSignal:
        host_ns = self._clock.now_ns()
        n = self._n
        n.frames += 1
        if msg.is_error_frame:
            n.error_frames += 1
            if msg.arbitration_id & CAN_ERR_BUSOFF:
                n.bus_off_events += 1
                return FrameSignal.BUS_OFF
            if (msg.arbitration_id & CAN_ERR_CRTL and len(msg.data) > 1
                    and msg.data[1] & CAN_ERR_CRTL_PASSIVE):
                n.error_passive_frames += 1
                self._passive = True
            return FrameSignal.NONE
        try:
            result = self._decoder.decode(msg)
        except ChecksumError:
            n.checksum_failures += 1
            return FrameSignal.NONE
        except DecodeError as exc:
            n.decode_errors += 1
            LOG.debug("undecodable frame 0x%X: %s", msg.arbitration_id, exc)
            return FrameSignal.NONE
        if result is None:
            n.ignored += 1
            return FrameSignal.NONE
        n.decoded += 1
        self._link_ok()
        if isinstance(result, EncoderStatus):
            self._board_status = result
            self._emit(self._on_status, result)
            return FrameSignal.NONE
        self._handle_sample(result, host_ns, events)
        return FrameSignal.NONE

    def _handle_sample(self, sample: WheelSample, host_ns: int,
                       events: list[OdometryEvent]) -> None:
        if sample.status:
            self._n.board_fault_frames += 1
        age_s = self.config.max_frame_age_s
        if age_s is not None and sample.frame_ns > 0 and host_ns - sample.frame_ns > age_s * 1e9:
            self._n.stale_age += 1
            return
        assert self._odometry is not None
        event = self._odometry.update(sample, host_ns)
        if event is None:
            return
        self._n.events += 1
        events.append(event)
        self._emit(self._on_event, event)

    def _emit(self, callback: Callable[[Any], None] | None, value: Any) -> None:
        if callback is None:
            return
        try:
            callback(value)
        except Exception:
            self._n.callback_errors += 1
            LOG.exception("encoder driver callback failed")

    # health -------------------------------------------------------------------------------
    def _bus_state(self) -> BusState:
        bus = self._transport
        if bus is None:
            return BusState.CLOSED
        state = self._interface_state(bus)
        if state is can.BusState.ERROR:
            return BusState.BUS_OFF
        if state is can.BusState.PASSIVE or self._passive:
            return BusState.PASSIVE
        return BusState.ACTIVE

    def health(self) -> EncoderHealth:
        """A consistent-enough snapshot (ints copied under the GIL) of every counter."""
        n = replace(self._n)
        link = replace(self.link)
        oc = self._odometry.counters if self._odometry is not None else None
        return EncoderHealth(
            frames=n.frames, decoded=n.decoded, events=n.events,
            checksum_failures=n.checksum_failures, decode_errors=n.decode_errors,
            counter_gaps=oc.counter_gaps if oc else 0, duplicates=oc.duplicates if oc else 0,
            stale=(oc.stale if oc else 0) + n.stale_age, resyncs=oc.resyncs if oc else 0,
            ignored=n.ignored, error_frames=n.error_frames,
            error_passive_frames=n.error_passive_frames, bus_off_events=n.bus_off_events,
            recv_errors=n.recv_errors, fatal_errors=link.failures,
            reopen_count=link.reopen_count, reopen_failures=link.reopen_failures,
            board_fault_frames=n.board_fault_frames, callback_errors=n.callback_errors,
            loop_errors=self.loop_errors, bus_state=self._bus_state(),
            board_status=self._board_status, outages=oc.outages if oc else 0,
            bridged_outages=oc.bridged if oc else 0,
        )

    def frame_error_count(self) -> int:
        """``health().frame_error_count()`` without the snapshot (called per odometry event)."""
        n = self._n
        gaps = self._odometry.counter_gaps if self._odometry is not None else 0
        return n.checksum_failures + n.decode_errors + gaps
