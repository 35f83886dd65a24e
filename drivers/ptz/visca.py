"""VISCA messages (serial and the payload of VISCA over IP): frozen dataclasses, symmetric
encode/decode, and a stream framer on FF terminators.

Byte layouts (Sony technical manuals: EVI-D70/P, EVI-D100/P, EVI-H100S command lists, "VISCA
Command/ACK Protocol" and "Command List"; reply patterns checked against the byte constants of
bitfocus/companion-module-ptzoptics-visca in ``../shared/data/serial/visca_vectors.json``)::

    command   8x <body> FF          x = camera address 1..7, 88 = broadcast
    ACK       z0 4y FF              z = camera address + 8, y = socket
    completion z0 5y FF             (z0 50 FF: the direct answer of IF_Clear)
    answer    z0 50 <payload> FF    inquiry answer (no ACK precedes it)
    error     z0 6y ee FF           ee: 01 length, 02 syntax, 03 buffer full (y = 0),
                                    04 cancelled, 05 no socket, 41 not executable
    network change  z0 38 FF

Commands typed here (``VV``/``WW`` pan/tilt speed, positions as 0-prefixed nibbles)::

    PanTiltDrive      8x 01 06 01 VV WW XX YY FF      XX 01 left 02 right 03 stop,
                                                      YY 01 up 02 down 03 stop
    PanTiltAbsolute   8x 01 06 02 VV WW 0Y 0Y 0Y 0Y 0Z 0Z 0Z 0Z FF   (signed, two's complement;
    PanTiltRelative   8x 01 06 03 ...                  newer heads use 5 pan nibbles)
    PanTiltHome       8x 01 06 04 FF       PanTiltReset 8x 01 06 05 FF
    ZoomDrive         8x 01 04 07 XX FF    00 stop, 02/03 tele/wide, 2p/3p variable p 0..7
    ZoomDirect        8x 01 04 47 0p 0q 0r 0s FF
    Preset            8x 01 04 3F 0a pp FF  a: 00 reset, 01 set, 02 recall
    PanTiltPositionInquiry 8x 09 06 12 FF -> y0 50 0w 0w 0w 0w 0z 0z 0z 0z FF
    ZoomPositionInquiry    8x 09 04 47 FF -> y0 50 0p 0q 0r 0s FF
    IfClear           8x 01 00 01 FF -> z0 50 FF      CommandCancel 8x 2y FF -> z0 6y 04 FF
    ViscaRawCommand   any other body (kept, so a user's command goes through unchanged)

Every byte between header and terminator is 00..7F (true of every message typed here); the
framer relies on it: a byte 80..FE starts a new message. A camera sending 80..FE inside a
message (some vendors' preset numbers above 127) is not supported.

Public API (stable)::

    the command classes above: .encode() -> bytes; .reply: "ack" | "answer" | "direct" |
        "cancel" (what the camera answers with); inquiries: .parse_answer(payload)
    decode_command(frame) -> ViscaCommand          (what a camera reads)
    ViscaAck, ViscaCompletion, ViscaInquiryAnswer, ViscaError, ViscaNetworkChange: .encode()
    decode_reply(frame) -> ViscaReply              (what a controller reads)
    PanTiltPosition, ZoomPosition, RawAnswer: inquiry answers; .payload()
    ViscaErrorCode (IntEnum), is_stop(command) -> bool
    ViscaFramer().feed(chunk, host_ns) -> list[FramedPacket]; .junk_bytes, .frames, .overruns
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum, StrEnum
from typing import ClassVar, Literal, Self

from drivers.framing import Cut, StreamFramer
from drivers.ptz.errors import FrameError, UnknownMessageError
from hil_base.frozen import fast_init

TERMINATOR = 0xFF
BROADCAST = 8  #: address 8 = header 88
MAX_MESSAGE_LEN = 16  #: header + body + terminator, at most (Sony: packets of 3 to 16 bytes)

ReplyKind = Literal["ack", "answer", "direct", "cancel"]


class ViscaErrorCode(IntEnum):
    MESSAGE_LENGTH = 0x01
    SYNTAX = 0x02
    BUFFER_FULL = 0x03
    CANCELED = 0x04
    NO_SOCKET = 0x05
    NOT_EXECUTABLE = 0x41


class PresetAction(StrEnum):
    RESET = "reset"
    SET = "set"
    RECALL = "recall"


_PRESET_CODE = {PresetAction.RESET: 0, PresetAction.SET: 1, PresetAction.RECALL: 2}


# ----------------------------------------------------------------------------- helpers
def _check_address(address: int) -> None:
    if not (isinstance(address, int) and 1 <= address <= BROADCAST):
        raise ValueError(f"VISCA address must be 1..7 (8 = broadcast), got {address!r}")


def _check_range(name: str, value: int, lo: int, hi: int) -> None:
    if not (isinstance(value, int) and not isinstance(value, bool) and lo <= value <= hi):
        raise ValueError(f"{name} must be {lo}..{hi}, got {value!r}")


def _check_direction(name: str, value: int) -> None:
    if value not in (-1, 0, 1):
        raise ValueError(f"{name} must be -1, 0 or +1, got {value!r}")


def _nibbles(value: int, count: int, *, signed: bool) -> bytes:
    """``value`` as ``count`` bytes 0x0N, most significant first (two's complement if signed)."""
    bits = 4 * count
    lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
    _check_range("position", value, lo, hi)
    raw = value & ((1 << bits) - 1)
    return bytes((raw >> (4 * (count - 1 - i))) & 0xF for i in range(count))


def _from_nibbles(data: bytes, *, signed: bool) -> int | None:
    """Inverse of :func:`_nibbles`; None if a byte is not 0x00..0x0F."""
    value = 0
    for b in data:
        if b > 0x0F:
            return None
        value = (value << 4) | b
    bits = 4 * len(data)
    if signed and value >= 1 << (bits - 1):
        value -= 1 << bits
    return value


def _header(address: int) -> int:
    return 0x80 | address


def _message(address: int, body: bytes) -> bytes:
    return bytes((_header(address),)) + body + bytes((TERMINATOR,))


# ---------------------------------------------------------------------------- commands
class _Command:
    """What every VISCA command shares: the address check and the framing of its body."""

    __slots__ = ()
    address: int

    def __post_init__(self) -> None:
        _check_address(self.address)
        self._check()

    def _check(self) -> None:
        """The command's own argument checks (after the address's)."""

    def body(self) -> bytes:  # pragma: no cover - every command defines it
        raise NotImplementedError

    def encode(self) -> bytes:
        return _message(self.address, self.body())


@dataclass(frozen=True, slots=True)
class PanTiltDrive(_Command):
    """Drive at speed (pan +1 right, tilt +1 up; 0 stops that axis). Speeds 1..24/1..23 on
    Sony heads; the codec takes any 00..7F (the profile limits them)."""

    pan: int = 0
    tilt: int = 0
    pan_speed: int = 1
    tilt_speed: int = 1
    address: int = 1
    reply: ClassVar[ReplyKind] = "ack"

    def _check(self) -> None:
        _check_direction("pan", self.pan)
        _check_direction("tilt", self.tilt)
        _check_range("pan_speed", self.pan_speed, 0, 0x7F)
        _check_range("tilt_speed", self.tilt_speed, 0, 0x7F)

    @classmethod
    def stop(cls, address: int = 1, pan_speed: int = 1, tilt_speed: int = 1) -> Self:
        return cls(0, 0, pan_speed, tilt_speed, address)

    def body(self) -> bytes:
        xx = {-1: 1, 1: 2, 0: 3}[self.pan]
        yy = {1: 1, -1: 2, 0: 3}[self.tilt]
        return bytes((0x01, 0x06, 0x01, self.pan_speed, self.tilt_speed, xx, yy))


@dataclass(frozen=True, slots=True)
class PanTiltAbsolute(_Command):
    """Move to ``pan_position``/``tilt_position`` (signed protocol units) at the speeds."""

    pan_position: int
    tilt_position: int
    pan_speed: int = 0x18
    tilt_speed: int = 0x17
    address: int = 1
    pan_nibbles: int = 4
    reply: ClassVar[ReplyKind] = "ack"
    opcode: ClassVar[int] = 0x02

    def _check(self) -> None:
        _check_range("pan_speed", self.pan_speed, 0, 0x7F)
        _check_range("tilt_speed", self.tilt_speed, 0, 0x7F)
        if self.pan_nibbles not in (4, 5):
            raise ValueError(f"pan_nibbles must be 4 or 5, got {self.pan_nibbles!r}")
        _nibbles(self.pan_position, self.pan_nibbles, signed=True)
        _nibbles(self.tilt_position, 4, signed=True)

    def body(self) -> bytes:
        return (
            bytes((0x01, 0x06, self.opcode, self.pan_speed, self.tilt_speed))
            + _nibbles(self.pan_position, self.pan_nibbles, signed=True)
            + _nibbles(self.tilt_position, 4, signed=True)
        )


@dataclass(frozen=True, slots=True)
class PanTiltRelative(PanTiltAbsolute):
    """Move by ``pan_position``/``tilt_position`` protocol units from where the head is."""

    opcode: ClassVar[int] = 0x03


@dataclass(frozen=True, slots=True)
class PanTiltHome(_Command):
    address: int = 1
    reply: ClassVar[ReplyKind] = "ack"

    def body(self) -> bytes:
        return b"\x01\x06\x04"


@dataclass(frozen=True, slots=True)
class PanTiltReset(_Command):
    """Re-initialise the pan/tilt mechanism (the head sweeps to its limits and back)."""

    address: int = 1
    reply: ClassVar[ReplyKind] = "ack"

    def body(self) -> bytes:
        return b"\x01\x06\x05"


@dataclass(frozen=True, slots=True)
class ZoomDrive(_Command):
    """Zoom +1 tele, -1 wide, 0 stop; ``speed`` None = standard speed, else 0..7."""

    direction: int = 0
    speed: int | None = None
    address: int = 1
    reply: ClassVar[ReplyKind] = "ack"

    def _check(self) -> None:
        _check_direction("direction", self.direction)
        if self.speed is not None:
            _check_range("speed", self.speed, 0, 7)
            if self.direction == 0:
                raise ValueError("a zoom stop has no speed")

    def body(self) -> bytes:
        if self.direction == 0:
            code = 0x00
        elif self.speed is None:
            code = 0x02 if self.direction > 0 else 0x03
        else:
            code = (0x20 if self.direction > 0 else 0x30) | self.speed
        return bytes((0x01, 0x04, 0x07, code))


@dataclass(frozen=True, slots=True)
class ZoomDirect(_Command):
    """Zoom to ``position`` (unsigned protocol units, 0 = wide end)."""

    position: int
    address: int = 1
    reply: ClassVar[ReplyKind] = "ack"

    def _check(self) -> None:
        _check_range("position", self.position, 0, 0xFFFF)

    def body(self) -> bytes:
        return b"\x01\x04\x47" + _nibbles(self.position, 4, signed=False)


@dataclass(frozen=True, slots=True)
class Preset(_Command):
    """Memory reset / set / recall of preset ``number`` (0..127)."""

    action: PresetAction
    number: int
    address: int = 1
    reply: ClassVar[ReplyKind] = "ack"

    def _check(self) -> None:
        object.__setattr__(self, "action", PresetAction(self.action))
        _check_range("number", self.number, 0, 0x7F)

    def body(self) -> bytes:
        return bytes((0x01, 0x04, 0x3F, _PRESET_CODE[self.action], self.number))


@fast_init
@dataclass(frozen=True, slots=True)
class PanTiltPosition:
    """Answer to the pan-tilt position inquiry (signed protocol units)."""

    pan_position: int
    tilt_position: int
    pan_nibbles: int = 4

    def payload(self) -> bytes:
        return _nibbles(self.pan_position, self.pan_nibbles, signed=True) + _nibbles(
            self.tilt_position, 4, signed=True
        )


@fast_init
@dataclass(frozen=True, slots=True)
class ZoomPosition:
    """Answer to the zoom position inquiry (unsigned protocol units)."""

    position: int

    def payload(self) -> bytes:
        return _nibbles(self.position, 4, signed=False)


@dataclass(frozen=True, slots=True)
class RawAnswer:
    """An inquiry answer kept as its payload bytes (inquiries this module does not type)."""

    data: bytes

    def payload(self) -> bytes:
        return self.data


@fast_init
@dataclass(frozen=True, slots=True)
class PanTiltPositionInquiry(_Command):
    address: int = 1
    reply: ClassVar[ReplyKind] = "answer"

    def body(self) -> bytes:
        return b"\x09\x06\x12"

    @staticmethod
    def parse_answer(payload: bytes) -> PanTiltPosition:
        """``0w 0w 0w 0w 0z 0z 0z 0z`` (or five pan nibbles); raises DecodeError otherwise."""
        if len(payload) not in (8, 9):
            raise FrameError(f"pan-tilt answer of {len(payload)} bytes: {payload.hex(' ')}")
        n = len(payload) - 4
        pan = _from_nibbles(payload[:n], signed=True)
        tilt = _from_nibbles(payload[n:], signed=True)
        if pan is None or tilt is None:
            raise FrameError(f"pan-tilt position answer is not nibbles: {payload.hex(' ')}")
        return PanTiltPosition(pan, tilt, n)


@fast_init
@dataclass(frozen=True, slots=True)
class ZoomPositionInquiry(_Command):
    address: int = 1
    reply: ClassVar[ReplyKind] = "answer"

    def body(self) -> bytes:
        return b"\x09\x04\x47"

    @staticmethod
    def parse_answer(payload: bytes) -> ZoomPosition:
        value = _from_nibbles(payload, signed=False) if len(payload) == 4 else None
        if value is None:
            raise FrameError(f"zoom position answer is not 4 nibbles: {payload.hex(' ')}")
        return ZoomPosition(value)


@dataclass(frozen=True, slots=True)
class IfClear(_Command):
    """Clear the camera's command buffers (answered by ``z0 50 FF``, no ACK)."""

    address: int = 1
    reply: ClassVar[ReplyKind] = "direct"

    def body(self) -> bytes:
        return b"\x01\x00\x01"


@dataclass(frozen=True, slots=True)
class CommandCancel(_Command):
    """Cancel the command in ``socket`` (answered by ``z0 6y 04 FF`` or ``z0 6y 05 FF``)."""

    socket: int
    address: int = 1
    reply: ClassVar[ReplyKind] = "cancel"

    def _check(self) -> None:
        _check_range("socket", self.socket, 0, 0x0F)

    def body(self) -> bytes:
        return bytes((0x20 | self.socket,))


@dataclass(frozen=True, slots=True)
class ViscaRawCommand:
    """Any other command or inquiry (``body`` = the bytes between header and FF)."""

    body_bytes: bytes
    address: int = 1

    def __post_init__(self) -> None:
        _check_address(self.address)
        body = bytes(self.body_bytes)
        object.__setattr__(self, "body_bytes", body)
        if not 1 <= len(body) <= MAX_MESSAGE_LEN - 2:
            raise ValueError(f"a VISCA body is 1..{MAX_MESSAGE_LEN - 2} bytes, got {len(body)}")
        if any(b > 0x7F for b in body):
            raise ValueError(f"VISCA body bytes are 00..7F: {body.hex(' ')}")
        if _typed_command(self.address, body) is not None:
            raise ValueError(f"body {body.hex(' ')} has its own type")

    @property
    def reply(self) -> ReplyKind:  # type: ignore[override]
        return "answer" if self.body_bytes[0] == 0x09 else "ack"

    def body(self) -> bytes:
        return self.body_bytes

    def encode(self) -> bytes:
        return _message(self.address, self.body_bytes)

    @staticmethod
    def parse_answer(payload: bytes) -> RawAnswer:
        return RawAnswer(bytes(payload))


ViscaCommand = (
    PanTiltDrive
    | PanTiltAbsolute
    | PanTiltRelative
    | PanTiltHome
    | PanTiltReset
    | ZoomDrive
    | ZoomDirect
    | Preset
    | PanTiltPositionInquiry
    | ZoomPositionInquiry
    | IfClear
    | CommandCancel
    | ViscaRawCommand
)
ViscaInquiry = PanTiltPositionInquiry | ZoomPositionInquiry | ViscaRawCommand
ViscaAnswer = PanTiltPosition | ZoomPosition | RawAnswer


def is_stop(command: object) -> bool:
    """True for the commands that stop motion (pan-tilt stop, zoom stop)."""
    if isinstance(command, PanTiltDrive):
        return command.pan == 0 and command.tilt == 0
    return isinstance(command, ZoomDrive) and command.direction == 0


def _typed_command(address: int, body: bytes) -> ViscaCommand | None:
    """The typed command for ``body``, or None if only ViscaRawCommand can hold it."""
    n = len(body)
    head = body[:3]
    try:
        if head == b"\x01\x06\x01" and n == 7 and body[5] in (1, 2, 3) and body[6] in (1, 2, 3):
            pan = {1: -1, 2: 1, 3: 0}[body[5]]
            tilt = {1: 1, 2: -1, 3: 0}[body[6]]
            return PanTiltDrive(pan, tilt, body[3], body[4], address)
        if head in (b"\x01\x06\x02", b"\x01\x06\x03") and n in (13, 14):
            pan_n = n - 9
            pan_units = _from_nibbles(body[5 : 5 + pan_n], signed=True)
            tilt_units = _from_nibbles(body[5 + pan_n :], signed=True)
            if pan_units is None or tilt_units is None:
                return None
            cls = PanTiltAbsolute if body[2] == 0x02 else PanTiltRelative
            return cls(pan_units, tilt_units, body[3], body[4], address, pan_n)
        if body == b"\x01\x06\x04":
            return PanTiltHome(address)
        if body == b"\x01\x06\x05":
            return PanTiltReset(address)
        if head == b"\x01\x04\x07" and n == 4:
            code = body[3]
            if code == 0x00:
                return ZoomDrive(0, None, address)
            if code in (0x02, 0x03):
                return ZoomDrive(1 if code == 0x02 else -1, None, address)
            if code & 0xF0 in (0x20, 0x30) and code & 0x0F <= 7:
                return ZoomDrive(1 if code & 0xF0 == 0x20 else -1, code & 0x0F, address)
            return None
        if head == b"\x01\x04\x47" and n == 7:
            position = _from_nibbles(body[3:], signed=False)
            return None if position is None else ZoomDirect(position, address)
        if head == b"\x01\x04\x3f" and n == 5 and body[3] in (0, 1, 2):
            action = {0: PresetAction.RESET, 1: PresetAction.SET, 2: PresetAction.RECALL}[body[3]]
            return Preset(action, body[4], address)
        if body == b"\x09\x06\x12":
            return PanTiltPositionInquiry(address)
        if body == b"\x09\x04\x47":
            return ZoomPositionInquiry(address)
        if body == b"\x01\x00\x01":
            return IfClear(address)
        if n == 1 and body[0] & 0xF0 == 0x20:
            return CommandCancel(body[0] & 0x0F, address)
    except ValueError:
        return None
    return None


def _split(frame: bytes | bytearray | memoryview, what: str) -> tuple[int, bytes]:
    """Check the envelope of one message; return (header, body)."""
    if not isinstance(frame, bytes | bytearray | memoryview):
        raise FrameError(f"cannot decode a {type(frame).__name__}")
    raw = bytes(frame)
    if not 3 <= len(raw) <= MAX_MESSAGE_LEN:
        raise FrameError(f"a VISCA {what} is 3..16 bytes, got {len(raw)}: {raw[:20].hex(' ')}")
    if raw[-1] != TERMINATOR:
        raise FrameError(f"a VISCA {what} ends with FF: {raw.hex(' ')}")
    if raw[0] < 0x80 or raw[0] == TERMINATOR:
        raise FrameError(f"a VISCA {what} starts with a header byte 80..FE: {raw.hex(' ')}")
    body = raw[1:-1]
    if any(b > 0x7F for b in body):
        raise FrameError(f"VISCA {what} has a byte 80..FF inside: {raw.hex(' ')}")
    return raw[0], body


def decode_command(frame: bytes | bytearray | memoryview) -> ViscaCommand:
    """Decode one controller -> camera message (header 81..88). Raises DecodeError only."""
    header, body = _split(frame, "command")
    if not 0x81 <= header <= 0x88:
        raise FrameError(f"a VISCA command header is 81..88, got {header:02X}")
    address = header & 0x0F
    return _typed_command(address, body) or ViscaRawCommand(body, address)


# ----------------------------------------------------------------------------- replies
def _check_sender(sender: int) -> None:
    _check_range("sender", sender, 0, 7)


def _reply(sender: int, body: bytes) -> bytes:
    return bytes(((sender + 8) << 4,)) + body + bytes((TERMINATOR,))


@dataclass(frozen=True, slots=True)
class _SocketReply:
    """An ACK or a completion: the reply kind's high nibble and the command's socket."""

    socket: int
    sender: int = 1
    kind: ClassVar[int] = 0x40

    def __post_init__(self) -> None:
        _check_sender(self.sender)
        _check_range("socket", self.socket, 0, 0x0F)

    def encode(self) -> bytes:
        return _reply(self.sender, bytes((self.kind | self.socket,)))


@fast_init
@dataclass(frozen=True, slots=True)
class ViscaAck(_SocketReply):
    kind: ClassVar[int] = 0x40


@fast_init
@dataclass(frozen=True, slots=True)
class ViscaCompletion(_SocketReply):
    kind: ClassVar[int] = 0x50


@fast_init
@dataclass(frozen=True, slots=True)
class ViscaInquiryAnswer:
    payload: bytes
    sender: int = 1

    def __post_init__(self) -> None:
        _check_sender(self.sender)
        data = bytes(self.payload)
        object.__setattr__(self, "payload", data)
        if not 1 <= len(data) <= MAX_MESSAGE_LEN - 3 or any(b > 0x7F for b in data):
            raise ValueError(f"an answer payload is 1..13 bytes 00..7F, got {data.hex(' ')}")

    def encode(self) -> bytes:
        return _reply(self.sender, b"\x50" + self.payload)


@dataclass(frozen=True, slots=True)
class ViscaError:
    socket: int
    code: int
    sender: int = 1

    def __post_init__(self) -> None:
        _check_sender(self.sender)
        _check_range("socket", self.socket, 0, 0x0F)
        _check_range("code", self.code, 0, 0x7F)

    def encode(self) -> bytes:
        return _reply(self.sender, bytes((0x60 | self.socket, self.code)))

    @property
    def name(self) -> str:
        try:
            return ViscaErrorCode(self.code).name.lower()
        except ValueError:
            return f"error 0x{self.code:02X}"


@dataclass(frozen=True, slots=True)
class ViscaNetworkChange:
    """``z0 38 FF``: a device joined or left the daisy chain (addresses must be set again)."""

    sender: int = 1

    def __post_init__(self) -> None:
        _check_sender(self.sender)

    def encode(self) -> bytes:
        return _reply(self.sender, b"\x38")


ViscaReply = ViscaAck | ViscaCompletion | ViscaInquiryAnswer | ViscaError | ViscaNetworkChange


def decode_reply(frame: bytes | bytearray | memoryview) -> ViscaReply:
    """Decode one camera -> controller message (header z0). Raises DecodeError only."""
    header, body = _split(frame, "reply")
    if header & 0x0F != 0:
        raise UnknownMessageError(f"not a reply to the controller (header {header:02X})")
    sender = (header >> 4) - 8
    kind, low = body[0] & 0xF0, body[0] & 0x0F
    if len(body) == 1:
        if kind == 0x40:
            return ViscaAck(low, sender)
        if kind == 0x50:
            return ViscaCompletion(low, sender)
        if body[0] == 0x38:
            return ViscaNetworkChange(sender)
    elif body[0] == 0x50:
        return ViscaInquiryAnswer(body[1:], sender)
    elif kind == 0x60 and len(body) == 2:
        return ViscaError(low, body[1], sender)
    raise UnknownMessageError(f"unrecognised VISCA reply {bytes(frame).hex(' ')}")


# ------------------------------------------------------------------------------ framer
class ViscaFramer(StreamFramer):
    """Cuts a byte stream into VISCA messages: a header byte 80..FE up to the next FF.

    Rules: bytes before a header byte are junk (a stray FF too); a header byte seen again
    before the terminator abandons the partial message (junk, ``overruns`` += 1) and starts a
    new one there, so a valid message after garbage is always recovered; 16 bytes without a
    terminator abandon the partial message. Messages are stamped with the ``host_ns`` of the
    chunk that carried their terminator; every byte ends up in a frame, ``junk_bytes`` or
    ``pending``.
    """

    def __init__(self, max_len: int = MAX_MESSAGE_LEN) -> None:
        if max_len < 3:
            raise ValueError(f"max_len must be >= 3, got {max_len}")
        super().__init__()
        self.max_len = max_len

    @property
    def overruns(self) -> int:
        """Partial messages abandoned (a new header before the terminator, or too long)."""
        return self._abandoned

    def _cut(self, buf: bytearray) -> tuple[Cut, int]:
        if not 0x80 <= buf[0] < TERMINATOR:
            return Cut.JUNK, next((i for i, b in enumerate(buf) if 0x80 <= b < TERMINATOR),
                                  len(buf))
        limit = min(len(buf), self.max_len)
        high = next((i for i in range(1, limit) if buf[i] >= 0x80), -1)
        if high > 0 and buf[high] == TERMINATOR:
            return Cut.FRAME, high + 1
        if high > 0:  # a new header before the terminator
            return Cut.ABANDON, high
        if len(buf) >= self.max_len:  # too long: nothing in it can start a message
            return Cut.ABANDON, limit
        return Cut.WAIT, 0


__all__ = [
    "BROADCAST",
    "CommandCancel",
    "IfClear",
    "PanTiltAbsolute",
    "PanTiltDrive",
    "PanTiltHome",
    "PanTiltPosition",
    "PanTiltPositionInquiry",
    "PanTiltRelative",
    "PanTiltReset",
    "Preset",
    "PresetAction",
    "RawAnswer",
    "ViscaAck",
    "ViscaAnswer",
    "ViscaCommand",
    "ViscaCompletion",
    "ViscaError",
    "ViscaErrorCode",
    "ViscaFramer",
    "ViscaInquiry",
    "ViscaInquiryAnswer",
    "ViscaNetworkChange",
    "ViscaRawCommand",
    "ViscaReply",
    "ZoomDirect",
    "ZoomDrive",
    "ZoomPosition",
    "ZoomPositionInquiry",
    "decode_command",
    "decode_reply",
    "is_stop",
]
