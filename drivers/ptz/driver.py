"""PTZ head driver: one interface over Pelco-D, VISCA (serial) and VISCA over IP.

Public API (stable)::

    PtzDriverConfig(protocol="visca", address=1, profile=None, poll_rate_hz=10.0, ...)
        PtzDriverConfig.from_config(mapping)             # unknown keys refused
    PtzPosition(stamp_ns, host_ns, pan_rad, tilt_rad, zoom_ratio, pan_units, tilt_units,
                zoom_units)                              # the driver's events
    CommandResult(kind, submitted_ns, finished_ns, confirmed, position)
    PendingCommand: .kind .done .result .error; .wait(timeout_s=None) -> CommandResult
    PtzDriver(port, clock, config, *, profile=None, port_factory=None, on_event=None,
              label=None, sleep=time.sleep)
        .configure() .activate() .deactivate() .shutdown()   # context manager
        .poll(timeout_s=0.0) -> list[PtzPosition]            # deterministic, no thread
        .start() / .stop()                                   # I/O thread
        .move_to(pan_rad, tilt_rad, zoom_ratio=None, *, speed_rad_s=None, timeout_s=None)
        .drive(pan_rad_s=0.0, tilt_rad_s=0.0, zoom_rate=None, *, duration_s=None)
        .stop_motion() .home() .preset(action, number) .query() -> PtzPosition
        .<command>_nowait(...) -> PendingCommand             # the same without waiting
        .history: PositionHistory; .pointing_at(stamp_ns) -> Pointing
        .next_deadline_ns() -> int | None                    # when poll() next has work
        .health() -> PtzHealth                               # a DeviceHealth

Units: SI throughout (``pan_rad`` positive left, ``tilt_rad`` positive up, ``zoom_ratio`` 1.0
at the wide end); a model profile (:mod:`drivers.ptz.profiles`) converts to the head's units.

Blocking calls return when the command *completed*: VISCA's completion ``z0 5y FF`` (not its
ACK); a Pelco-D move (no acknowledgement in the protocol) when the polled position is within
``arrival_tolerance_deg`` of the target; a Pelco-D drive, stop or preset when its bytes were
written (``confirmed=False``: nothing can confirm it). A failure raises
:class:`~drivers.ptz.errors.PtzCommandError` (a timeout :class:`PtzTimeoutError`) with the
state machine's :class:`~drivers.ptz.session.FailureReason`. The command timeouts run on the
injected clock in the state machine; ``wait`` also has a wall-clock guard (``timeout_s``,
default: the command's timeout plus its replies' and 1 s) so a stalled poll loop cannot hang
a caller. Without the I/O thread, ``wait`` runs :meth:`poll` and the injected ``sleep`` in
turns (every ``pump_interval_s``), its guard on the injected clock: a test with a manual clock
and a ``sleep`` that advances it (and serves a simulator) is exact.

Around the state machines (:mod:`.visca_session`, :mod:`.pelco_session`), the driver:

- opens the port through its factory (``open_serial`` or :func:`drivers.ptz.udp.open_udp`,
  tapped: every byte both ways on ``/ptz/serial/rx`` and ``/ptz/serial/tx``) and reopens it
  with back-off after a failure (:class:`~drivers.lifecycle.ReopeningDriver`); after every
  (re)open it sends a stop (``stop_on_open``) and calls the session's ``reset`` (VISCA:
  IF_Clear or the IP control RESET; queued commands wait for the answer);
- treats ``max_consecutive_timeouts`` commands in a row without any reply as a lost link
  (a UDP camera that went away is silent, not an error);
- polls the position at ``poll_rate_hz`` (VISCA: pan-tilt and zoom inquiries; Pelco-D: the
  three position queries) and adds each answer to :attr:`history` as a
  :class:`~drivers.ptz.history.PtzSample` stamped at the midpoint between the pan/tilt query's
  send and its answer's arrival (injected clock): "where did it point at time t" is
  :meth:`pointing_at`, with the history's interpolation and extrapolation limits;
- sends a stop, whatever the camera answers, when it deactivates (``stop_on_shutdown``),
  when a motion command fails (except when a stop superseded it), when the poll loop raises,
  and at the end of a timed drive (in ``finally``).

Not done: focus, iris and other camera settings; CommandCancel; VISCA over TCP; more than
one camera per port (the address is fixed per driver).
"""

from __future__ import annotations

import contextlib
import logging
import math
import select
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, fields
from typing import Any, Literal

from drivers.errors import ConfigError, LifecycleError, TransportError
from drivers.lifecycle import LifecycleState, ReopeningDriver, ReopenPolicy
from drivers.ptz.errors import PtzCommandError, PtzRangeError, PtzTimeoutError
from drivers.ptz.history import Pointing, PositionHistory, PtzSample
from drivers.ptz.pelco import (
    PelcoAxis,
    PelcoDrive,
    PelcoExtended,
    PelcoOpcode,
    PelcoPositionResponse,
    PelcoPreset,
    PelcoQuery,
    PelcoSetPosition,
)
from drivers.ptz.pelco import PresetAction as PelcoPresetAction
from drivers.ptz.pelco_session import PelcoSession
from drivers.ptz.profiles import PtzProfile, load_profile
from drivers.ptz.session import (
    Acknowledged,
    Answered,
    Completed,
    Event,
    Failed,
    FailureReason,
    LinkReady,
    Send,
)
from drivers.ptz.visca import (
    PanTiltAbsolute,
    PanTiltDrive,
    PanTiltHome,
    PanTiltPosition,
    PanTiltPositionInquiry,
    Preset,
    PresetAction,
    ZoomDirect,
    ZoomDrive,
    ZoomPosition,
    ZoomPositionInquiry,
)
from drivers.ptz.visca_session import ViscaIpSession, ViscaSerialSession, ViscaSessionConfig
from hil_base.checks import Flag, Integer, Real, Text, check_fields, rule
from hil_base.clock import Clock
from hil_base.frozen import fast_init

LOG = logging.getLogger(__name__)

MS = 1_000_000
NS = 1_000_000_000
PROTOCOLS = ("pelco-d", "visca", "visca-ip")
DEFAULT_PROFILES = {"pelco-d": "pelco-d-generic", "visca": "sony-evi-d70",
                    "visca-ip": "sony-evi-d70"}
PresetVerb = Literal["set", "recall", "clear"]
_REFUSALS = frozenset({FailureReason.NOT_EXECUTABLE, FailureReason.SYNTAX,
                       FailureReason.MESSAGE_LENGTH, FailureReason.BUFFER_FULL,
                       FailureReason.DEVICE_ERROR, FailureReason.BAD_ANSWER,
                       FailureReason.SEQUENCE, FailureReason.NO_SOCKET})
#: failures of the driver's own stops that are expected (the stop sent at open, before reset)
_EXPECTED = frozenset({FailureReason.LINK_RESET, FailureReason.SUPERSEDED})
_ARRIVAL_POLL_NS = 100 * MS  # Pelco-D moves with polling off: poll at 10 Hz while one waits


