"""VISCA command state machines, sans-IO: serial (:class:`ViscaSerialSession`) and VISCA over IP
(:class:`ViscaIpSession`). Time is always an argument (``now_ns``); nothing here reads a clock,
sleeps or touches a port.

The two queues (after bitfocus/companion-module-ptzoptics-visca's ``port.ts`` and Sony's
"VISCA Command/ACK Protocol"):

- *awaiting first reply*: messages on the wire, in the order sent. ``z0 4y FF`` (ACK) moves the
  oldest command there into socket ``y``; an inquiry answer ``z0 50 .. FF`` goes to the oldest
  inquiry; ``z0 50 FF`` answers the oldest IF_Clear; errors with socket 0 (buffer full, syntax,
  length) answer the oldest message; "not executable" ``z0 6y 41 FF`` answers the oldest
  command (the socket nibble is not the one an ACK assigned, as PTZOptics heads show).
- *awaiting completion*, per socket: ``z0 5y FF`` completes the oldest command in socket ``y``.
  ACKs and completions of different commands interleave freely.

Fatal and non-fatal: on serial, a reply with nothing pending, or a completion for an empty
socket, means the link lost coherence: every unfinished command fails (``LINK_RESET``), an
IF_Clear goes out and replies are dropped (counted stale) until its ``z0 50 FF`` comes back.
A refusal (not executable, syntax, ...) fails only its command. Buffer full is retried after
``retry_delay_ns``, at most ``buffer_full_retries`` times, and only when no other message was
sent after it (a retry must not reorder commands) and no stop came since.

Over IP the sequence number says which message a reply belongs to: replies carrying a number
nothing pending has are stale and dropped (counted), never a reason to reset; a reply timeout
resends the datagram with the *same* sequence number ``ip_retransmits`` times (Sony's
"delivery confirmation"), and a camera answering a resend with ERROR 0F 01 had executed it
(``Completed(confirmed=False)``). ``reset`` sends the control RESET and waits for its ACK.

Stops (:func:`~drivers.ptz.visca.is_stop`) are never queued: ``submit`` returns their bytes at
once, whatever is pending or resynchronising, and queued motion of the same axes is dropped
(``SUPERSEDED``) so it cannot start after the stop.

``window`` messages (default 1) may await their first reply at once; more are queued and go out
as replies come back (:class:`~drivers.ptz.session.Send` events).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

from drivers.errors import ConfigError, DecodeError
from drivers.ptz.errors import UnknownMessageError
from drivers.ptz.session import (
    Acknowledged,
    Answered,
    Completed,
    Event,
    Failed,
    FailureReason,
    LinkReady,
    LinkReset,
    Send,
    SessionCounters,
    Submitted,
)
from drivers.ptz.visca import (
    IfClear,
    PanTiltAbsolute,
    PanTiltDrive,
    PanTiltHome,
    PanTiltReset,
    Preset,
    PresetAction,
    ViscaAck,
    ViscaCommand,
    ViscaCompletion,
    ViscaError,
    ViscaErrorCode,
    ViscaFramer,
    ViscaInquiryAnswer,
    ViscaNetworkChange,
    ZoomDirect,
    ZoomDrive,
    decode_reply,
    is_stop,
)
from drivers.ptz.visca_ip import (
    CONTROL_ACK,
    CONTROL_ERROR_SEQUENCE,
    CONTROL_RESET,
    PayloadType,
    ViscaIpPacket,
    next_sequence,
)
from hil_base.checks import Integer, check_fields, rule

MS = 1_000_000


@dataclass(frozen=True)
class ViscaSessionConfig:
    """Timing of a VISCA session (all ns). Defaults: see docs/ptz.md, "Timing"."""

    #: from sending to the first reply (ACK, answer, error)
    reply_timeout_ns: int = rule(Integer("ns", ge=1), 250 * MS)
    #: from ACK to completion: drives, presets set
    completion_timeout_ns: int = rule(Integer("ns", ge=1), 2_000 * MS)
    #: ... for moves: absolute, relative, home, recall
    move_timeout_ns: int = rule(Integer("ns", ge=1), 30_000 * MS)
    buffer_full_retries: int = rule(Integer(ge=0), 3)
    retry_delay_ns: int = rule(Integer("ns", ge=0), 50 * MS)
    #: messages awaiting their first reply at once
    window: int = rule(Integer(ge=1), 1)
    #: VISCA over IP: resends (same sequence number) on reply timeout
    ip_retransmits: int = rule(Integer(ge=0), 2)

    def __post_init__(self) -> None:
        check_fields(self, ConfigError, "VISCA session")


_MOVES = (PanTiltAbsolute, PanTiltHome, PanTiltReset, ZoomDirect)  # PanTiltRelative ⊂ Absolute


def _axes(command: Any) -> frozenset[str]:
    """Which motion a command starts (a stop drops queued commands of the same axes)."""
    if isinstance(command, PanTiltDrive | PanTiltAbsolute | PanTiltHome | PanTiltReset):
        return frozenset({"pan_tilt"})
    if isinstance(command, ZoomDrive | ZoomDirect):
        return frozenset({"zoom"})
    if isinstance(command, Preset) and command.action is PresetAction.RECALL:
        return frozenset({"pan_tilt", "zoom"})
    return frozenset()


@dataclass(eq=False)
class _Pending:
    ticket: int | None  # None: the session's own resynchronisation message
    command: Any
    kind: str  # "ack" | "answer" | "direct" | "cancel" | "control"
    completion_timeout_ns: int
    stop: bool = False
    sequence: int | None = None
    deadline_ns: int = 0
    not_before_ns: int = 0
    socket: int | None = None
    attempts: int = 0
    retransmits: int = 0
    stopped_after: bool = False  # a stop went out after this one


class _ViscaSession:
    """Shared machinery; the subclasses say how replies are framed and matched."""

    def __init__(self, config: ViscaSessionConfig | None = None) -> None:
        self.config = config or ViscaSessionConfig()
        self.counters = SessionCounters()
        self._queue: deque[_Pending] = deque()
        self._awaiting: list[_Pending] = []
        self._sockets: dict[int, list[_Pending]] = {}
        self._outbox: list[Event] = []
        self._ready = True
        self._next_ticket = 1

    # ------------------------------------------------------------------ public API
    @property
    def ready(self) -> bool:
        """False while a reset waits for the camera's answer (queued commands wait too)."""
        return self._ready

    @property
    def unfinished(self) -> int:
        """Commands submitted and neither completed nor failed yet."""
        mine = [p for p in self._awaiting if p.ticket is not None]
        return len(self._queue) + len(mine) + sum(len(v) for v in self._sockets.values())

    def submit(
        self, command: ViscaCommand, now_ns: int, *, timeout_ns: int | None = None
    ) -> Submitted:
        """Send ``command`` now, or queue it; ``timeout_ns`` overrides its completion timeout."""
        ticket = self._next_ticket
        self._next_ticket += 1
        if timeout_ns is None:
            moves = isinstance(command, _MOVES) or (
                isinstance(command, Preset) and command.action is PresetAction.RECALL
            )
            timeout_ns = self.config.move_timeout_ns if moves else self.config.completion_timeout_ns
        p = _Pending(ticket, command, command.reply, timeout_ns, stop=is_stop(command))
        if p.stop:
            self._supersede(_axes(command))
            return Submitted(ticket, self._transmit(p, now_ns))
        if self._ready and not self._queue and self._window_open():
            return Submitted(ticket, self._transmit(p, now_ns))
        self._queue.append(p)
        return Submitted(ticket, b"")

    def feed(self, data: bytes, now_ns: int) -> list[Event]:
        """Bytes (serial) or one datagram (IP) from the camera -> events."""
        events = self._take_outbox()
        for reply, sequence in self._decode(data, now_ns):
            self.counters.replies += 1
            self._handle(reply, sequence, now_ns, events)
        events += self._release(now_ns)
        return events

    def poll(self, now_ns: int) -> list[Event]:
        """Timeouts, retransmissions and retries due at ``now_ns``; releases queued messages."""
        events = self._take_outbox()
        for p in [p for p in self._awaiting if p.deadline_ns <= now_ns]:
            self._reply_timeout(p, now_ns, events)
        for socket, queue in self._sockets.items():
            for p in [p for p in queue if p.deadline_ns <= now_ns]:
                queue.remove(p)
                self._on_completion_timeout(socket)
                self._fail(p, FailureReason.TIMEOUT, f"no completion in socket {socket}", events)
        events += self._release(now_ns)
        return events

    def reset(self, now_ns: int, reason: str = "reset requested") -> list[Event]:
        """Fail everything unfinished, resynchronise with the camera (IF_Clear / control
        RESET) and hold queued work until it answers. Call after (re)opening the port."""
        events = self._take_outbox()
        failed = 0
        for p in [*self._awaiting, *(q for v in self._sockets.values() for q in v), *self._queue]:
            if p.ticket is not None:
                self._fail(p, FailureReason.LINK_RESET, reason, events)
                failed += 1
        self._awaiting.clear()
        self._sockets.clear()
        self._queue.clear()
        self.counters.resets += 1
        self._on_reset()
        events.append(LinkReset(reason, failed))
        self._ready = False
        resync = self._resync_message()
        events.append(Send(None, self._transmit(resync, now_ns), "resync"))
        return events

    def next_deadline_ns(self) -> int | None:
        times = [p.deadline_ns for p in self._awaiting]
        times += [p.deadline_ns for v in self._sockets.values() for p in v]
        times += [p.not_before_ns for p in self._queue if p.not_before_ns]
        return min(times) if times else None

    # ------------------------------------------------------------ subclass hooks
    def _decode(self, data: bytes, now_ns: int) -> list[tuple[Any, int | None]]:
        raise NotImplementedError

    def _wire(self, p: _Pending) -> bytes:
        raise NotImplementedError

    def _resync_message(self) -> _Pending:
        raise NotImplementedError

    def _take_first(self, kinds: tuple[str, ...], sequence: int | None) -> _Pending | None:
        """Remove and return the message awaiting its first reply that this reply answers."""
        raise NotImplementedError

    def _take_in_socket(self, socket: int, sequence: int | None) -> _Pending | None:
        """Remove and return the command in ``socket`` a reply is for (None: the oldest)."""
        raise NotImplementedError

    def _incoherent(self, reason: str, now_ns: int, events: list[Event]) -> None:
        raise NotImplementedError

    def _reply_timeout(self, p: _Pending, now_ns: int, events: list[Event]) -> None:
        self._awaiting.remove(p)
        if p.ticket is None:  # our resync message: send it again
            events.append(Send(None, self._transmit(p, now_ns), "resync"))
            return
        self._fail(p, FailureReason.TIMEOUT, "no reply", events)

    def _on_completion_timeout(self, socket: int) -> None:
        pass

    def _on_reset(self) -> None:
        pass

    # ------------------------------------------------------------------ internals
    def _take_outbox(self) -> list[Event]:
        events, self._outbox = self._outbox, []
        return events

    def _window_open(self) -> bool:
        return sum(1 for p in self._awaiting if not p.stop) < self.config.window

    def _transmit(self, p: _Pending, now_ns: int) -> bytes:
        p.deadline_ns = now_ns + self.config.reply_timeout_ns
        self._awaiting.append(p)
        return self._wire(p)

    def _release(self, now_ns: int) -> list[Event]:
        out: list[Event] = []
        while self._queue:
            p = self._queue[0]
            if p.not_before_ns > now_ns or not (p.stop or (self._ready and self._window_open())):
                break
            self._queue.popleft()
            why = "retry" if p.attempts else "release"
            out.append(Send(p.ticket, self._transmit(p, now_ns), why))
        return out

    def _supersede(self, axes: frozenset[str]) -> None:
        for p in list(self._queue):
            if not p.stop and _axes(p.command) & axes:
                self._queue.remove(p)
                self._fail(p, FailureReason.SUPERSEDED, "a stop was sent before it", self._outbox)
        for p in [*self._awaiting, *(q for v in self._sockets.values() for q in v)]:
            if not p.stop and _axes(p.command) & axes:
                p.stopped_after = True

    def _fail(
        self, p: _Pending, reason: FailureReason, detail: str, events: list[Event],
        status: int | None = None,
    ) -> None:
        if reason is FailureReason.TIMEOUT:
            self.counters.timeouts += 1
        if p.ticket is not None:
            events.append(Failed(p.ticket, p.command, reason, detail, status))

    def _complete(self, p: _Pending, events: list[Event], *, confirmed: bool = True) -> None:
        if p.ticket is None:
            self._ready = True
            events.append(LinkReady())
        else:
            events.append(Completed(p.ticket, p.command, confirmed))

    def _handle(self, reply: Any, seq: int | None, now_ns: int, events: list[Event]) -> None:
        if isinstance(reply, ViscaNetworkChange):
            self.counters.network_changes += 1
        elif isinstance(reply, ViscaAck):
            p = self._take_first(("ack",), seq)
            if p is None:
                self._incoherent(f"ACK in socket {reply.socket} with no command", now_ns, events)
                return
            p.socket = reply.socket
            p.deadline_ns = now_ns + p.completion_timeout_ns
            self._sockets.setdefault(reply.socket, []).append(p)
            events.append(Acknowledged(p.ticket or 0, p.command, reply.socket))
        elif isinstance(reply, ViscaCompletion):
            self._on_completion(reply.socket, seq, now_ns, events)
        elif isinstance(reply, ViscaInquiryAnswer):
            p = self._take_first(("answer",), seq)
            if p is None:
                self._incoherent("inquiry answer with no inquiry", now_ns, events)
                return
            try:
                answer = p.command.parse_answer(reply.payload)
            except DecodeError as exc:
                self._fail(p, FailureReason.BAD_ANSWER, str(exc), events)
                return
            events.append(Answered(p.ticket or 0, p.command, answer))
        elif isinstance(reply, ViscaError):
            self._on_error(reply, seq, now_ns, events)

    def _on_completion(
        self, socket: int, seq: int | None, now_ns: int, events: list[Event]
    ) -> None:
        if socket == 0:
            p = self._take_first(("direct",), seq)
            if p is None:
                self._incoherent("completion z0 50 FF with nothing waiting for it", now_ns, events)
                return
        else:
            p = self._take_in_socket(socket, seq)
            if p is None:
                if self._late_completion(socket):
                    self.counters.late_completions += 1
                    return
                self._incoherent(f"completion for empty socket {socket}", now_ns, events)
                return
        self._complete(p, events)

    def _late_completion(self, socket: int) -> bool:
        return False

    def _on_error(
        self, reply: ViscaError, seq: int | None, now_ns: int, events: list[Event]
    ) -> None:
        code = reply.code
        status = f"{reply.name} (socket {reply.socket})"
        if code == ViscaErrorCode.NOT_EXECUTABLE:
            p = self._take_first(("ack",), seq) or self._take_in_socket(reply.socket, seq)
            reason = FailureReason.NOT_EXECUTABLE
        elif code in (ViscaErrorCode.CANCELED, ViscaErrorCode.NO_SOCKET):
            self._on_cancel_reply(reply, seq, now_ns, events)
            return
        else:
            p = self._take_first(("ack", "answer", "direct", "cancel"), seq)
            if p is None and reply.socket:
                p = self._take_in_socket(reply.socket, seq)
            reason = {
                ViscaErrorCode.SYNTAX: FailureReason.SYNTAX,
                ViscaErrorCode.MESSAGE_LENGTH: FailureReason.MESSAGE_LENGTH,
                ViscaErrorCode.BUFFER_FULL: FailureReason.BUFFER_FULL,
            }.get(code, FailureReason.DEVICE_ERROR)  # type: ignore[call-overload]
        if p is None:
            self._incoherent(f"{status} with nothing waiting for it", now_ns, events)
            return
        if reason is FailureReason.BUFFER_FULL:
            self._buffer_full(p, now_ns, events)
            return
        self._fail(p, reason, status, events, code)

    def _buffer_full(self, p: _Pending, now_ns: int, events: list[Event]) -> None:
        later = [q for q in self._awaiting if not q.stop]
        if p.stopped_after:
            self._fail(p, FailureReason.SUPERSEDED, "buffer full, not retried: a stop came after",
                       events, ViscaErrorCode.BUFFER_FULL)
        elif p.attempts >= self.config.buffer_full_retries or later:
            detail = f"buffer full after {p.attempts} retries" if not later else (
                "buffer full, not retried: later messages are in flight")
            self._fail(p, FailureReason.BUFFER_FULL, detail, events, ViscaErrorCode.BUFFER_FULL)
        else:
            p.attempts += 1
            p.not_before_ns = now_ns + self.config.retry_delay_ns
            self.counters.retries += 1
            self._queue.appendleft(p)

    def _on_cancel_reply(
        self, reply: ViscaError, seq: int | None, now_ns: int, events: list[Event]
    ) -> None:
        cancel = self._take_first(("cancel",), seq)
        if reply.code == ViscaErrorCode.CANCELED:
            victim = self._take_in_socket(reply.socket, None)
            if cancel is None and victim is None:
                what = f"cancelled in socket {reply.socket}, nothing there"
                self._incoherent(what, now_ns, events)
                return
            if victim is not None:
                self._fail(victim, FailureReason.CANCELED, f"cancelled in socket {reply.socket}",
                           events, reply.code)
            if cancel is not None:
                self._complete(cancel, events)
            return
        if cancel is None:
            self._incoherent(f"no socket {reply.socket}, no cancel waiting", now_ns, events)
            return
        self._fail(cancel, FailureReason.NO_SOCKET, f"nothing in socket {reply.socket}",
                   events, reply.code)


