"""The replay stages: a field log's raw topics -> decoded messages, through the unchanged drivers
on the MCAP replay backends, then perception (docs/pipeline.md, "The stages").

``FieldReplay(path).messages()`` yields :class:`Decoded` messages in log-time order:

- **odometry** (``/can/rx`` present): :class:`drivers.encoders.EncoderDriver` over
  ``can.Bus(interface="mcap")`` -> ``hil.WheelOdometry`` on ``/odometry/wheels`` (the same
  conversion as ``hil record``'s device);
- **PTZ** (``/ptz/serial/rx`` present): :class:`drivers.ptz.driver.PtzDriver` over
  :class:`hil_mocks.sim.ptz_replay.PtzReplayPort`; the commands logged on ``/ptz/commands``
  are issued again at their times, so the driver asks the recorded questions and the recorded
  answers come back -> ``hil.PtzState`` on ``/ptz/state`` and the driver's
  :class:`~drivers.ptz.history.PositionHistory`;
- **camera + perception** (``/camera/image`` present):
  :class:`hil_mocks.camera_replay.McapFrameSource`; each frame waits until the head's history
  covers its stamp and one poll period after (or 0.5 s), then the JPEG is decoded,
  markers (and untagged posts, if the log's settings name blob colours) are extracted with the
  camera model of ``/camera/calibration`` (zoomed by the head's zoom), turned into the robot
  frame with the pan and tilt interpolated at the frame's stamp and the mount of the log's
  settings -> ``hil.LandmarkObservations`` on ``/perception/landmarks`` (stamp and log time =
  the frame's). ``true_id``: the landmark id of the drawn marker with the same dictionary and
  id in ``/groundtruth/detections`` of that frame (a blob: the drawn untagged post of its colour
  whose box holds it), -1 when the truth shows no such landmark, the decoded marker id when the
  log has no truth: a label for scoring, never used to associate;
- a log that holds the decoded topic instead of the raw one passes it through
  (``/odometry/wheels``, ``/ptz/state``, ``/perception/landmarks``), and so does a log recorded
  in real time for ``/ptz/state`` (the live driver's positions, stamped when the head was
  polled, which a replayed driver cannot poll again at the same instants);
  ``/groundtruth/*`` is copied.

Time: one :class:`hil_mocks.timebase.ManualTimebase` is every driver's clock and every
backend's time base; it jumps from event to event (a recorded record's log time, a driver
deadline, a frame), so the drivers see their inputs at the recorded instants and a log written
offline by ``hil simulate`` is decoded exactly as it was live (the same ``/odometry/wheels``
and ``/ptz/state``). Faults are counted per stage (:attr:`FieldReplay.faults`), never raised:
corrupt CAN frames, PTZ timeouts and garbled replies, frames that do not decode, frames with no
pointing, a truncated log (the reader's report). Time per stage: :attr:`FieldReplay.times_s`.
"""

from __future__ import annotations

import heapq
import json
import logging
from collections import Counter, defaultdict, deque
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from drivers.camera.source import Frame
from drivers.encoders import EncoderDriver, EncoderDriverConfig, OdometryEvent
from drivers.ptz.driver import PtzDriver, PtzDriverConfig, PtzPosition
from drivers.ptz.history import PositionHistory, PtzSample
from hil.devices.encoders import wheel_odometry
from hil.devices.ptz import ptz_state
from hil.head_sweep import COMMAND_TOPIC, SHUTDOWN, issue, parse_command
from hil.pipeline import truth
from hil.pipeline.frames import (  # noqa: F401 (re-exported: the constants' old home)
    PAN_RESOLUTION_SIGMA_RAD,
    POINTING_TIME_SIGMA_S,
    FramePerception,
    stamp,
)
from hil_base.frozen import fast_init
from hil_mocks.camera_replay import McapFrameSource
from hil_mocks.sim.ptz_replay import PtzReplayPort
from hil_mocks.timebase import ManualTimebase
from logs import LogRecord, read_messages
from logs.errors import LogError
from logs.reader import McapFile
from logs.schemas import PtzState