# ------------------------------------------------------------------------------- config
@dataclass(frozen=True, slots=True)
class PtzDriverConfig:
    """The driver's settings (a ``[ptz]`` table's keys; docs/ptz.md, "Timing")."""

    protocol: str = rule(Text(choices=PROTOCOLS), "visca")
    address: int = rule(Integer(ge=0, le=255), 1)  #: VISCA 1..7, Pelco-D 0..255
    profile: str | None = rule(Text(optional=True), None)  #: name or .toml path; None: default
    baudrate: int = rule(Integer("baud", ge=1), 9600)
    poll_rate_hz: float = rule(Real("Hz", ge=0, le=100), 10.0)  #: 0: no position polling
    reply_timeout_s: float = rule(Real("s", gt=0), 0.25)
    completion_timeout_s: float = rule(Real("s", gt=0), 2.0)  #: drives, stops, preset set
    move_timeout_s: float = rule(Real("s", gt=0), 30.0)  #: moves, home, preset recall
    buffer_full_retries: int = rule(Integer(ge=0, le=100), 3)
    retry_delay_s: float = rule(Real("s", ge=0), 0.05)
    window: int = rule(Integer(ge=1, le=16), 1)
    ip_retransmits: int = rule(Integer(ge=0, le=100), 2)
    max_consecutive_timeouts: int = rule(Integer(ge=1), 5)  #: then the link counts as lost
    arrival_tolerance_deg: float = rule(Real("deg", gt=0), 0.1)  #: Pelco-D move completion
    arrival_tolerance_zoom: float = rule(Real("", gt=0), 0.05)  #: ... in zoom ratio
    stop_on_open: bool = rule(Flag(), True)
    stop_on_shutdown: bool = rule(Flag(), True)
    stop_on_error: bool = rule(Flag(), True)
    stop_wait_s: float = rule(Real("s", ge=0), 0.3)  #: shutdown: wait this long for its answer
    write_timeout_s: float = rule(Real("s", gt=0), 1.0)
    history_capacity: int = rule(Integer(ge=2), 4096)
    history_max_gap_s: float = rule(Real("s", gt=0), 0.5)
    history_max_extrapolation_s: float = rule(Real("s", ge=0), 0.1)
    reopen_initial_s: float = rule(Real("s", gt=0), 0.1)
    reopen_max_s: float = rule(Real("s", gt=0), 5.0)

    def __post_init__(self) -> None:
        check_fields(self, ConfigError, "PTZ driver")
        if self.protocol != "pelco-d" and not 1 <= self.address <= 7:
            raise ConfigError(f"PTZ driver: address must be 1..7 for {self.protocol}, "
                              f"got {self.address}")
        if self.reopen_max_s < self.reopen_initial_s:
            raise ConfigError("PTZ driver: reopen_max_s must be >= reopen_initial_s")

    @classmethod
    def from_config(cls, config: Mapping[str, Any], *,
                    ignore: Iterable[str] = ()) -> PtzDriverConfig:
        """Keys are the field names (``ignore``: keys of the caller's own, e.g. ``port``)."""
        known = set(cls.__dataclass_fields__)
        unknown = set(config) - known - set(ignore)
        if unknown:
            raise ConfigError(f"PTZ driver config: unknown keys {sorted(unknown)}")
        return cls(**{k: v for k, v in config.items() if k in known})

    @property
    def profile_name(self) -> str:
        return self.profile or DEFAULT_PROFILES[self.protocol]

    def load_profile(self) -> PtzProfile:
        """The model profile; ConfigError if it is for the other protocol."""
        profile = load_profile(self.profile_name)
        wanted = "pelco-d" if self.protocol == "pelco-d" else "visca"
        if profile.protocol != wanted:
            raise ConfigError(f"PTZ driver: profile {profile.name} is for {profile.protocol}, "
                              f"not {self.protocol}")
        return profile

    def session_config(self) -> ViscaSessionConfig:
        return ViscaSessionConfig(
            reply_timeout_ns=round(self.reply_timeout_s * NS),
            completion_timeout_ns=round(self.completion_timeout_s * NS),
            move_timeout_ns=round(self.move_timeout_s * NS),
            buffer_full_retries=self.buffer_full_retries,
            retry_delay_ns=round(self.retry_delay_s * NS),
            window=self.window,
            ip_retransmits=self.ip_retransmits,
        )


# ------------------------------------------------------------------------------- events
@fast_init
@dataclass(frozen=True, slots=True)
class PtzPosition:
    """One polled position: SI units and the head's own; ``stamp_ns`` = the estimated time the
    head was there (query/answer midpoint), ``host_ns`` = when the answer arrived."""

    stamp_ns: int
    host_ns: int
    pan_rad: float
    tilt_rad: float
    zoom_ratio: float
    pan_units: int
    tilt_units: int
    zoom_units: int | None


@dataclass(frozen=True, slots=True)
class CommandResult:
    """A finished command. ``confirmed`` False: sent, but the protocol cannot confirm it
    (Pelco-D), or the camera said it had executed it without its completion (VISCA over IP)."""

    kind: str
    submitted_ns: int
    finished_ns: int
    confirmed: bool = True
    position: PtzPosition | None = None  #: for ``query``
    sent_ns: int | None = None  #: when its first message went out (later if it was queued)


class PendingCommand:
    """A command in flight (the ``*_nowait`` methods return one)."""

    def __init__(self, driver: PtzDriver, kind: str, submitted_ns: int, guard_s: float) -> None:
        self._driver = driver
        self.kind = kind
        self.submitted_ns = submitted_ns
        self.guard_s = guard_s
        self._event = threading.Event()
        self._result: CommandResult | None = None
        self._error: PtzCommandError | None = None

    @property
    def done(self) -> bool:
        return self._event.is_set()

    @property
    def result(self) -> CommandResult | None:
        return self._result

    @property
    def error(self) -> PtzCommandError | None:
        return self._error

    def _finish(self, result: CommandResult | None, error: PtzCommandError | None) -> None:
        if self._event.is_set():
            return
        self._result, self._error = result, error
        self._event.set()

    def wait(self, timeout_s: float | None = None) -> CommandResult:
        """Wait until the command finished (wall-clock guard ``timeout_s``, default
        :attr:`guard_s`); its result, or raise its :class:`PtzCommandError`."""
        guard_s = self.guard_s if timeout_s is None else timeout_s
        self._driver._wait_for(self, guard_s)
        if not self._event.is_set():
            raise PtzTimeoutError(f"PTZ {self.kind}: not finished after {guard_s:.3g} s",
                                  kind=self.kind, reason=FailureReason.TIMEOUT)
        if self._error is not None:
            raise self._error
        assert self._result is not None
        return self._result

    def __repr__(self) -> str:
        state = "failed" if self._error else "done" if self.done else "pending"
        return f"PendingCommand({self.kind!r}, {state})"


