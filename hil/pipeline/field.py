"""The field simulator: a world file's robot driving its route, recorded at sensor level through
the same devices, drivers, taps and recorder as ``hil record`` on the robot.

What runs (docs/pipeline.md, "The field simulator"):

- the encoder board on python-can's ``virtual`` bus (``[encoders] can = "sim:virtual"``),
  driven by :class:`hil_mocks.sim.route.RouteMotion`: ``/can/rx``, ``/odometry/wheels``;
- the rangefinder on a pseudo-terminal: ``/ultrasound/serial/rx``, ``/ultrasound/range``;
- the PTZ head simulator on a pseudo-terminal, answering the pipeline's own commands: a
  :class:`hil.head_sweep.HeadSweep` drives the real :class:`drivers.ptz.driver.PtzDriver`;
  ``/ptz/serial/rx``, ``/ptz/serial/tx``, ``/ptz/state``, and the sweep's commands on
  ``/ptz/commands``;
- the simulated camera (``sim:render``): rendered frames as JPEG on ``/camera/image`` with
  ``/camera/calibration``, and what each frame shows on ``/groundtruth/detections``;
- the truth: ``/groundtruth/pose`` (50 Hz), ``/groundtruth/landmarks`` and
  ``/groundtruth/landmark_points`` (:mod:`hil.pipeline.truth`); ``/diagnostics`` every second;
- the log's metadata (``hil.recorder``): ``kind = field``, the world file's text, the seed and
  ``pipeline``: JSON of what the replay stages need (mount, perception settings, PTZ and
  encoder driver settings, landmark ids).

**Clock.** Offline (the default) one :class:`hil_mocks.timebase.ManualTimebase` is the clock of
the drivers and of the recorder's tap *and* the time base of the simulators (PTZ head, camera
pacing); the loop jumps it from event to event (the next simulation tick, PTZ reply, driver
deadline, camera frame, sweep command or diagnostics line), and at each event lets every byte
in flight on the pseudo-terminals arrive (counting bytes both ways, as the PTZ lockstep tests
do) before it moves on. So the run is as fast as the machine allows and the recorder (offline
mode) writes the same bytes for the same world and seed. With ``realtime`` the drivers run
their threads on the wall clock, the simulators on the host's monotonic clock, as in ``hil
record``.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from foxglove_schemas_protobuf.Log_pb2 import Log

from drivers.camera.driver import CameraDriver
from drivers.device import Device
from drivers.encoders import EncoderDriver
from drivers.lifecycle import LifecycleState
from drivers.ptz.driver import PtzDriver
from drivers.rangefinder.driver import RangefinderDriver
from hil.devices import DEVICE_KINDS, DeviceContext, DeviceKind
from hil.head_sweep import (
    COMMAND_LOG_NAME,
    COMMAND_TOPIC,
    SHUTDOWN,
    HeadSweep,
    Sweep,
    command_record,
)
from hil.pipeline import truth
from hil_base.clock import Clock, SystemClock
from hil_base.ratelimit import RateLimitedLog
from hil_base.taps import CanMessageLike, Direction, Tap
from hil_mocks.errors import MockError
from hil_mocks.motion import WheelTravel
from hil_mocks.render import Renderer
from hil_mocks.sim.field_world import FieldWorld
from hil_mocks.sim.rig import SimRig
from hil_mocks.sim.route import RouteMotion
from hil_mocks.sim.simulation import Simulation
from hil_mocks.timebase import ManualTimebase, RealTimebase
from logs import Recorder
from logs.taps import RecorderTap

LOG = logging.getLogger(__name__)
WRITE_ERROR_LOG_INTERVAL_S = 10.0  # at most one log line per failing topic and interval
NS = 1_000_000_000
#: the simulated clock starts here, 2026-01-01T00:00:00Z (as hil eval run)
EPOCH_NS = 1_767_225_600_000_000_000
DIAGNOSTICS_PERIOD_NS = NS
SETTLE_WALL_S = 5.0  #: a byte in flight on a pty that takes longer than this is a failure
FIELD_METADATA_KIND = "field"


def device_tables(world: FieldWorld, seed: int) -> dict[str, dict[str, Any]]:
    """The ``hil record`` device tables of the simulated robot of ``world``."""
    robot, head, cam = world.robot, world.head, world.camera

    def faults(name: str, k: int) -> dict[str, Any]:
        f = dict(world.faults.get(name, {}))
        if f:
            f["seed"] = int(f.get("seed", 0)) + 1000 * seed + k
        return f

    return {
        "encoders": {"can": "sim:virtual",
                     "driver": {"geometry": {"wheel_radius_m": robot.wheel_radius_m,
                                             "track_width_m": robot.track_width_m,
                                             "ticks_per_rev": 4096}},
                     "sim": {"ticks_per_rev": 4096}, "faults": faults("encoders", 1)},
        "ultrasound": {"port": "sim:pty",
                       "sim": {"noise_seed": seed, **world.rangefinder},
                       "faults": faults("rangefinder", 2)},
        "ptz": {"port": "sim:pty", "protocol": head.protocol, "profile": head.profile,
                "poll_rate_hz": head.poll_rate_hz, "faults": faults("ptz", 3)},
        "camera": {"source": "sim:render", "fps": cam.fps, "quality": cam.quality,
                   "faults": faults("camera", 4)},
    }


def pipeline_settings(world: FieldWorld, tables: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """What the replay stages read from the log (metadata ``pipeline``, JSON)."""
    m = world.camera.mount
    return {
        "mount": {"x_m": m.x_m, "y_m": m.y_m, "z_m": m.z_m, "yaw_rad": m.yaw_rad,
                  "tilt_rad": m.tilt_rad},
        "markers": world.perception.get("markers", {}),
        "blobs": world.perception.get("blobs"),
        "ptz": {k: tables["ptz"][k] for k in ("protocol", "profile", "poll_rate_hz")},
        "encoders": tables["encoders"]["driver"],
        "landmark_ids": [p.landmark_id for p in world.posts],
    }


class StableNames:
    """A tap in front of the recorder's that names the simulators' pseudo-terminals and virtual
    bus by what the config asked for (``sim:pty/ttyPTZ0``, ``sim:virtual``) instead of their
    per-run paths, so that an offline run's log does not depend on where they were made."""

    def __init__(self, inner: Tap, names: dict[str, str], prefix: tuple[str, str]) -> None:
        self.inner = inner
        self.names = names
        self.prefix = prefix
        #: serial bytes seen per (topic prefix, direction): what the drivers wrote and read
        self.bytes: Counter[tuple[str | None, str]] = Counter()

    def _name(self, name: str | None) -> str | None:
        if name is None:
            return None
        if name in self.names:
            return self.names[name]
        old, new = self.prefix
        return new + name[len(old):] if name.startswith(old) else name

    def on_can_frame(self, msg: CanMessageLike, direction: Direction, channel: str | None,
                     stamp_ns: int) -> None:
        self.inner.on_can_frame(msg, direction, self._name(channel), stamp_ns)

    def on_serial_chunk(self, data: bytes, direction: Direction, port: str,
                        host_ns: int | None, topic_prefix: str | None) -> None:
        self.bytes[(topic_prefix, direction)] += len(data)
        self.inner.on_serial_chunk(data, direction, self._name(port) or port, host_ns,
                                   topic_prefix)