LOG = logging.getLogger(__name__)
NS = 1_000_000_000
DIAGNOSTICS_PERIOD_NS = NS
DEFAULT_GEOMETRY = {"wheel_radius_m": 0.05, "track_width_m": 0.30, "ticks_per_rev": 4096}
ODOMETRY_TOPIC = "/odometry/wheels"
PTZ_TOPIC = "/ptz/state"
LANDMARKS_TOPIC = "/perception/landmarks"
IMAGE_TOPIC = "/camera/image"
CALIBRATION_TOPIC = "/camera/calibration"
RAW_CAN = "/can/rx"
RAW_PTZ = "/ptz/serial/rx"


class PipelineError(ValueError):
    """A field log the stages cannot start on (no input topic, bad settings)."""


@fast_init
@dataclass(frozen=True, slots=True)
class Decoded:
    """One decoded message: write it with ``Recorder.write(topic, message, log_time_ns=...,
    publish_time_ns=...)``. ``pixels``: for a ``/perception/landmarks`` message made from a
    frame, each observation's outline in the image ((k, 2) pixels: a marker's 4 corners, a
    blob's box), in the order of its observations (the SLAM stage draws them over the frame;
    not written by ``hil perceive``); None otherwise."""

    topic: str
    message: Any
    log_time_ns: int
    publish_time_ns: int | None = None
    pixels: tuple[np.ndarray, ...] | None = None


@fast_init
@dataclass(frozen=True, slots=True)
class Encoded:
    """A record of the input log as it was recorded (its schema and serialized bytes), for a
    writer to copy through unchanged (``Recorder.write_encoded``): the camera frames, which
    nothing downstream decodes again."""

    schema_name: str
    schema_data: bytes
    data: bytes

    @classmethod
    def of(cls, record: LogRecord) -> Encoded:
        schema = record.channel.schema
        return cls(record.schema_name, schema.data if schema is not None else b"", record.data)


class _CopyingFrameSource(McapFrameSource):
    """The frame source that also hands each record it reads to ``on_record(record, ok)``
    (``ok``: it parsed as its schema), so the frames can be copied from the one read."""

    def __init__(self, *args: Any, on_record: Any, **kw: Any) -> None:
        self._on_record = on_record
        super().__init__(*args, **kw)

    def _frame(self, record: LogRecord) -> Frame | None:
        frame = super()._frame(record)
        self._on_record(record, frame is not None)
        return frame

    def _apply_calibration(self, record: LogRecord) -> None:
        before = self.counters.decode_failures
        super()._apply_calibration(record)
        self._on_record(record, self.counters.decode_failures == before)


def log_topics(path: str | Path) -> set[str]:
    """The topics of a log: from its summary, else (a truncated file) by reading it."""
    try:
        from mcap.reader import make_reader

        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        if summary is not None and summary.channels:
            return {c.topic for c in summary.channels.values()}
    except Exception:  # no summary (a cut file) or one mcap's reader cannot use
        pass
    topics: set[str] = set()
    with read_messages([path]) as stream:
        for record in stream:
            topics.add(record.topic)
    return topics


def log_metadata(path: str | Path) -> dict[str, str]:
    """The ``hil.recorder`` metadata record (written before the first chunk), or {}."""
    out: dict[str, str] = {}
    with McapFile(path) as f:
        for item in f.iter_file_order():
            if isinstance(item, LogRecord):
                break
            if getattr(item, "name", None) == "hil.recorder":
                out.update(getattr(item, "metadata", {}))
    return out


def _merge(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k),
                                                                             dict) else v
    return out