# ------------------------------------------------------------------------------- health
@dataclass(frozen=True, slots=True)
class PtzHealth:
    commands: int  #: driver commands submitted (a move may be several protocol messages)
    completed: int
    failed: int
    unconfirmed: int  #: completed without the camera confirming it
    timeouts: int  #: messages without a reply or completion in time
    retries: int  #: buffer-full retries
    retransmits: int  #: VISCA over IP resends
    refusals: int  #: not executable, syntax, length, buffer full (after retries), errors
    superseded: int
    link_resets: int  #: commands failed by a link reset
    resets: int  #: session resets (every open, and lost coherence)
    stops_sent: int
    positions: int
    position_failures: int  #: polls whose pan/tilt answer failed
    history_rejected: int
    bytes_received: int
    bytes_sent: int
    unsent_bytes: int  #: bytes for a link that was down
    read_errors: int
    write_errors: int
    junk_bytes: int
    bad_frames: int
    unrecognized: int
    stale_replies: int
    late_completions: int
    unsolicited: int
    ignored: int
    callback_errors: int
    loop_errors: int
    link_failures: int
    reopen_count: int
    reopen_failures: int
    port_open: bool
    link_ready: bool
    failures_by_reason: dict[str, int] = field(default_factory=dict)

    def fault_count(self) -> int:
        """Timeouts, retries, retransmissions, refusals, bad bytes, failed reads and writes."""
        return (self.timeouts + self.retries + self.retransmits + self.refusals
                + self.read_errors + self.write_errors + self.junk_bytes + self.bad_frames)

    def activity(self) -> int:
        return self.bytes_received

    def as_dict(self) -> dict[str, Any]:
        """``dataclasses.asdict``, without its recursion (every field is a number or a flag,
        but ``failures_by_reason``: copied): the replay asks once a second."""
        out = {name: getattr(self, name) for name in _HEALTH_FIELDS}
        out["failures_by_reason"] = dict(self.failures_by_reason)
        return out


_HEALTH_FIELDS = tuple(f.name for f in fields(PtzHealth))


@dataclass(slots=True)
class _Counters:
    commands: int = 0
    completed: int = 0
    failed: int = 0
    unconfirmed: int = 0
    arrival_timeouts: int = 0
    stops_sent: int = 0
    positions: int = 0
    position_failures: int = 0
    bytes_received: int = 0
    bytes_sent: int = 0
    unsent_bytes: int = 0
    read_errors: int = 0
    write_errors: int = 0
    callback_errors: int = 0
    failures: Counter[str] = field(default_factory=Counter)


# ----------------------------------------------------------------------- bookkeeping
@dataclass(eq=False)
class _Op:
    """A driver command: one or more protocol messages (tickets)."""

    kind: str
    pending: PendingCommand
    tickets: set[int]
    motion: bool
    internal: bool = False
    confirmed: bool = True
    #: Pelco-D moves: (pan_rad, tilt_rad, zoom_ratio) to arrive at, and by when
    target: tuple[float | None, float | None, float | None] | None = None
    deadline_ns: int | None = None
    sent_ns: int | None = None


@dataclass(eq=False)
class _Cycle:
    """One position poll: the inquiries of one sample."""

    axes: dict[int, str]  # ticket -> "pan_tilt" | "zoom" | "pan" | "tilt"
    waiter: PendingCommand | None = None
    answers: dict[str, int] = field(default_factory=dict)
    spans: dict[str, tuple[int, int]] = field(default_factory=dict)  # axis -> (sent, answered)
    failed: dict[str, str] = field(default_factory=dict)


def _wrap(angle_rad: float) -> float:
    return (angle_rad + math.pi) % (2 * math.pi) - math.pi


def _one_line(exc: BaseException) -> str:
    lines = str(exc).strip().splitlines()
    return lines[0] if lines else type(exc).__name__


def _sign(x: float) -> int:
    return 1 if x > 0 else -1 if x < 0 else 0