class ViscaSerialSession(_ViscaSession):
    """VISCA over a serial line: replies matched by order (see the module docstring)."""

    def __init__(self, config: ViscaSessionConfig | None = None, *, address: int = 1) -> None:
        super().__init__(config)
        self.address = address
        self.framer = ViscaFramer()
        self._zombies: dict[int, int] = {}

    def _decode(self, data: bytes, now_ns: int) -> list[tuple[Any, int | None]]:
        out: list[tuple[Any, int | None]] = []
        before = self.framer.junk_bytes
        for packet in self.framer.feed(data, now_ns):
            try:
                out.append((decode_reply(packet.data), None))
            except UnknownMessageError:
                self.counters.unrecognized += 1
            except DecodeError:
                self.counters.bad_frames += 1
        self.counters.junk_bytes += self.framer.junk_bytes - before
        return out

    def _wire(self, p: _Pending) -> bytes:
        return bytes(p.command.encode())

    def _resync_message(self) -> _Pending:
        return _Pending(None, IfClear(self.address), "direct", self.config.reply_timeout_ns)

    def _handle(self, reply: Any, seq: int | None, now_ns: int, events: list[Event]) -> None:
        if not self._ready:
            resync = next((p for p in self._awaiting if p.ticket is None), None)
            if isinstance(reply, ViscaCompletion) and reply.socket == 0 and resync is not None:
                self._awaiting.remove(resync)
                self._complete(resync, events)
            else:
                self.counters.stale_replies += 1
            return
        super()._handle(reply, seq, now_ns, events)

    def _take_first(self, kinds: tuple[str, ...], sequence: int | None) -> _Pending | None:
        for i, p in enumerate(self._awaiting):
            if p.kind in kinds:
                return self._awaiting.pop(i)
        return None

    def _take_in_socket(self, socket: int, sequence: int | None) -> _Pending | None:
        queue = self._sockets.get(socket)
        return queue.pop(0) if queue else None

    def _incoherent(self, reason: str, now_ns: int, events: list[Event]) -> None:
        events += self.reset(now_ns, f"link lost coherence: {reason}")

    def _on_completion_timeout(self, socket: int) -> None:
        self._zombies[socket] = self._zombies.get(socket, 0) + 1

    def _late_completion(self, socket: int) -> bool:
        if self._zombies.get(socket, 0) > 0:
            self._zombies[socket] -= 1
            return True
        return False

    def _on_reset(self) -> None:
        self._zombies.clear()
        self.counters.junk_bytes += len(self.framer.pending)
        self.framer.reset()