class TruthPose:
    """A simulation device: ``/groundtruth/pose`` every ``period_ticks`` ticks."""

    def __init__(self, publish: Callable[..., bool], period_ticks: int) -> None:
        self.publish = publish
        self.period_ticks = period_ticks

    def on_tick(self, sim: Simulation, travel: WheelTravel) -> None:
        if sim.ticks % self.period_ticks:
            return
        p = sim.motion.pose
        self.publish(truth.POSE_TOPIC, truth.pose_message(sim.t_ns, p.x_m, p.y_m, p.theta_rad),
                     log_time_ns=sim.t_ns)


@dataclass
class FieldSummary:
    duration_s: float
    counts: dict[str, int]
    health: dict[str, Any]
    injected: dict[str, Any]
    sweep: dict[str, int]
    wall_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)


class FieldSession:
    """One field simulation to ``out_path`` (module docstring). Call :meth:`run`."""

    def __init__(self, world: FieldWorld, out_path: str | Path, *, seed: int,
                 duration_s: float, realtime: bool = False,
                 start_ns: int | None = None) -> None:
        if not duration_s > 0:
            raise MockError(f"duration must be > 0 s, got {duration_s}")
        self.world = world
        self.out_path = Path(out_path)
        self.seed = seed
        self.duration_s = duration_s
        self.realtime = realtime
        self.tables = device_tables(world, seed)
        self.kinds: dict[str, DeviceKind[Any]] = {name: DEVICE_KINDS[name](table)
                                                  for name, table in self.tables.items()}
        self.counts: dict[str, int] = {}
        self._lock = threading.Lock()
        if realtime:
            self.clock: Clock = SystemClock()
            self.timebase: Any = RealTimebase()
            self.start_ns = self.clock.now_ns()
        else:
            self.start_ns = EPOCH_NS if start_ns is None else start_ns
            self.timebase = ManualTimebase(self.start_ns)
            self.clock = self.timebase
        self.recorder: Recorder | None = None
        self.rig: SimRig | None = None
        self.devices: dict[str, Device] = {}
        self.sweep: HeadSweep | None = None
        self.write_errors = 0
        self._write_log = RateLimitedLog(LOG, WRITE_ERROR_LOG_INTERVAL_S)
        self._fed = 0  # PTZ bytes the driver wrote that the simulator has read
        self._ptz_lost = 0  # bytes the simulators wrote that a closed driver will never read
        self._rf_lost = 0

    # ------------------------------------------------------------------ publishing
    def publish(self, topic: str, message: Any, *, log_time_ns: int,
                publish_time_ns: int | None = None) -> bool:
        rec = self.recorder
        if rec is None:
            return False
        try:
            rec.write(topic, message, log_time_ns=log_time_ns, publish_time_ns=publish_time_ns)
        except Exception as exc:  # a full disk: counted, one line per topic and 10 s
            with self._lock:
                self.write_errors += 1
                total = self.write_errors
            self._write_log.log(logging.WARNING, (topic, type(exc)),
                                "cannot write %s (%d write errors so far): %s: %s", topic, total,
                                type(exc).__name__, exc)
            return False
        with self._lock:
            self.counts[topic] = self.counts.get(topic, 0) + 1
        return True

    def _log_command(self, now_ns: int, name: str, kwargs: dict[str, Any]) -> None:
        msg = Log(level=Log.Level.INFO, message=command_record(name, kwargs),
                  name=COMMAND_LOG_NAME)
        msg.timestamp.FromNanoseconds(now_ns)
        self.publish(COMMAND_TOPIC, msg, log_time_ns=now_ns)

    # ------------------------------------------------------------------ set-up
    def _metadata(self) -> dict[str, str]:
        return {"kind": FIELD_METADATA_KIND, "world_name": self.world.name,
                "world": self.world.text, "seed": str(self.seed),
                "realtime": "1" if self.realtime else "0",
                "pipeline": json.dumps(pipeline_settings(self.world, self.tables),
                                       sort_keys=True)}

    def open(self) -> None:
        w = self.world
        motion = RouteMotion(w.robot, w.route, start=w.start, loop=w.loop)
        sim = Simulation(w.sim_world(), motion, start_ns=self.start_ns)
        cam = w.camera
        renderer = Renderer(w.render_world(), cam.render_camera(), cam.mount,
                            cam.image_effects(), seed=self.seed)
        self.out_path.parent.mkdir(parents=True, exist_ok=True)
        self.recorder = Recorder(self.out_path, overwrite=True,
                                 mode="live" if self.realtime else "offline",
                                 metadata=self._metadata())
        self.rig = SimRig({}, start_ns=self.start_ns, encoder_backend=None, simulation=sim,
                          timebase=self.timebase, renderer=renderer)
        self.rig.landmark_ids = tuple(p.landmark_id for p in w.posts)
        for kind in self.kinds.values():
            kind.attach_simulator(self.rig)
        self._names = StableNames(RecorderTap(self.recorder, clock=self.clock),
                                  {self.rig.virtual_channel: "sim:virtual"},
                                  (str(self.rig.workdir), "sim:pty"))
        tap: Tap = self._names
        if self.realtime:  # the real paths, as hil record logs them
            tap = self._names.inner
        if not self.realtime:  # every byte the rangefinder writes is counted for the settle
            assert self.rig.rangefinder_pty is not None
        ctx = DeviceContext(clock=self.clock, tap=tap, publish=self.publish, rig=self.rig,
                            sleep=time.sleep if self.realtime else self._offline_sleep)
        scene, cloud = truth.landmarks_messages(self.start_ns, w.posts)
        self.publish(truth.LANDMARKS_TOPIC, scene, log_time_ns=self.start_ns)
        self.publish(truth.LANDMARK_POINTS_TOPIC, cloud, log_time_ns=self.start_ns)
        sim.add(TruthPose(self.publish, truth.TRUTH_POSE_PERIOD_TICKS))
        for kind in self.kinds.values():
            transport = kind.open_transport(ctx)
            self.devices[kind.health_key] = kind.build(ctx, transport)
        s = w.head.sweep
        self.sweep = HeadSweep(self.ptz, Sweep(s.pan_min_rad, s.pan_max_rad, s.speed_rad_s,
                                               s.tilt_rad, s.zoom_ratio, s.dwell_s),
                               on_command=self._log_command)

    @property
    def ptz(self) -> PtzDriver:
        d = self.devices["ptz"]
        assert isinstance(d, PtzDriver)
        return d

    @property
    def encoders(self) -> EncoderDriver:
        d = self.devices["encoders"]
        assert isinstance(d, EncoderDriver)
        return d

    @property
    def rangefinder(self) -> RangefinderDriver:
        d = self.devices["rangefinder"]
        assert isinstance(d, RangefinderDriver)
        return d

    @property
    def camera(self) -> CameraDriver:
        d = self.devices["camera"]
        assert isinstance(d, CameraDriver)
        return d

    # ------------------------------------------------------------------ reporting
    def lost_writes(self) -> int:
        """Messages that could not be written: decoded ones (``write_errors``) and the raw
        frames and bytes of the recorder's tap."""
        names = getattr(self, "_names", None)
        with self._lock:
            return self.write_errors + (names.inner.errors if names is not None else 0)

    def health(self) -> dict[str, Any]:
        out: dict[str, Any] = {key: drv.health().as_dict() for key, drv in self.devices.items()}
        if self.rig is not None:
            out["injected_faults"] = self.rig.fault_counts()
        if self.sweep is not None:
            out["head_sweep"] = {"moves": self.sweep.moves, "completed": self.sweep.completed,
                                 "failures": self.sweep.failures}
        with self._lock:
            out["session"] = {"messages": dict(sorted(self.counts.items())),
                              "write_errors": self.write_errors}
        return out

    def write_diagnostics(self, now_ns: int) -> None:
        report = self.health()
        bad = sum(drv.health().fault_count() for drv in self.devices.values())
        log = Log(level=Log.Level.WARNING if bad else Log.Level.INFO,
                  message=json.dumps(report, sort_keys=True, default=str),
                  name="hil.simulate")
        log.timestamp.FromNanoseconds(now_ns)
        self.publish("/diagnostics", log, log_time_ns=now_ns)

    # ------------------------------------------------------------------ offline
    def _offline_sleep(self, seconds: float) -> None:
        """A blocking driver call without its thread (the stop sent at shutdown) waits here:
        simulated time moves on, the simulators run and the bytes cross."""
        assert self.rig is not None
        t = self.timebase.now_ns() + max(1, round(seconds * NS))
        self.timebase.set_ns(t)
        self.rig.sim.run_until(t)
        self._settle()

    def _settle(self) -> None:
        """Let every byte written at this instant arrive (both ways, both ptys). The bytes are
        counted by the tap in front of the recorder's (what the drivers wrote and read)."""
        rig = self.rig
        assert rig is not None and rig.ptz is not None and rig.rangefinder_pty is not None
        ptz_sim, rf_pty = rig.ptz, rig.rangefinder_pty
        ptz, rf, enc = self.ptz, self.rangefinder, self.encoders
        n = self._names.bytes
        timed_faults = bool(ptz_sim.faults.config.unplug)
        for _ in range(1000):
            sent = n[("/ptz", "tx")]
            need = sent - self._fed
            if need > 0:
                ptz_sim.service(SETTLE_WALL_S if ptz_sim.plugged else 0.0, min_bytes=need)
                self._fed = sent
            else:
                due_ns = ptz_sim.next_due_ns()
                if timed_faults or (due_ns is not None and due_ns <= self.clock.now_ns()):
                    ptz_sim.service(0.0)  # replies due now (otherwise it has nothing to do)
            deadline = time.monotonic() + SETTLE_WALL_S
            while True:
                if not ptz.link_up:
                    self._ptz_lost = ptz_sim.bytes_out - n[("/ptz", "rx")]
                if not rf.link_up:
                    self._rf_lost = rf_pty.bytes_written - n[("/ultrasound", "rx")]
                ptz_due = ptz_sim.bytes_out - self._ptz_lost - n[("/ptz", "rx")]
                rf_due = rf_pty.bytes_written - self._rf_lost - n[("/ultrasound", "rx")]
                if ptz_due <= 0 and rf_due <= 0:
                    break
                if not (ptz.state is LifecycleState.ACTIVE and rf.state is
                        LifecycleState.ACTIVE):
                    break  # shutting down: what is still in flight is not read
                # a driver reads what is there when it polls: wait until all of it is there,
                # so that the chunks (and so the log) do not depend on the kernel's timing
                for drv, due in ((ptz, ptz_due), (rf, rf_due)):
                    port = drv.port
                    if due <= 0 or port is None:
                        continue
                    while port.in_waiting < due:
                        if time.monotonic() > deadline:
                            raise MockError("field simulator: bytes written on a pseudo-"
                                            f"terminal did not arrive within {SETTLE_WALL_S:g} s")
                        time.sleep(0.00005)
                    drv.poll(0.0)
            for each in (ptz, rf, enc):
                if each.state is LifecycleState.ACTIVE:
                    each.poll(0.0)
            if n[("/ptz", "tx")] == self._fed:
                return
        raise MockError("field simulator: the PTZ exchange did not settle")

    def _run_offline(self, progress: Callable[[float], None] | None) -> None:
        rig, sweep = self.rig, self.sweep
        assert rig is not None and rig.ptz is not None and sweep is not None
        assert rig.camera is not None
        tb: ManualTimebase = self.timebase
        sim = rig.sim
        for drv in self.devices.values():
            drv.configure()  # type: ignore[attr-defined]
            drv.activate()  # type: ignore[attr-defined]
        end = self.start_ns + round(self.duration_s * NS)
        next_diag = self.start_ns + DIAGNOSTICS_PERIOD_NS
        next_progress = self.start_ns
        cam_source = rig.camera.source
        t = self.start_ns
        self._settle()
        sweep.tick(t)
        self._settle()
        if cam_source is not None and cam_source.due_ns() <= t:
            self.camera.poll(0.0)  # frame 0 at the start
        while True:
            candidates = [sim.t_ns + sim.tick_ns, next_diag]
            for c in (rig.ptz.next_due_ns(), self.ptz.next_deadline_ns(),
                      sweep.next_deadline_ns(),
                      cam_source.due_ns() if cam_source is not None else None):
                if c is not None:
                    candidates.append(c)
            t = max(t + 1, min(candidates))
            if t > end:
                break
            tb.set_ns(t)
            sim.run_until(t)
            self._settle()
            sweep.tick(t)
            self._settle()
            cam = self.camera
            cam_source = rig.camera.source
            if cam_source is not None and cam_source.due_ns() <= t:
                cam.poll(0.0)
            if t >= next_diag:
                self.write_diagnostics(t)
                next_diag += DIAGNOSTICS_PERIOD_NS
            if progress is not None and t >= next_progress:
                progress((t - self.start_ns) / NS)
                next_progress += NS
        tb.set_ns(max(end, tb.now_ns()))

    # ------------------------------------------------------------------ real time
    def _run_realtime(self, progress: Callable[[float], None] | None) -> None:
        rig, sweep = self.rig, self.sweep
        assert rig is not None and sweep is not None
        for drv in self.devices.values():
            drv.start()
        rig.start()
        start = time.monotonic()
        next_diag = start + 1.0
        try:
            while True:
                now = time.monotonic()
                if now - start >= self.duration_s:
                    break
                with _CountedErrors():
                    sweep.tick(self.clock.now_ns())
                if now >= next_diag:
                    self.write_diagnostics(self.clock.now_ns())
                    if progress is not None:
                        progress(now - start)
                    next_diag += 1.0
                time.sleep(0.01)
        finally:
            rig.runner.stop()
            for drv in self.devices.values():
                drv.stop()

    # ------------------------------------------------------------------ run
    def run(self, progress: Callable[[float], None] | None = None) -> FieldSummary:
        wall = time.monotonic()
        try:
            self.open()
            if self.realtime:
                self._run_realtime(progress)
            else:
                self._run_offline(progress)
        finally:
            self.close()  # writes the final /diagnostics after the drivers stopped
        sweep = self.sweep
        return FieldSummary(
            duration_s=self.duration_s, counts=dict(sorted(self.counts.items())),
            health=self.health(),
            injected=self.rig.fault_counts() if self.rig is not None else {},
            sweep={"moves": sweep.moves if sweep else 0,
                   "completed": sweep.completed if sweep else 0,
                   "failures": sweep.failures if sweep else 0},
            wall_s=time.monotonic() - wall)

    def close(self) -> None:
        # the PTZ head first: its stop at shutdown is answered while the others still run
        order = sorted(self.devices.values(), key=lambda d: not isinstance(d, PtzDriver))
        if "ptz" in self.devices and self.recorder is not None and not self.realtime:
            self._log_command(self.clock.now_ns(), SHUTDOWN, {})
        for drv in order:
            try:
                drv.shutdown()
            except Exception:  # a failing device must not lose the log
                LOG.exception("shutting down %s failed", drv)
        if self.recorder is not None and not self.recorder.closed and self.devices:
            self.write_diagnostics(self.clock.now_ns())  # the final counters
        if self.rig is not None:
            self.rig.close()
        if self.recorder is not None:
            self.recorder.close()


class _CountedErrors:
    """A sweep tick's error in real time (the driver stopping under it) is logged, not
    raised: the recording goes on."""

    def __enter__(self) -> None:
        return None

    def __exit__(self, et: Any, e: Any, tb: Any) -> bool:
        if e is not None and isinstance(e, Exception):
            LOG.warning("head sweep: %s", e)
            return True
        return False