@dataclass
class Settings:
    """What the stages need besides the log's topics: from the log's metadata ``pipeline``
    (written by ``hil simulate``), overridden by a config table."""

    mount: dict[str, Any] = field(default_factory=dict)
    markers: dict[str, Any] = field(default_factory=dict)
    blobs: dict[str, Any] | None = None
    ptz: dict[str, Any] = field(default_factory=dict)
    encoders: dict[str, Any] = field(default_factory=lambda: {"geometry": DEFAULT_GEOMETRY})

    @classmethod
    def of_log(cls, meta: Mapping[str, str], overrides: Mapping[str, Any] | None = None,
               ) -> Settings:
        data: dict[str, Any] = {}
        if "pipeline" in meta:
            try:
                data = json.loads(meta["pipeline"])
            except ValueError:
                raise PipelineError("the log's pipeline settings are not JSON") from None
        if overrides:
            data = _merge(data, overrides)
        known = {"mount", "markers", "blobs", "ptz", "encoders", "landmark_ids"}
        unknown = set(data) - known
        if unknown:
            raise PipelineError(f"unknown pipeline settings {sorted(unknown)} "
                                f"(known: {sorted(known)})")
        s = cls()
        s.mount = dict(data.get("mount", {}))
        s.markers = dict(data.get("markers", {}))
        s.blobs = dict(data["blobs"]) if data.get("blobs") else None
        s.ptz = dict(data.get("ptz", {}))
        if "encoders" in data:
            s.encoders = dict(data["encoders"])
        return s


class _KeptBus(can.BusABC):
    """The replay bus as the encoder driver's transport: the driver's ``shutdown`` after a
    failure does not end the replay (a new bus would start the log again); :meth:`close` does.
    """

    def __init__(self, inner: can.BusABC) -> None:
        self.inner = inner
        self.channel_info = getattr(inner, "channel_info", "mcap replay")
        super().__init__(channel=getattr(inner, "channel", "mcap"))

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """:meth:`can.BusABC.recv` over the inner bus (whose frames count as filtered); a poll
        (``timeout`` 0: every call of the replay) in one call: the frame due, or None (as
        ``BusABC.recv``, a falsy message counts as none)."""
        if timeout == 0.0:
            msg = self.inner.recv(0.0)
            return msg if msg else None
        return super().recv(timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.inner.recv(timeout), True

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout)

    def shutdown(self) -> None:  # the driver closes its side only
        can.BusABC.shutdown(self)

    def close(self) -> None:
        self.inner.shutdown()


class _KeptPort:
    """The PTZ replay port for the driver's reopen: the same conversation goes on (a fresh
    port would start the log again). ``close`` by the driver only marks it closed."""

    def __init__(self, inner: PtzReplayPort) -> None:
        self.inner = inner
        self.is_open = True

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    # what the driver calls per poll, forwarded without __getattr__'s lookup
    @property
    def in_waiting(self) -> int:
        return self.inner.in_waiting

    def read(self, size: int = 1) -> bytes:
        return self.inner.read(size)

    def write(self, data: bytes | bytearray | memoryview) -> int:
        return self.inner.write(data)

    @property
    def timeout(self) -> float | None:
        return self.inner.timeout

    @timeout.setter
    def timeout(self, value: float | None) -> None:
        self.inner.timeout = value

    def close(self) -> None:
        self.is_open = False


@dataclass
class _PendingFrame:
    frame: Frame
    give_up_ns: int