class ViscaIpSession(_ViscaSession):
    """VISCA over IP (one UDP datagram per message): replies matched by sequence number."""

    def __init__(self, config: ViscaSessionConfig | None = None) -> None:
        super().__init__(config)
        self._sequence = 1

    @property
    def next_sequence(self) -> int:
        return self._sequence

    def _decode(self, data: bytes, now_ns: int) -> list[tuple[Any, int | None]]:
        try:
            packet = ViscaIpPacket.decode(data)
        except DecodeError:
            self.counters.bad_frames += 1
            return []
        if packet.payload_type is PayloadType.REPLY:
            try:
                return [(decode_reply(packet.payload), packet.sequence)]
            except UnknownMessageError:
                self.counters.unrecognized += 1
            except DecodeError:
                self.counters.bad_frames += 1
            return []
        if packet.payload_type in (PayloadType.CONTROL, PayloadType.CONTROL_REPLY):
            return [(packet, packet.sequence)]
        self.counters.unrecognized += 1  # a camera sending commands: not ours to answer
        return []

    def _wire(self, p: _Pending) -> bytes:
        if p.sequence is None:
            p.sequence = self._sequence
            self._sequence = next_sequence(self._sequence)
        if p.kind == "control":
            return ViscaIpPacket(PayloadType.CONTROL, p.sequence, CONTROL_RESET).encode()
        ptype = PayloadType.INQUIRY if p.kind == "answer" else PayloadType.COMMAND
        return ViscaIpPacket(ptype, p.sequence, p.command.encode()).encode()

    def _resync_message(self) -> _Pending:
        return _Pending(None, "control RESET", "control", self.config.reply_timeout_ns)

    def _find(self, sequence: int | None) -> _Pending | None:
        for p in self._awaiting:
            if p.sequence == sequence:
                return p
        return None

    def _handle(self, reply: Any, seq: int | None, now_ns: int, events: list[Event]) -> None:
        if isinstance(reply, ViscaIpPacket):
            self._on_control(reply, now_ns, events)
            return
        if isinstance(reply, ViscaCompletion) and reply.socket != 0:
            # the ACK may have been lost: a completion can answer a message still awaiting it
            early = self._find(seq)
            if early is not None and early.kind == "ack":
                self._awaiting.remove(early)
                self._complete(early, events)
                return
        super()._handle(reply, seq, now_ns, events)

    def _on_control(self, packet: ViscaIpPacket, now_ns: int, events: list[Event]) -> None:
        if packet.payload_type is PayloadType.CONTROL_REPLY:
            resync = next((p for p in self._awaiting if p.kind == "control"), None)
            if resync is None or packet.payload != CONTROL_ACK:
                self.counters.stale_replies += 1
                return
            self._awaiting.remove(resync)
            self._complete(resync, events)
            return
        p = self._find(packet.sequence) or next(
            (q for v in self._sockets.values() for q in v if q.sequence == packet.sequence), None
        )
        if p is None or p.ticket is None:
            self.counters.stale_replies += 1
            return
        self._remove(p)
        if packet.payload == CONTROL_ERROR_SEQUENCE and p.retransmits > 0:
            self._complete(p, events, confirmed=False)  # executed before; this was a resend
            return
        self._fail(p, FailureReason.SEQUENCE, f"camera control error {packet.payload.hex(' ')}",
                   events, packet.payload[-1])
        events += self.reset(now_ns, "camera reported a sequence number error")

    def _remove(self, p: _Pending) -> None:
        if p in self._awaiting:
            self._awaiting.remove(p)
        for queue in self._sockets.values():
            if p in queue:
                queue.remove(p)

    def _take_first(self, kinds: tuple[str, ...], sequence: int | None) -> _Pending | None:
        p = self._find(sequence)
        if p is None or p.kind not in kinds:
            return None
        self._awaiting.remove(p)
        return p

    def _take_in_socket(self, socket: int, sequence: int | None) -> _Pending | None:
        queue = self._sockets.get(socket, [])
        for p in queue:
            if sequence is None or p.sequence == sequence:
                queue.remove(p)
                return p
        return None

    def _incoherent(self, reason: str, now_ns: int, events: list[Event]) -> None:
        self.counters.stale_replies += 1  # an old sequence number: dropped, counted

    def _reply_timeout(self, p: _Pending, now_ns: int, events: list[Event]) -> None:
        if p.ticket is not None and p.retransmits < self.config.ip_retransmits:
            p.retransmits += 1
            self.counters.retransmits += 1
            p.deadline_ns = now_ns + self.config.reply_timeout_ns
            events.append(Send(p.ticket, self._wire(p), "retransmit"))
            return
        super()._reply_timeout(p, now_ns, events)


ViscaSession = ViscaSerialSession | ViscaIpSession