# ------------------------------------------------------------------------------- driver
class PtzDriver(ReopeningDriver[PtzPosition, Any]):
    """A PTZ head on a serial port (Pelco-D, VISCA) or a :class:`~drivers.ptz.udp.UdpPort`
    (VISCA over IP). See the module docstring."""

    link_name = "PTZ link"
    pump_interval_s = 0.001  #: without the thread, a blocking call polls this often

    def __init__(
        self,
        port: Any | None,
        clock: Clock,
        config: PtzDriverConfig | None = None,
        *,
        profile: PtzProfile | None = None,
        port_factory: Callable[[], Any] | None = None,
        on_event: Callable[[PtzPosition], None] | None = None,
        label: str | None = None,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        config = config or PtzDriverConfig()
        if port is None and port_factory is None:
            raise ConfigError("PtzDriver needs a port or a port_factory")
        super().__init__(port, clock, factory=port_factory,
                         policy=ReopenPolicy(config.reopen_initial_s, config.reopen_max_s),
                         label=label)
        self.config = config
        self.profile = profile or config.load_profile()
        wanted = "pelco-d" if config.protocol == "pelco-d" else "visca"
        if self.profile.protocol != wanted:
            raise ConfigError(f"PTZ driver: profile {self.profile.name} is for "
                              f"{self.profile.protocol}, not {config.protocol}")
        self.session: Any
        if config.protocol == "pelco-d":
            self.session = PelcoSession(config.address,
                                        reply_timeout_ns=round(config.reply_timeout_s * NS))
        elif config.protocol == "visca":
            self.session = ViscaSerialSession(config.session_config(), address=config.address)
        else:
            self.session = ViscaIpSession(config.session_config())
        self.history = PositionHistory(
            config.history_capacity, max_gap_ns=round(config.history_max_gap_s * NS),
            max_extrapolation_ns=round(config.history_max_extrapolation_s * NS))
        self._on_event = on_event
        self._sleep = sleep
        self._io = threading.RLock()
        self._n = _Counters()
        self._ops: dict[int, _Op] = {}
        self._arrivals: list[_Op] = []
        self._cycles: dict[int, _Cycle] = {}
        self._poll_cycle: _Cycle | None = None
        self._sent_ns: dict[int, int] = {}
        self._internal_tickets: set[int] = set()
        self._poll_period_ns = round(NS / config.poll_rate_hz) if config.poll_rate_hz else 0
        self._next_poll_ns: int | None = None
        self._consecutive_timeouts = 0
        self._dead_reason: str | None = None
        self._stop_wanted: str | None = None
        self._last_zoom_units: int | None = None
        self._opened_once = False
        self._open_stops: set[int] = set()  # stops sent at open that commands wait for
        self._held: list[Callable[[int, Any], None]] = []  # ... the commands waiting
        self._held_ops: list[PendingCommand] = []

    # ------------------------------------------------------------------ properties
    @property
    def port(self) -> Any | None:
        return self._transport

    @property
    def protocol(self) -> str:
        return self.config.protocol

    @property
    def latest(self) -> PtzSample | None:
        """The newest position sample (None before the first)."""
        with self._io:
            return self.history.latest

    def pointing_at(self, stamp_ns: int) -> Pointing:
        """Where the head pointed at ``stamp_ns`` (:meth:`PositionHistory.at`); raises
        :class:`~drivers.ptz.errors.PointingUnavailableError` outside the history's limits."""
        with self._io:
            return self.history.at(stamp_ns)

    def next_deadline_ns(self) -> int | None:
        """When :meth:`poll` next has work that no input starts (a reply timeout, a retry or
        release, the position poll, a Pelco-D arrival deadline, the reopen after a failure);
        None: nothing is scheduled. A loop on a manual clock polls exactly then, so a stepped
        run does what a threaded one does, at exact times."""
        with self._io:
            if self._transport is None:
                return self._reopen_at_ns if self._factory is not None else None
            times = [t for t in (self.session.next_deadline_ns(), self._next_poll_due())
                     if t is not None]
            times += [op.deadline_ns for op in self._arrivals if op.deadline_ns is not None]
            return min(times) if times else None

    # ------------------------------------------------------------ transport hooks
    def _prepare_transport(self, transport: Any) -> None:
        if not getattr(transport, "datagrams", False):
            if getattr(transport, "baudrate", self.config.baudrate) != self.config.baudrate:
                transport.baudrate = self.config.baudrate
            if getattr(transport, "write_timeout", None) != self.config.write_timeout_s:
                with contextlib.suppress(AttributeError, ValueError):
                    transport.write_timeout = self.config.write_timeout_s
        if transport.timeout != 0:
            transport.timeout = 0
        with self._io:
            now = self._clock.now_ns()
            reason = "port reopened" if self._opened_once else "port opened"
            self._opened_once = True
            out: list[PtzPosition] = []
            # serial: the stop goes before the resync (its replies are dropped as stale while
            # IF_Clear is answered, and IF_Clear empties the sockets); IP: after the control
            # RESET, and commands wait until it finished (a stop holds a socket for a while)
            stop_first = self.config.protocol != "visca-ip"
            if self.config.stop_on_open and stop_first:
                self._stop_at_open(now, transport, track=False)
            events = self.session.reset(now, reason)
            self._handle(events, now, out, transport, raise_errors=True)
            if self.config.stop_on_open and not stop_first:
                self._stop_at_open(now, transport, track=True)
            self._consecutive_timeouts = 0
            self._dead_reason = None
            if self._next_poll_ns is None or self._next_poll_ns < now:
                self._next_poll_ns = now

    def _stop_at_open(self, now: int, transport: Any, *, track: bool) -> None:
        for command in self._stop_commands():
            sub = self.session.submit(command, now)
            if sub.awaits_reply:
                self._internal_tickets.add(sub.ticket)
                if track:
                    self._open_stops.add(sub.ticket)
            self._n.stops_sent += 1
            self._write(transport, sub.data, raise_errors=True)

    def _release_transport(self, transport: Any) -> None:
        transport.close()

    def _on_link_lost(self) -> None:
        with self._io:
            now = self._clock.now_ns()
            out: list[PtzPosition] = []
            self._handle(self.session.reset(now, "link lost"), now, out, None)
            self._fail_cycles("link lost")
            self._drop_held("the link was lost")

    # ------------------------------------------------------------------- lifecycle
    def _on_deactivate(self) -> None:
        port = self._transport
        if port is not None and self.config.stop_on_shutdown:
            stop = self._submit("stop", self._stop_commands(), motion=False, internal=True)
            self._pump(lambda: stop.done or self._transport is None, self.config.stop_wait_s)
            if not stop.done:
                LOG.info("%s: no answer to the stop sent on shutdown within %.3g s", self.label,
                         self.config.stop_wait_s)
        with self._io:
            for op in {id(o): o for o in [*self._ops.values(), *self._arrivals]}.values():
                self._fail_op(op, PtzCommandError(f"PTZ {op.kind}: the driver stopped",
                                                  kind=op.kind), count=False)
            self._ops.clear()
            self._arrivals.clear()
            self._fail_cycles("the driver stopped")
            self._drop_held("the driver stopped")

    # ----------------------------------------------------------------------- I/O
    def _write(self, port: Any | None, data: bytes, *, raise_errors: bool = False) -> bool:
        if not data:
            return True
        if port is None:
            self._n.unsent_bytes += len(data)
            return False
        try:
            port.write(data)
        except Exception as exc:
            self._n.write_errors += 1
            if raise_errors:
                raise
            self._dead_reason = f"write failed: {_one_line(exc)}"
            return False
        self._n.bytes_sent += len(data)
        return True

    def _read_chunks(self, port: Any, wait_s: float) -> list[bytes]:
        fileno = getattr(port, "fileno", None)
        if wait_s > 0 and fileno is not None:
            try:
                fd = fileno()
            except Exception:
                fd = None
            if fd is not None:
                ready, _, _ = select.select([fd], [], [], wait_s)
                if not ready:
                    return []
                wait_s = 0.0
        if wait_s > 0:
            port.timeout = wait_s  # no file descriptor (a replay port): let read() wait
        try:
            if getattr(port, "datagrams", False):
                first = bytes(port.read(65536))
                if not first:
                    return []
                chunks = [first]
                if port.timeout:
                    port.timeout = 0
                while len(chunks) < 64:
                    more = bytes(port.read(65536))
                    if not more:
                        break
                    chunks.append(more)
                return chunks
            waiting = port.in_waiting
            data = bytes(port.read(waiting if waiting else 1))
            if data:
                more = port.in_waiting
                if more:
                    data += bytes(port.read(more))
            return [data] if data else []
        finally:
            if wait_s > 0:
                port.timeout = 0

    def _wait_s(self, now_ns: int, timeout_s: float) -> float:
        times = [t for t in (self.session.next_deadline_ns(), self._next_poll_due())
                 if t is not None]
        times += [op.deadline_ns for op in self._arrivals if op.deadline_ns is not None]
        if not times:
            return timeout_s
        return max(0.0, min(timeout_s, (min(times) - now_ns) / NS))

    def _poll(self, timeout_s: float) -> list[PtzPosition]:
        out: list[PtzPosition] = []
        try:
            with self._io:
                port = self._link_transport()
                if port is None:
                    return out
                if self._dead_reason is not None:
                    self._link_failed(self._dead_reason)
                    return out
                now = self._clock.now_ns()
                self._service(now, out, port)
                wait_s = self._wait_s(now, timeout_s) if not out else 0.0
            try:
                chunks = self._read_chunks(port, wait_s)
            except Exception as exc:
                with self._io:
                    if self._transport is port:
                        self._n.read_errors += 1
                        self._link_failed(f"read failed: {_one_line(exc)}")
                return out
            with self._io:
                if self._transport is port:
                    now = self._clock.now_ns()
                    for chunk in chunks:
                        self._n.bytes_received += len(chunk)
                        self._handle(self.session.feed(chunk, now), now, out, port)
                    if chunks:
                        self._service(now, out, port)
                    if self._dead_reason is not None:
                        self._link_failed(self._dead_reason)
            return out
        except Exception:
            if self.config.stop_on_error:
                with contextlib.suppress(Exception), self._io:
                    self._send_stop(self._clock.now_ns(), "poll loop error")
            raise
        finally:
            self._emit(out)

    def _emit(self, out: list[PtzPosition]) -> None:
        if self._on_event is None:
            return
        for event in out:
            try:
                self._on_event(event)
            except Exception:
                self._n.callback_errors += 1
                LOG.exception("%s: position callback failed", self.label)

    # ----------------------------------------------------------- the state machine
    def _service(self, now: int, out: list[PtzPosition], port: Any) -> None:
        """Timeouts and releases due, Pelco-D arrival deadlines, the position poll."""
        self._handle(self.session.poll(now), now, out, port)
        for op in [o for o in self._arrivals if o.deadline_ns is not None
                   and o.deadline_ns <= now]:
            self._arrivals.remove(op)
            self._n.arrival_timeouts += 1
            self._consecutive_timeouts += 1
            self._fail_op(op, PtzTimeoutError(
                f"PTZ {op.kind}: the head did not reach the target in time", kind=op.kind,
                reason=FailureReason.TIMEOUT))
            if op.motion and self.config.stop_on_error:
                self._stop_wanted = f"{op.kind} timed out"
        due = self._next_poll_due()
        if due is not None and now >= due:
            if self._poll_cycle is None and self.session.ready and not self._open_stops:
                self._poll_cycle = self._start_cycle(now, port, None)
            period = self._poll_period_ns or _ARRIVAL_POLL_NS
            base = self._next_poll_ns if self._next_poll_ns is not None else now
            self._next_poll_ns = base + period * max(1, (now - base) // period + 1)
        self._after(now, out, port)

    def _next_poll_due(self) -> int | None:
        if self._poll_period_ns or self._arrivals:
            return self._next_poll_ns
        return None

    def _drop_held(self, why: str) -> None:
        self._open_stops.clear()
        self._held.clear()
        for pending in self._held_ops:
            pending._finish(None, PtzCommandError(f"PTZ {pending.kind}: {why}", kind=pending.kind))
        self._held_ops.clear()

    def _release_held(self, now: int, port: Any) -> None:
        held, self._held = self._held, []
        self._held_ops.clear()
        for send in held:
            send(now, port)

    def _after(self, now: int, out: list[PtzPosition], port: Any) -> None:
        if self._held and not self._open_stops:
            self._release_held(now, port)
        if self._consecutive_timeouts >= self.config.max_consecutive_timeouts \
                and self._dead_reason is None:
            self._dead_reason = (f"no reply to {self._consecutive_timeouts} messages in a row")
            self._consecutive_timeouts = 0
        if self._stop_wanted is not None:
            why, self._stop_wanted = self._stop_wanted, None
            self._send_stop(now, why)

    def _handle(self, events: list[Event], now: int, out: list[PtzPosition], port: Any,
                *, raise_errors: bool = False) -> None:
        for event in events:
            if isinstance(event, Send):
                if event.ticket is not None:
                    self._sent_ns[event.ticket] = now
                    op = self._ops.get(event.ticket)
                    if op is not None and op.sent_ns is None:
                        op.sent_ns = now
                self._write(port, event.data, raise_errors=raise_errors)
            elif isinstance(event, Acknowledged | LinkReady):
                self._replied()
            elif isinstance(event, Completed):
                self._replied()
                self._on_done(event.ticket, now, event.confirmed)
            elif isinstance(event, Answered):
                self._replied()
                self._on_answer(event, now, out)
            elif isinstance(event, Failed):
                self._on_failed(event, now, out)
        if not raise_errors:
            self._after(now, out, port)

    def _replied(self) -> None:
        """The camera answered: the link works (the reopen back-off restarts)."""
        self._consecutive_timeouts = 0
        self._link_ok()

    def _on_done(self, ticket: int, now: int, confirmed: bool) -> None:
        self._sent_ns.pop(ticket, None)
        self._open_stops.discard(ticket)
        if ticket in self._internal_tickets:
            self._internal_tickets.discard(ticket)
        op = self._ops.pop(ticket, None)
        if op is None:
            return
        op.tickets.discard(ticket)
        op.confirmed &= confirmed
        if not op.tickets and op.target is None:
            self._complete_op(op, now)

    def _on_failed(self, event: Failed, now: int, out: list[PtzPosition]) -> None:
        self._sent_ns.pop(event.ticket, None)
        self._open_stops.discard(event.ticket)
        if event.reason is FailureReason.TIMEOUT:
            self._consecutive_timeouts += 1
        internal = event.ticket in self._internal_tickets
        self._internal_tickets.discard(event.ticket)
        cycle = self._cycles.pop(event.ticket, None)
        if cycle is not None:
            axis = cycle.axes.pop(event.ticket)
            cycle.failed[axis] = f"{event.reason.value}: {event.detail}"
            self._n.failures[event.reason.value] += 1
            self._cycle_progress(cycle, now, out)
            return
        op = self._ops.pop(event.ticket, None)
        if op is None:
            if internal and event.reason not in _EXPECTED:
                self._n.failures[event.reason.value] += 1  # a stop the driver sent itself
            return
        for other in op.tickets - {event.ticket}:
            self._ops.pop(other, None)  # the rest of a failed command is not waited for
        op.tickets.clear()
        if op in self._arrivals:
            self._arrivals.remove(op)
        cls = PtzTimeoutError if event.reason is FailureReason.TIMEOUT else PtzCommandError
        detail = event.detail if event.detail.startswith(event.reason.value) else (
            f"{event.reason.value} ({event.detail})" if event.detail else event.reason.value)
        self._fail_op(op, cls(f"PTZ {op.kind} failed: {detail}", kind=op.kind,
                              reason=event.reason, status=event.status), reason=event.reason)
        if (op.motion and not op.internal and self.config.stop_on_error
                and event.reason not in (FailureReason.SUPERSEDED, FailureReason.LINK_RESET)):
            self._stop_wanted = f"{op.kind} failed ({event.reason.value})"

    def _complete_op(self, op: _Op, now: int, position: PtzPosition | None = None) -> None:
        if op.pending.done:
            return
        self._n.completed += 1
        if not op.confirmed:
            self._n.unconfirmed += 1
        op.pending._finish(CommandResult(op.kind, op.pending.submitted_ns, now, op.confirmed,
                                         position, op.sent_ns), None)

    def _fail_op(self, op: _Op, error: PtzCommandError, *, count: bool = True,
                 reason: FailureReason | None = None) -> None:
        if op.pending.done:
            return
        why = reason or error.reason
        if count and not op.internal:
            self._n.failed += 1
            self._n.failures[why.value if why is not None else "driver"] += 1
        elif count and why is not None and why not in _EXPECTED:
            self._n.failures[why.value] += 1  # a stop the driver sent itself
        op.pending._finish(None, error)

    # ------------------------------------------------------------- position polls
    def _position_inquiries(self) -> list[tuple[str, Any]]:
        a = self.config.address
        if self.config.protocol == "pelco-d":
            return [("pan", PelcoQuery(a, PelcoAxis.PAN)), ("tilt", PelcoQuery(a, PelcoAxis.TILT)),
                    ("zoom", PelcoQuery(a, PelcoAxis.ZOOM))]
        return [("pan_tilt", PanTiltPositionInquiry(a)), ("zoom", ZoomPositionInquiry(a))]

    def _start_cycle(self, now: int, port: Any, waiter: PendingCommand | None) -> _Cycle:
        cycle = _Cycle({}, waiter)
        for axis, command in self._position_inquiries():
            sub = self.session.submit(command, now)
            cycle.axes[sub.ticket] = axis
            self._cycles[sub.ticket] = cycle
            if sub.data:
                self._sent_ns[sub.ticket] = now
                self._write(port, sub.data)
        return cycle

    def _on_answer(self, event: Answered, now: int, out: list[PtzPosition]) -> None:
        sent = self._sent_ns.pop(event.ticket, now)
        cycle = self._cycles.pop(event.ticket, None)
        if cycle is None:
            return
        axis = cycle.axes.pop(event.ticket)
        answer = event.answer
        cycle.spans[axis] = (sent, now)
        if isinstance(answer, PanTiltPosition):
            cycle.answers["pan"], cycle.answers["tilt"] = answer.pan_position, answer.tilt_position
        elif isinstance(answer, ZoomPosition):
            cycle.answers["zoom"] = answer.position
        elif isinstance(answer, PelcoPositionResponse):
            cycle.answers[answer.axis.value] = answer.value
        self._cycle_progress(cycle, now, out)

    def _cycle_progress(self, cycle: _Cycle, now: int, out: list[PtzPosition]) -> None:
        if cycle.axes:
            return  # answers still to come
        if cycle is self._poll_cycle:
            self._poll_cycle = None
        if "pan" not in cycle.answers or "tilt" not in cycle.answers:
            self._n.position_failures += 1
            why = "; ".join(f"{k} {v}" for k, v in cycle.failed.items()) or "no answer"
            if cycle.waiter is not None:
                reason = (FailureReason.TIMEOUT if "timeout" in why else None)
                cls = PtzTimeoutError if reason is FailureReason.TIMEOUT else PtzCommandError
                cycle.waiter._finish(None, cls(f"PTZ query failed: {why}", kind="query",
                                               reason=reason))
            return
        zoom_units = cycle.answers.get("zoom", self._last_zoom_units)
        zoom_ratio = self.profile.zoom.min_ratio
        if zoom_units is not None:
            try:
                zoom_ratio = self.profile.zoom.to_ratio(zoom_units)
                self._last_zoom_units = zoom_units
            except PtzRangeError:  # e.g. a digital zoom position beyond the profile's table
                self._n.failures["zoom_out_of_table"] += 1
                fallback = self._last_zoom_units
                zoom_ratio = (self.profile.zoom.to_ratio(fallback) if fallback is not None
                              else self.profile.zoom.min_ratio)
        spans = [cycle.spans[a] for a in ("pan_tilt", "pan", "tilt") if a in cycle.spans]
        first_sent = min(s for s, _ in spans)
        last_answer = max(a for _, a in spans)
        position = PtzPosition(
            stamp_ns=(first_sent + last_answer) // 2, host_ns=last_answer,
            pan_rad=self.profile.pan.to_rad(cycle.answers["pan"]),
            tilt_rad=self.profile.tilt.to_rad(cycle.answers["tilt"]),
            zoom_ratio=zoom_ratio, pan_units=cycle.answers["pan"],
            tilt_units=cycle.answers["tilt"], zoom_units=zoom_units)
        self.history.add(PtzSample(position.stamp_ns, position.pan_rad, position.tilt_rad,
                                   position.zoom_ratio))
        self._n.positions += 1
        out.append(position)
        if cycle.waiter is not None:
            cycle.waiter._finish(CommandResult("query", cycle.waiter.submitted_ns, now, True,
                                               position), None)
        self._check_arrivals(position, now)

    def _check_arrivals(self, position: PtzPosition, now: int) -> None:
        tol = math.radians(self.config.arrival_tolerance_deg)
        for op in list(self._arrivals):
            assert op.target is not None
            pan, tilt, zoom = op.target
            if ((pan is None or abs(_wrap(position.pan_rad - pan)) <= tol)
                    and (tilt is None or abs(position.tilt_rad - tilt) <= tol)
                    and (zoom is None
                         or abs(position.zoom_ratio - zoom) <= self.config.arrival_tolerance_zoom)):
                self._arrivals.remove(op)
                self._complete_op(op, now)

    def _fail_cycles(self, why: str) -> None:
        for cycle in {id(c): c for c in self._cycles.values()}.values():
            if cycle.waiter is not None:
                cycle.waiter._finish(None, PtzCommandError(f"PTZ query failed: {why}",
                                                           kind="query"))
        self._cycles.clear()
        self._poll_cycle = None

    # ------------------------------------------------------------------ commands
    def _stop_commands(self) -> list[Any]:
        a = self.config.address
        if self.config.protocol == "pelco-d":
            return [PelcoDrive.stop(a)]
        return [PanTiltDrive.stop(a), ZoomDrive(0, address=a)]

    def _send_stop(self, now: int, why: str) -> None:
        port = self._transport
        LOG.info("%s: sending stop (%s)", self.label, why)
        for command in self._stop_commands():
            sub = self.session.submit(command, now)
            if sub.awaits_reply:
                self._internal_tickets.add(sub.ticket)
            self._n.stops_sent += 1
            self._write(port, sub.data)

    def _check_active(self) -> None:
        if self._state is not LifecycleState.ACTIVE:
            raise LifecycleError(f"PTZ command in state {self._state}; call activate() first")

    def _guard_s(self, timeout_ns: int) -> float:
        replies = self.config.reply_timeout_s * (2 + self.config.ip_retransmits
                                                 + self.config.buffer_full_retries)
        return timeout_ns / NS + replies + self.config.retry_delay_s * (
            self.config.buffer_full_retries) + 1.0

    def _submit(self, kind: str, commands: list[Any], *, motion: bool, internal: bool = False,
                timeout_s: float | None = None,
                target: tuple[float | None, float | None, float | None] | None = None,
                ) -> PendingCommand:
        self._check_active()
        moves = motion and kind in ("move_to", "home", "preset recall")
        default_s = self.config.move_timeout_s if moves else self.config.completion_timeout_s
        timeout_ns = round((timeout_s if timeout_s is not None else default_s) * NS)
        if timeout_ns <= 0:
            raise ConfigError(f"PTZ {kind}: timeout_s must be > 0, got {timeout_s}")
        with self._io:
            if self._transport is None:
                raise TransportError(f"{self.label}: the link is down; cannot send {kind}")
            now = self._clock.now_ns()
            pending = PendingCommand(self, kind, now, self._guard_s(timeout_ns))
            op = _Op(kind, pending, set(), motion, internal, target=target)
            if internal:
                self._n.stops_sent += len(commands)
            else:
                self._n.commands += 1
            if self._open_stops and not internal:  # wait for the stop sent at open
                self._held.append(lambda t, p: self._send_op(op, commands, timeout_ns, t, p))
                self._held_ops.append(pending)
            else:
                self._send_op(op, commands, timeout_ns, now, self._transport)
            return pending

    def _send_op(self, op: _Op, commands: list[Any], timeout_ns: int, now: int,
                 port: Any) -> None:
        written = True
        for command in commands:
            sub = self.session.submit(command, now, timeout_ns=timeout_ns)
            if op.internal and sub.awaits_reply:
                self._internal_tickets.add(sub.ticket)
            if sub.data:
                if sub.awaits_reply:
                    self._sent_ns[sub.ticket] = now
                if op.sent_ns is None:
                    op.sent_ns = now
                written &= self._write(port, sub.data)
            if sub.awaits_reply:
                op.tickets.add(sub.ticket)
                self._ops[sub.ticket] = op
            else:
                op.confirmed = False
        if not written and not op.tickets:
            self._fail_op(op, PtzCommandError(f"PTZ {op.kind}: writing to the port failed",
                                              kind=op.kind))
        elif op.target is not None:
            op.confirmed = True  # the polled position will confirm the arrival
            op.deadline_ns = now + timeout_ns
            self._arrivals.append(op)
            if self._next_poll_ns is None or not self._poll_period_ns:
                self._next_poll_ns = now
        elif not op.tickets:
            self._complete_op(op, now)

    def _wait_for(self, pending: PendingCommand, guard_s: float) -> None:
        """With the I/O thread: wait for it (wall clock). Without: run :meth:`poll` and the
        injected ``sleep`` in turns, the guard on the injected clock (deterministic)."""
        if self.running:
            pending._event.wait(guard_s)
            return
        self._pump(lambda: pending.done, guard_s)

    def _pump(self, done: Callable[[], bool], guard_s: float) -> None:
        deadline_ns = self._clock.now_ns() + round(guard_s * NS)
        while not done() and self._state is LifecycleState.ACTIVE:
            with self._poll_lock:
                self._poll(0.0)
            remaining_s = (deadline_ns - self._clock.now_ns()) / NS
            if done() or remaining_s <= 0:
                return
            self._sleep(min(self.pump_interval_s, remaining_s))

    # -- move
    def move_to_nowait(self, pan_rad: float, tilt_rad: float, zoom_ratio: float | None = None,
                       *, speed_rad_s: float | None = None,
                       timeout_s: float | None = None) -> PendingCommand:
        """Start a move to (``pan_rad``, ``tilt_rad``[, ``zoom_ratio``]) at ``speed_rad_s``
        (None: the head's top speed; VISCA only, Pelco-D heads move at their own speed).
        Raises :class:`PtzRangeError` for a target or speed the profile does not allow."""
        p = self.profile
        pan_u, tilt_u = p.pan.to_units(pan_rad), p.tilt.to_units(tilt_rad)
        zoom_u = None if zoom_ratio is None else p.zoom.to_units(zoom_ratio)
        a = self.config.address
        if self.config.protocol == "pelco-d":
            cmds: list[Any] = [PelcoSetPosition(a, PelcoAxis.PAN, pan_u),
                               PelcoSetPosition(a, PelcoAxis.TILT, tilt_u)]
            if zoom_u is not None:
                cmds.append(PelcoSetPosition(a, PelcoAxis.ZOOM, zoom_u))
            target = (p.pan.to_rad(pan_u), p.tilt.to_rad(tilt_u),
                      None if zoom_u is None else p.zoom.to_ratio(zoom_u))
            return self._submit("move_to", cmds, motion=True, timeout_s=timeout_s,
                                target=target)
        vv, ww = self._move_speed_codes(speed_rad_s)
        cmds = [PanTiltAbsolute(pan_u, tilt_u, vv, ww, a)]
        if zoom_u is not None:
            cmds.append(ZoomDirect(zoom_u, a))
        return self._submit("move_to", cmds, motion=True, timeout_s=timeout_s)

    def move_to(self, pan_rad: float, tilt_rad: float, zoom_ratio: float | None = None, *,
                speed_rad_s: float | None = None, timeout_s: float | None = None
                ) -> CommandResult:
        """Move and wait for the completion (module docstring)."""
        return self.move_to_nowait(pan_rad, tilt_rad, zoom_ratio, speed_rad_s=speed_rad_s,
                                   timeout_s=timeout_s).wait()

    def _move_speed_codes(self, speed_rad_s: float | None) -> tuple[int, int]:
        pan, tilt = self.profile.pan, self.profile.tilt
        if speed_rad_s is None:
            return pan.speed_codes[1], tilt.speed_codes[1]
        top = max(pan.max_speed_rad_s, tilt.max_speed_rad_s)
        if not (math.isfinite(speed_rad_s) and 0 < speed_rad_s <= top * (1 + 1e-9)):
            raise PtzRangeError(f"move speed must be > 0 and <= {math.degrees(top):.2f} deg/s, "
                                f"got {math.degrees(speed_rad_s):.2f} deg/s")
        return (pan.speed_code(min(speed_rad_s, pan.max_speed_rad_s)),
                tilt.speed_code(min(speed_rad_s, tilt.max_speed_rad_s)))

    # -- drive
    def _zoom_code(self, zoom_rate: float) -> int:
        if not (math.isfinite(zoom_rate) and -1.0 <= zoom_rate <= 1.0):
            raise PtzRangeError(f"zoom_rate must be in [-1, 1], got {zoom_rate}")
        lo, hi = self.profile.zoom.speed_codes
        return max(lo, min(hi, round(abs(zoom_rate) * hi)))

    def drive_nowait(self, pan_rad_s: float = 0.0, tilt_rad_s: float = 0.0,
                     zoom_rate: float | None = None, *,
                     timeout_s: float | None = None) -> PendingCommand:
        """Drive at ``pan_rad_s`` (positive left), ``tilt_rad_s`` (positive up) and
        ``zoom_rate`` (-1 wide .. +1 tele, a fraction of the top zoom speed; None: leave the
        zoom alone on VISCA, stopped on Pelco-D whose drive frame sets every axis). All zero
        is a stop. The head keeps going until told otherwise."""
        pan, tilt = self.profile.pan, self.profile.tilt
        pan_code = max(1, pan.speed_code(pan_rad_s)) if pan_rad_s else pan.speed_codes[0]
        tilt_code = max(1, tilt.speed_code(tilt_rad_s)) if tilt_rad_s else tilt.speed_codes[0]
        zoom_dir = 0 if zoom_rate is None else _sign(zoom_rate)
        zoom_code = None if zoom_rate is None else self._zoom_code(zoom_rate)
        a = self.config.address
        cmds: list[Any]
        if self.config.protocol == "pelco-d":
            cmds = []
            if zoom_dir:
                assert zoom_code is not None
                cmds.append(PelcoExtended(a, PelcoOpcode.SET_ZOOM_SPEED, 0, zoom_code))
            cmds.append(PelcoDrive(a, pan=-_sign(pan_rad_s), tilt=_sign(tilt_rad_s),
                                   zoom=zoom_dir, pan_speed=pan_code, tilt_speed=tilt_code))
        else:
            cmds = [PanTiltDrive(-_sign(pan_rad_s), _sign(tilt_rad_s), max(pan_code, 1),
                                 max(tilt_code, 1), a)]
            if zoom_rate is not None:
                cmds.append(ZoomDrive(zoom_dir, zoom_code if zoom_dir else None, a))
        still = not pan_rad_s and not tilt_rad_s and not zoom_dir
        return self._submit("stop" if still else "drive", cmds, motion=not still,
                            timeout_s=timeout_s)

    def drive(self, pan_rad_s: float = 0.0, tilt_rad_s: float = 0.0,
              zoom_rate: float | None = None, *, duration_s: float | None = None,
              timeout_s: float | None = None) -> CommandResult:
        """Drive and wait for the camera to take it (VISCA completion). With ``duration_s``:
        then wait that long from when the drive went out (it may have waited behind a position
        inquiry), on the injected clock, sleeping with the ``sleep`` given to the driver, and
        stop; the stop is sent in ``finally``, whatever happened. A stop that cannot go out
        (the link is down) after a drive that went well raises its ``TransportError``: the
        head may still be moving."""
        if duration_s is not None and not (math.isfinite(duration_s) and duration_s >= 0):
            raise ConfigError(f"PTZ drive: duration_s must be >= 0, got {duration_s}")
        pending = self.drive_nowait(pan_rad_s, tilt_rad_s, zoom_rate, timeout_s=timeout_s)
        if duration_s is None:
            return pending.wait()
        failed = True
        try:
            result = pending.wait()
            start_ns = result.sent_ns if result.sent_ns is not None else result.submitted_ns
            end_ns = start_ns + round(duration_s * NS)
            while (remaining := end_ns - self._clock.now_ns()) > 0:
                self._sleep(remaining / NS)
            failed = False
            return result
        finally:
            stop: PendingCommand | None = None
            try:
                stop = self._submit("stop", self._stop_commands(), motion=False, internal=True)
            except (TransportError, LifecycleError) as exc:
                LOG.warning("%s: cannot stop after the timed drive: %s", self.label, exc)
                if not failed:  # the head may still be moving: not a success
                    raise TransportError(f"timed drive: the stop could not be sent, the head "
                                         f"may still be moving ({exc})") from exc
            if stop is not None and not failed:
                stop.wait()  # (after a failure the stop is on its way; do not block on it)

    # -- stop, home, presets
    def stop_motion_nowait(self, *, timeout_s: float | None = None) -> PendingCommand:
        """Stop pan, tilt and zoom (never queued behind other commands)."""
        return self._submit("stop", self._stop_commands(), motion=False, timeout_s=timeout_s)

    def stop_motion(self, *, timeout_s: float | None = None) -> CommandResult:
        return self.stop_motion_nowait(timeout_s=timeout_s).wait()

    def home_nowait(self, *, timeout_s: float | None = None) -> PendingCommand:
        """VISCA: Pan-tilt Home; Pelco-D (no home command): a move to pan 0, tilt 0."""
        if self.config.protocol == "pelco-d":
            p, a = self.profile, self.config.address
            pan_u, tilt_u = p.pan.to_units(0.0), p.tilt.to_units(0.0)
            return self._submit("home", [PelcoSetPosition(a, PelcoAxis.PAN, pan_u),
                                         PelcoSetPosition(a, PelcoAxis.TILT, tilt_u)],
                                motion=True, timeout_s=timeout_s,
                                target=(p.pan.to_rad(pan_u), p.tilt.to_rad(tilt_u), None))
        return self._submit("home", [PanTiltHome(self.config.address)], motion=True,
                            timeout_s=timeout_s)

    def home(self, *, timeout_s: float | None = None) -> CommandResult:
        return self.home_nowait(timeout_s=timeout_s).wait()

    def preset_nowait(self, action: PresetVerb, number: int, *,
                      timeout_s: float | None = None) -> PendingCommand:
        """``set`` (store the current position), ``recall`` (go there) or ``clear`` preset
        ``number`` (VISCA 0..127, Pelco-D 0..255). A Pelco-D recall is unconfirmed."""
        if action not in ("set", "recall", "clear"):
            raise ConfigError(f"PTZ preset action must be set, recall or clear, got {action!r}")
        a = self.config.address
        try:
            if self.config.protocol == "pelco-d":
                verb = {"set": PelcoPresetAction.SET, "recall": PelcoPresetAction.GO,
                        "clear": PelcoPresetAction.CLEAR}[action]
                command: Any = PelcoPreset(a, verb, number)
            else:
                visca_verb = {"set": PresetAction.SET, "recall": PresetAction.RECALL,
                              "clear": PresetAction.RESET}[action]
                command = Preset(visca_verb, number, a)
        except ValueError as exc:
            raise PtzRangeError(f"preset {number}: {exc}") from None
        return self._submit(f"preset {action}", [command], motion=action == "recall",
                            timeout_s=timeout_s)

    def preset(self, action: PresetVerb, number: int, *,
               timeout_s: float | None = None) -> CommandResult:
        return self.preset_nowait(action, number, timeout_s=timeout_s).wait()

    # -- query
    def query_nowait(self) -> PendingCommand:
        """Ask for the position now (besides the periodic poll); the result's ``position``."""
        self._check_active()
        with self._io:
            port = self._transport
            if port is None:
                raise TransportError(f"{self.label}: the link is down; cannot query")
            now = self._clock.now_ns()
            timeout_ns = round(self.config.reply_timeout_s * NS)
            pending = PendingCommand(self, "query", now, self._guard_s(timeout_ns))
            if self._open_stops:
                def later(t: int, p: Any) -> None:
                    if not pending.done:
                        self._start_cycle(t, p, pending)

                self._held.append(later)
                self._held_ops.append(pending)
            else:
                self._start_cycle(now, port, pending)
            self._n.commands += 1
            return pending

    def query(self, *, timeout_s: float | None = None) -> PtzPosition:
        result = self.query_nowait().wait(timeout_s)
        assert result.position is not None
        return result.position

    # --------------------------------------------------------------------- health
    def health(self) -> PtzHealth:
        with self._io:
            c = self.session.counters
            n = self._n
            failures = dict(n.failures)
            refusals = sum(v for k, v in failures.items() if k in {r.value for r in _REFUSALS})
            return PtzHealth(
                commands=n.commands, completed=n.completed, failed=n.failed,
                unconfirmed=n.unconfirmed, timeouts=c.timeouts + n.arrival_timeouts,
                retries=c.retries, retransmits=c.retransmits, refusals=refusals,
                superseded=failures.get(FailureReason.SUPERSEDED.value, 0),
                link_resets=failures.get(FailureReason.LINK_RESET.value, 0), resets=c.resets,
                stops_sent=n.stops_sent, positions=n.positions,
                position_failures=n.position_failures, history_rejected=self.history.rejected,
                bytes_received=n.bytes_received, bytes_sent=n.bytes_sent,
                unsent_bytes=n.unsent_bytes, read_errors=n.read_errors,
                write_errors=n.write_errors, junk_bytes=c.junk_bytes, bad_frames=c.bad_frames,
                unrecognized=c.unrecognized, stale_replies=c.stale_replies,
                late_completions=c.late_completions, unsolicited=c.unsolicited,
                ignored=c.ignored, callback_errors=n.callback_errors,
                loop_errors=self.loop_errors, link_failures=self.link.failures,
                reopen_count=self.link.reopen_count, reopen_failures=self.link.reopen_failures,
                port_open=self._transport is not None,
                link_ready=(self._transport is not None and bool(self.session.ready)
                            and not self._open_stops),
                failures_by_reason=failures,
            )