class FieldReplay:
    """The stages over one field log (module docstring)."""

    def __init__(self, path: str | Path, *, overrides: Mapping[str, Any] | None = None,
                 blobs: bool | None = None, copy_frames: bool = False) -> None:
        self.path = Path(path)
        #: also yield the camera frames and their calibration (``/camera/image``,
        #: ``/camera/calibration``) as :class:`Encoded` records, from the same read as the
        #: frames perceived (a record that does not parse: its bytes, as ``RawFallback``)
        self.copy_frames = copy_frames
        if not self.path.is_file():
            raise PipelineError(f"{self.path}: no such file")
        try:
            self.topics = log_topics(self.path)
            self.metadata = log_metadata(self.path)
        except LogError as exc:
            raise PipelineError(f"{self.path}: {exc}") from exc
        self.settings = Settings.of_log(self.metadata, overrides)
        if blobs is False:
            self.settings.blobs = None
        t = self.topics
        #: a log written on a simulated clock (hil simulate, offline): its PTZ conversation
        #: replays at the recorded instants. A log recorded in real time holds the live
        #: driver's own /ptz/state, stamped as the head was polled; a replayed driver cannot
        #: poll at those instants again, so its recorded states are used instead.
        self.exact_timing = (self.metadata.get("kind") == "field"
                             and self.metadata.get("realtime") == "0")
        self.decode_odometry = RAW_CAN in t
        self.decode_ptz = RAW_PTZ in t and (self.exact_timing or PTZ_TOPIC not in t)
        self.decode_camera = IMAGE_TOPIC in t
        self.passthrough = {topic for topic in (ODOMETRY_TOPIC, PTZ_TOPIC, LANDMARKS_TOPIC)
                            if topic in t}
        if self.decode_odometry:
            self.passthrough.discard(ODOMETRY_TOPIC)
        if self.decode_ptz:
            self.passthrough.discard(PTZ_TOPIC)
        if self.decode_camera:
            self.passthrough.discard(LANDMARKS_TOPIC)
        if not (self.decode_odometry or self.decode_camera or self.passthrough):
            raise PipelineError(f"{self.path}: nothing to decode (no {RAW_CAN}, {IMAGE_TOPIC}, "
                                f"{ODOMETRY_TOPIC} or {LANDMARKS_TOPIC})")
        self.copied = {topic for topic in t if topic.startswith("/groundtruth/")}
        #: fault and event counters per stage ("odometry", "ptz", "camera", "perception", "log")
        self.faults: dict[str, dict[str, Any]] = {}
        #: seconds spent per stage: wall clock, and CPU of this thread (the steadier figure on
        #: a shared machine)
        self.times_s: dict[str, float] = defaultdict(float)
        self.cpu_s: dict[str, float] = defaultdict(float)
        self.counts: Counter[str] = Counter()
        self.duration_s = 0.0

    # ------------------------------------------------------------------ set-up
    def _open(self, tb: ManualTimebase) -> None:
        self.tb = tb
        self._out: list[tuple[int, int, Decoded]] = []
        self._seq = 0
        self._commands: deque[tuple[int, str, dict[str, Any]]] = deque()
        self._pending: deque[_PendingFrame] = deque()
        self._held: Frame | None = None
        self._camera_model_missing = 0
        self.enc: EncoderDriver | None = None
        self.ptz: PtzDriver | None = None
        self._ptz_done = False
        self._can_due = 0  # /can/rx records due so far
        self._ptz_due = False  # a recorded PTZ reply is due
        self._ptz_deadline: int | None = None  # the driver's, as of its last poll
        rate = float(self.settings.ptz.get("poll_rate_hz", 10.0)) or 10.0
        self._poll_period_ns = round(NS / rate)
        self.frames: McapFrameSource | None = None
        self._bus: _KeptBus | None = None
        self._port: _KeptPort | None = None
        self._p = Counter[str]()  # perception counters
        self._fp = FramePerception(
            self.settings, poll_period_ns=self._poll_period_ns,
            has_head=self.decode_ptz or PTZ_TOPIC in self.topics, labelled=bool(self.copied),
            counters=self._p, add_time=self._add)

    def _first_time(self, topics: list[str]) -> int | None:
        with read_messages([self.path], topics=topics) as stream:
            for record in stream:
                return record.log_time_ns
        return None

    def _start_encoders(self) -> None:
        cfg = EncoderDriverConfig.from_config(self.settings.encoders)
        bus = can.Bus(interface="mcap", channel=str(self.path), rate=1.0, timebase=self.tb,
                      tx_check="record")
        self._bus = _KeptBus(bus)
        kept = self._bus

        def on_event(event: OdometryEvent) -> None:
            assert self.enc is not None
            errors = self.enc.frame_error_count()
            self._emit(ODOMETRY_TOPIC, wheel_odometry(event, errors), event.host_ns,
                       event.frame_ns or None)

        self.enc = EncoderDriver(kept, self.tb, cfg, bus_factory=lambda: kept,
                                 on_event=on_event, label="replayed encoders")
        self.enc.configure()
        self.enc.activate()

    def _start_ptz(self) -> None:
        cfg = PtzDriverConfig.from_config(self.settings.ptz)

        def factory() -> Any:
            if self._port is None:
                self._port = _KeptPort(PtzReplayPort(self.path, timebase=self.tb, rate=1.0,
                                                     datagrams=cfg.protocol == "visca-ip",
                                                     tx_check="record"))
            self._port.is_open = True
            return self._port

        def on_event(event: PtzPosition) -> None:
            self._emit(PTZ_TOPIC, ptz_state(event), event.host_ns, event.stamp_ns)

        self.ptz = PtzDriver(None, self.tb, cfg, port_factory=factory, on_event=on_event,
                             label="replayed PTZ head", sleep=self._sleep)
        self._fp.history = self.ptz.history
        self._fp.pan_speed_max_rad_s = self.ptz.profile.pan.max_speed_rad_s
        self.ptz.configure()
        self.ptz.activate()
        self._ptz_due = True  # polled at its opening, as live

    def _sleep(self, seconds: float) -> None:
        """A blocking driver call (the stop at shutdown) moves the replay's clock on, and the
        encoders read what is due meanwhile (as the field simulator's loop does)."""
        self.tb.set_ns(self.tb.now_ns() + max(1, round(seconds * NS)))
        if self.enc is not None and self._bus is not None:
            bus: Any = self._bus.inner
            for _ in range(64):  # the event stream does not move meanwhile: poll until dry
                before = bus.frames_delivered
                self.enc.poll(0.0)
                if bus.frames_delivered == before:
                    break

    # ------------------------------------------------------------------ output
    def _add(self, stage: str, t0: tuple[float, float]) -> None:
        wall, cpu = stamp()
        self.times_s[stage] += wall - t0[0]
        self.cpu_s[stage] += cpu - t0[1]

    def _emit(self, topic: str, message: Any, log_time_ns: int,
              publish_time_ns: int | None = None,
              pixels: tuple[np.ndarray, ...] | None = None, count: bool = True) -> None:
        self._seq += 1
        heapq.heappush(self._out, (log_time_ns, self._seq,
                                   Decoded(topic, message, log_time_ns, publish_time_ns, pixels)))
        if count:  # the decoded messages (copies of input records are not counted)
            self.counts[topic] += 1

    def _copy_record(self, record: LogRecord, ok: bool) -> None:
        # (timed with the read: called from it)
        self._emit(record.topic, Encoded.of(record) if ok else record.data,
                   record.log_time_ns, record.publish_time_ns, count=False)

    def _release(self, watermark: int | None) -> Iterator[Decoded]:
        while self._out and (watermark is None or self._out[0][0] < watermark):
            yield heapq.heappop(self._out)[2]

    # ------------------------------------------------------------------ perception
    def _perceive(self, frame: Frame) -> None:
        src = self.frames
        msg = self._fp.perceive(frame, src.calibration if src is not None else None)
        if msg is not None:
            self._emit(LANDMARKS_TOPIC, msg, frame.host_ns, pixels=self._fp.last_pixels)

    def _frames_ready(self, now_ns: int, final: bool = False) -> None:
        while self._pending:
            p = self._pending[0]
            # wait for a position one poll period after the frame: the pan's rate and
            # curvature at the frame need the samples either side
            covered = self._fp.covered(p.frame.host_ns)
            if not (covered or final or now_ns >= p.give_up_ns):
                return
            self._pending.popleft()
            self._perceive(p.frame)

    def _next_frame(self) -> None:
        src = self.frames
        if src is None or self._held is not None:
            return
        t0 = stamp()
        frame = None
        while frame is None and not src.ended:  # a record that is no image is counted, skipped
            frame = src.read(0.0)
        self._add("camera_read", t0)
        self._held = frame

    # ------------------------------------------------------------------ the loop
    def messages(self) -> Iterator[Decoded]:
        """Every decoded message, in log-time order (module docstring)."""
        start = stamp()
        tb = ManualTimebase(0)
        self._open(tb)
        inputs = [RAW_CAN] if self.decode_odometry else []
        inputs += [RAW_PTZ, COMMAND_TOPIC] if self.decode_ptz else []
        events_topics = sorted(set(inputs) | self.passthrough | self.copied)
        first = self._first_time(sorted(set(events_topics) | (
            {IMAGE_TOPIC} if self.decode_camera else set())))
        if first is None:
            return
        tb.set_ns(first)
        start_ns = first
        can_first = self._first_time([RAW_CAN]) if self.decode_odometry else None
        ptz_first = self._first_time([RAW_PTZ, "/ptz/serial/tx"]) if self.decode_ptz else None
        if PTZ_TOPIC in self.passthrough:
            self._fp.history = PositionHistory()
        if self.decode_camera and self.copy_frames:
            self.frames = _CopyingFrameSource(self.path, rate=0.0, stale_check="none",
                                              on_record=self._copy_record)
        elif self.decode_camera:
            self.frames = McapFrameSource(self.path, rate=0.0, stale_check="none")
        stream = read_messages([self.path], topics=events_topics)
        records: Iterator[LogRecord] = iter(stream)
        head: LogRecord | None = next(records, None)
        next_diag = start_ns + DIAGNOSTICS_PERIOD_NS
        max_wait_ns = round(0.5 * NS)
        t = start_ns
        last_event_ns = start_ns
        same_t = 0
        try:
            self._next_frame()
            while True:
                cands = [next_diag]
                if head is not None:
                    cands.append(head.log_time_ns)
                if can_first is not None and self.enc is None:
                    cands.append(can_first)
                if ptz_first is not None and self.ptz is None:
                    cands.append(ptz_first)
                if self._ptz_deadline is not None and not self._ptz_done:
                    cands.append(self._ptz_deadline)
                if self._held is not None:
                    cands.append(self._held.host_ns)
                if self._pending:
                    cands.append(self._pending[0].give_up_ns)
                # done: every record read, every frame perceived, and the PTZ conversation
                # over (or 1 s past the last record: a replay that went astray ends too)
                done = head is None and self._held is None and not self._pending and (
                    self.ptz is None or self._ptz_done or self._port is None
                    or self._port.inner.exhausted or t > last_event_ns + NS)
                if done:
                    break
                nxt = min(cands)
                if nxt > t:
                    t, same_t = nxt, 0
                else:  # something is still due now: once more at this instant, then go on
                    same_t += 1
                    if same_t > 3:
                        t, same_t = t + 1, 0
                if t > tb.now_ns():
                    tb.set_ns(t)
                if self.enc is None and can_first is not None and t >= can_first:
                    self._start_encoders()
                if self.ptz is None and ptz_first is not None and t >= ptz_first:
                    self._start_ptz()
                while head is not None and head.log_time_ns <= t:
                    self._event(head)
                    last_event_ns = head.log_time_ns
                    head = next(records, None)
                self._poll_drivers()
                while self._commands and self._commands[0][0] <= t:
                    _, name, kwargs = self._commands.popleft()
                    if self.ptz is None or self._ptz_done:
                        self._p["ptz_commands_without_driver"] += 1
                        continue
                    if name == SHUTDOWN:  # where the recording shut its driver down
                        self._stop_ptz()
                        continue
                    try:
                        issue(self.ptz, name, kwargs)
                        self._p["ptz_commands"] += 1
                    except Exception as exc:  # a command the driver refuses: counted
                        self._p["ptz_commands_refused"] += 1
                        LOG.debug("replayed PTZ command %s refused: %s", name, exc)
                    self._poll_drivers(force_ptz=True)
                while self._held is not None and self._held.host_ns <= t:
                    self._pending.append(_PendingFrame(self._held, self._held.host_ns +
                                                       max_wait_ns))
                    self._held = None
                    self._next_frame()
                self._frames_ready(t)
                if t >= next_diag:
                    self._emit("/diagnostics", self._diagnostics_message(t), t)
                    next_diag += DIAGNOSTICS_PERIOD_NS
                watermark = min(t, self._pending[0].frame.host_ns) if self._pending else t
                out = self._out  # _release(watermark), inline (once per step of the loop)
                while out and out[0][0] < watermark:
                    yield heapq.heappop(out)[2]
            self._frames_ready(t, final=True)
            self.duration_s = (t - start_ns) / NS
            self._close(stream)
            self._emit("/diagnostics", self._diagnostics_message(t), t)
            yield from self._release(None)
        finally:
            self._close(stream)
            self._add("total", start)

    def _stop_ptz(self) -> None:
        assert self.ptz is not None
        t0 = stamp()
        self.ptz.shutdown()  # its stop, answered by the recording as live
        self._ptz_done = True
        self._add("ptz", t0)

    def _poll_drivers(self, force_ptz: bool = False) -> None:
        inner: Any = self._bus.inner if self._bus is not None else None
        if self.enc is not None and inner is not None and inner.frames_delivered < self._can_due:
            # (no recorded frame due: no poll, as in _poll_encoders, and no timing either)
            t0 = stamp()
            self._poll_encoders()
            self._add("odometry", t0)
        if self.ptz is not None and not self._ptz_done and (force_ptz or self._ptz_due or (
                self._ptz_deadline is not None and self._ptz_deadline <= self.tb.now_ns())):
            # a poll with no input due and no deadline passed does nothing: skipped
            self._ptz_due = False
            t0 = stamp()
            port = self._port
            for _ in range(8):  # until nothing due is left unread
                self.ptz.poll(0.0)
                if port is None or not port.is_open or port.inner.in_waiting == 0:
                    break
            self._ptz_deadline = self.ptz.next_deadline_ns()  # it changes only when polled
            self._add("ptz", t0)

    def _poll_encoders(self) -> None:
        """Until the bus handed out every recorded frame due now (the event stream counted
        them; a poll reads a bounded number). No frame due: no poll (it would read nothing)."""
        assert self.enc is not None and self._bus is not None
        bus: Any = self._bus.inner
        for _ in range(64):
            if bus.frames_delivered >= self._can_due:
                return
            before = bus.frames_delivered
            self.enc.poll(0.0)
            if bus.frames_delivered == before:
                return  # the driver's link is down (it counts that)

    def _event(self, record: LogRecord) -> None:
        topic = record.topic
        if topic == RAW_CAN:
            self._can_due += 1  # its backend delivers it; the record tells when
            return
        if topic == RAW_PTZ:
            self._ptz_due = True
            return
        try:
            msg = record.decode()
        except LogError as exc:
            self._p["undecodable_records"] += 1
            LOG.debug("%s at %d: %s", topic, record.log_time_ns, exc)
            return
        if topic == COMMAND_TOPIC:
            try:
                name, kwargs = parse_command(msg.message)
            except (ValueError, AttributeError):
                self._p["ptz_commands_unreadable"] += 1
                return
            self._commands.append((record.log_time_ns, name, kwargs))
            return
        if topic == truth.DETECTIONS_TOPIC:
            self._fp.add_drawn(record.log_time_ns, msg)
        elif topic == truth.LANDMARKS_TOPIC:
            self._fp.truth_landmarks.update(truth.parse_landmarks(msg))
        hist = self._fp.history
        if topic == PTZ_TOPIC and isinstance(msg, PtzState) and hist is not None:
            hist.add(PtzSample(msg.stamp_ns, msg.pan_rad, msg.tilt_rad, msg.zoom))
        if topic in self.passthrough or topic in self.copied:
            self._emit(topic, msg, record.log_time_ns, record.publish_time_ns)

    def _close(self, stream: Any) -> None:
        if getattr(self, "_closed", False):
            return
        self._closed = True
        self.faults = self._fault_report(stream)
        for drv in (self.ptz, self.enc):
            if drv is not None:
                try:
                    drv.shutdown()
                except Exception:
                    LOG.exception("shutting down %s", drv)
        if self._bus is not None:
            self._bus.close()
        if self._port is not None:
            self._port.inner.close()
        if self.frames is not None:
            self.frames.close()
        stream.close()

    # ------------------------------------------------------------------ reporting
    def _fault_report(self, stream: Any | None = None) -> dict[str, dict[str, Any]]:
        out: dict[str, dict[str, Any]] = {}
        if self.enc is not None:
            h = self.enc.health()
            out["odometry"] = {k: getattr(h, k) for k in (
                "frames", "events", "checksum_failures", "decode_errors", "counter_gaps",
                "duplicates", "stale", "outages", "bridged_outages", "resyncs")}
        if self.ptz is not None:
            d = self.ptz.health().as_dict()
            out["ptz"] = {k: d[k] for k in ("positions", "commands", "completed", "failed",
                                            "timeouts", "retries", "junk_bytes", "bad_frames",
                                            "unrecognized", "stale_replies", "link_resets",
                                            "link_failures", "position_failures")}
            out["ptz"]["failures_by_reason"] = dict(d.get("failures_by_reason", {}))
            if self._port is not None:
                out["ptz"]["tx_mismatches"] = self._port.inner.mismatches
        if self.frames is not None:
            c = self.frames.counters
            out["camera"] = {"frames": c.frames, "decode_failures": c.decode_failures,
                             "records": self.frames.records}
        out["perception"] = dict(sorted(self._p.items()))
        if stream is not None:
            reports = getattr(stream, "reports", [])
            out["log"] = {"status": reports[0].status if reports else "unknown",
                          "reason": (reports[0].reason or "") if reports else ""}
        return out

    @property
    def frame_pointing(self) -> list[tuple[int, float, float, float, float]]:
        """Per perceived frame: (stamp_ns, pan_rad, tilt_rad, zoom, pan_std_rad) it was given."""
        return self._fp.frame_pointing

    @property
    def true_landmarks_xy(self) -> dict[int, tuple[float, float]]:
        """The true landmarks (id -> x, y) the log's ``/groundtruth/landmarks`` gave so far."""
        return {k: (v.x_m, v.y_m) for k, v in self._fp.truth_landmarks.items()}

    def fault_counts(self, report: dict[str, dict[str, Any]] | None = None) -> dict[str, int]:
        """One number per kind of fault (what the command's summary prints), from ``report``
        (a :meth:`_fault_report` of this instant) if given."""
        f = report if report is not None else (self.faults or self._fault_report())
        odo, ptz = f.get("odometry", {}), f.get("ptz", {})
        per, cam = f.get("perception", {}), f.get("camera", {})
        return {
            "can_checksum_failures": odo.get("checksum_failures", 0),
            "can_counter_gaps": odo.get("counter_gaps", 0),
            "can_decode_errors": odo.get("decode_errors", 0),
            "ptz_timeouts": ptz.get("timeouts", 0),
            "ptz_garbled": ptz.get("junk_bytes", 0) + ptz.get("bad_frames", 0)
            + ptz.get("unrecognized", 0),
            "ptz_failed_commands": ptz.get("failed", 0),
            "camera_undecodable": cam.get("decode_failures", per.get("frames_undecodable", 0)),
            "frames_without_pointing": per.get("frames_without_pointing", 0),
            "log_truncated": int(f.get("log", {}).get("status") in ("truncated", "damaged")),
        }

    def _diagnostics_message(self, t_ns: int) -> Any:
        from foxglove_schemas_protobuf.Log_pb2 import Log

        report = self._fault_report()
        counts = self.fault_counts(report)
        bad = sum(v for k, v in counts.items())
        msg = Log(level=Log.Level.WARNING if bad else Log.Level.INFO,
                  message=json.dumps({"stages": report, "faults": counts}, sort_keys=True),
                  name="hil.perceive")
        msg.timestamp.FromNanoseconds(t_ns)
        return msg
