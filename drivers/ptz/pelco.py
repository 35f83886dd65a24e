"""Pelco-D frames: pure frozen dataclasses with symmetric encode/decode, and a stream framer.

Byte layout (Pelco, *Pelco D Protocol Manual*; checked against the unit-test vectors of
fparat/pelcodrs, MIT/Apache-2.0, in ``../shared/data/serial/pelco_d_vectors.json``)::

    FF  addr  cmd1  cmd2  data1  data2  checksum     checksum = (addr+cmd1+cmd2+data1+data2) % 256

Standard command (cmd2 bit 0 clear), bit by bit:
    cmd1: 7 sense, 6..5 reserved (0), 4 auto/manual scan, 3 camera on/off, 2 iris close,
          1 iris open, 0 focus near
    cmd2: 7 focus far, 6 zoom wide, 5 zoom tele, 4 tilt down, 3 tilt up, 2 pan left,
          1 pan right, 0 always 0
    data1 pan speed 00..3F (FF turbo), data2 tilt speed 00..3F (FF turbo).
    The sense bit gives the scan and camera bits their meaning: set = auto / on, clear =
    manual / off. All zero is the stop frame.
Extended command (cmd1 = 00, cmd2 odd = opcode): 03 set preset, 05 clear preset, 07 go to
preset (data2 = preset), 4B/4D/4F set pan/tilt/zoom position (data1 MSB, data2 LSB), 51/53/55
query pan/tilt/zoom position, 59/5B/5D their responses (same data layout). Pan and tilt
positions are in hundredths of a degree (0..35999), zoom positions in 1/65535 of the lens
travel; what a value means on a given head belongs to its profile (:mod:`.profiles`).

Public API (stable)::

    PelcoDrive(address, pan=0, tilt=0, zoom=0, focus=0, iris=0, pan_speed=0, tilt_speed=0,
               camera=None, auto_scan=None)            # PelcoDrive.stop(address); .is_stop
    PelcoPreset(address, action: PresetAction, preset)
    PelcoSetPosition(address, axis: PelcoAxis, value)
    PelcoQuery(address, axis)          PelcoPositionResponse(address, axis, value)
    PelcoExtended(address, opcode, data1, data2)          # any other extended command
    PelcoRaw(address, cmd1, cmd2, data1, data2)           # any other frame with a good checksum
    every message: .encode() -> 7 bytes;  decode_pelco(frame) -> PelcoMessage
    PelcoFramer().feed(chunk, host_ns) -> list[FramedPacket]; .junk_bytes, .frames, .resyncs

Representation is unique: every 7-byte frame with a good checksum decodes to exactly one
message, and each message type refuses field values that belong to a more specific type, so
``decode_pelco(m.encode()) == m`` and ``decode_pelco(b).encode() == b`` for all of them.
Directions are signed: pan +1 right, tilt +1 up, zoom +1 tele, focus +1 far, iris +1 open.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum, StrEnum
from typing import ClassVar, Self

from drivers.errors import ChecksumError
from drivers.framing import Cut, StreamFramer
from drivers.ptz.errors import FrameError

SYNC = 0xFF
FRAME_LEN = 7
TURBO = 0xFF  #: the speed byte meaning "as fast as the head goes"
MAX_SPEED = 0x3F


class PelcoAxis(StrEnum):
    PAN = "pan"
    TILT = "tilt"
    ZOOM = "zoom"


class PresetAction(StrEnum):
    SET = "set"
    CLEAR = "clear"
    GO = "go"


class PelcoOpcode(IntEnum):
    """Extended-command opcodes (cmd2 with cmd1 = 0) this module names."""

    SET_PRESET = 0x03
    CLEAR_PRESET = 0x05
    GO_TO_PRESET = 0x07
    SET_AUXILIARY = 0x09
    CLEAR_AUXILIARY = 0x0B
    REMOTE_RESET = 0x0F
    WRITE_CHARACTER = 0x15
    CLEAR_SCREEN = 0x17
    SET_ZOOM_SPEED = 0x25
    SET_FOCUS_SPEED = 0x27
    SET_PAN_POSITION = 0x4B
    SET_TILT_POSITION = 0x4D
    SET_ZOOM_POSITION = 0x4F
    QUERY_PAN_POSITION = 0x51
    QUERY_TILT_POSITION = 0x53
    QUERY_ZOOM_POSITION = 0x55
    PAN_POSITION_RESPONSE = 0x59
    TILT_POSITION_RESPONSE = 0x5B
    ZOOM_POSITION_RESPONSE = 0x5D


_PRESET_OPCODE = {PresetAction.SET: 0x03, PresetAction.CLEAR: 0x05, PresetAction.GO: 0x07}
_SET_OPCODE = {PelcoAxis.PAN: 0x4B, PelcoAxis.TILT: 0x4D, PelcoAxis.ZOOM: 0x4F}
_QUERY_OPCODE = {PelcoAxis.PAN: 0x51, PelcoAxis.TILT: 0x53, PelcoAxis.ZOOM: 0x55}
_RESPONSE_OPCODE = {PelcoAxis.PAN: 0x59, PelcoAxis.TILT: 0x5B, PelcoAxis.ZOOM: 0x5D}
_BY_OPCODE: dict[int, tuple[str, object]] = {
    **{op: ("preset", a) for a, op in _PRESET_OPCODE.items()},
    **{op: ("set", a) for a, op in _SET_OPCODE.items()},
    **{op: ("query", a) for a, op in _QUERY_OPCODE.items()},
    **{op: ("response", a) for a, op in _RESPONSE_OPCODE.items()},
}

# standard-command bits
_C1_FOCUS_NEAR, _C1_IRIS_OPEN, _C1_IRIS_CLOSE = 0x01, 0x02, 0x04
_C1_CAMERA, _C1_SCAN, _C1_RESERVED, _C1_SENSE = 0x08, 0x10, 0x60, 0x80
_C2_RIGHT, _C2_LEFT, _C2_UP, _C2_DOWN = 0x02, 0x04, 0x08, 0x10
_C2_TELE, _C2_WIDE, _C2_FOCUS_FAR = 0x20, 0x40, 0x80


def pelco_checksum(address: int, cmd1: int, cmd2: int, data1: int, data2: int) -> int:
    """Sum of bytes 2..6 of the frame mod 256."""
    return (address + cmd1 + cmd2 + data1 + data2) & 0xFF


def _frame(address: int, cmd1: int, cmd2: int, data1: int, data2: int) -> bytes:
    body = bytes((address, cmd1, cmd2, data1, data2))
    return bytes((SYNC,)) + body + bytes((sum(body) & 0xFF,))


def _check_byte(name: str, value: int) -> None:
    if not (isinstance(value, int) and 0 <= value <= 0xFF):
        raise ValueError(f"{name} must be a byte 0..255, got {value!r}")


def _check_direction(name: str, value: int) -> None:
    if value not in (-1, 0, 1):
        raise ValueError(f"{name} must be -1, 0 or +1, got {value!r}")


def _valid_speed(value: int) -> bool:
    return isinstance(value, int) and (0 <= value <= MAX_SPEED or value == TURBO)


def _bits(direction: int, plus: int, minus: int) -> int:
    return plus if direction > 0 else minus if direction < 0 else 0


class _Frame:
    """What every Pelco-D message shares: its frame from the address and four fields."""

    __slots__ = ()
    address: int

    def fields(self) -> tuple[int, int, int, int]:  # pragma: no cover - every message has it
        raise NotImplementedError

    def encode(self) -> bytes:
        return _frame(self.address, *self.fields())


@dataclass(frozen=True, slots=True)
class PelcoDrive(_Frame):
    """A standard command: drive pan/tilt/zoom/focus/iris; all zero is stop.

    ``camera`` / ``auto_scan``: None leaves the bit clear; True sets it with sense (on / auto),
    False without sense (off / manual). One frame has one sense bit, so True and False cannot
    be mixed.
    """

    address: int
    pan: int = 0
    tilt: int = 0
    zoom: int = 0
    focus: int = 0
    iris: int = 0
    pan_speed: int = 0
    tilt_speed: int = 0
    camera: bool | None = None
    auto_scan: bool | None = None

    def __post_init__(self) -> None:
        _check_byte("address", self.address)
        for name in ("pan", "tilt", "zoom", "focus", "iris"):
            _check_direction(name, getattr(self, name))
        for name in ("pan_speed", "tilt_speed"):
            speed = getattr(self, name)
            if not _valid_speed(speed):
                raise ValueError(f"{name} must be 0..63 or 255 (turbo), got {speed!r}")
        if {self.camera, self.auto_scan} >= {True, False}:
            raise ValueError("camera and auto_scan share the sense bit: both on or both off")

    @classmethod
    def stop(cls, address: int) -> Self:
        return cls(address)

    @property
    def is_stop(self) -> bool:
        return self == PelcoDrive(self.address)

    def fields(self) -> tuple[int, int, int, int]:
        sense = self.camera is True or self.auto_scan is True
        cmd1 = (
            (_C1_SENSE if sense else 0)
            | (_C1_CAMERA if self.camera is not None else 0)
            | (_C1_SCAN if self.auto_scan is not None else 0)
            | _bits(self.iris, _C1_IRIS_OPEN, _C1_IRIS_CLOSE)
            | (_C1_FOCUS_NEAR if self.focus < 0 else 0)
        )
        cmd2 = (
            _bits(self.pan, _C2_RIGHT, _C2_LEFT)
            | _bits(self.tilt, _C2_UP, _C2_DOWN)
            | _bits(self.zoom, _C2_TELE, _C2_WIDE)
            | (_C2_FOCUS_FAR if self.focus > 0 else 0)
        )
        return cmd1, cmd2, self.pan_speed, self.tilt_speed


@dataclass(frozen=True, slots=True)
class PelcoPreset(_Frame):
    """Set, clear or go to a preset (extended 03 / 05 / 07, data2 = preset number)."""

    address: int
    action: PresetAction
    preset: int

    def __post_init__(self) -> None:
        _check_byte("address", self.address)
        _check_byte("preset", self.preset)
        object.__setattr__(self, "action", PresetAction(self.action))

    def fields(self) -> tuple[int, int, int, int]:
        return 0, _PRESET_OPCODE[self.action], 0, self.preset


def _check_value(value: int) -> None:
    if not (isinstance(value, int) and 0 <= value <= 0xFFFF):
        raise ValueError(f"position value must be 0..65535, got {value!r}")


@dataclass(frozen=True, slots=True)
class _AxisValue(_Frame):
    """An extended message carrying one axis's position ``value`` in protocol units."""

    address: int
    axis: PelcoAxis
    value: int
    opcodes: ClassVar[dict[PelcoAxis, int]] = {}

    def __post_init__(self) -> None:
        _check_byte("address", self.address)
        _check_value(self.value)
        object.__setattr__(self, "axis", PelcoAxis(self.axis))

    def fields(self) -> tuple[int, int, int, int]:
        return 0, self.opcodes[self.axis], self.value >> 8, self.value & 0xFF


@dataclass(frozen=True, slots=True)
class PelcoSetPosition(_AxisValue):
    """Absolute positioning: 4B pan, 4D tilt, 4F zoom; ``value`` in protocol units."""

    opcodes: ClassVar[dict[PelcoAxis, int]] = _SET_OPCODE


@dataclass(frozen=True, slots=True)
class PelcoQuery(_Frame):
    """Position query: 51 pan, 53 tilt, 55 zoom (data bytes zero)."""

    address: int
    axis: PelcoAxis

    def __post_init__(self) -> None:
        _check_byte("address", self.address)
        object.__setattr__(self, "axis", PelcoAxis(self.axis))

    def fields(self) -> tuple[int, int, int, int]:
        return 0, _QUERY_OPCODE[self.axis], 0, 0


@dataclass(frozen=True, slots=True)
class PelcoPositionResponse(_AxisValue):
    """Answer to a position query: 59 pan, 5B tilt, 5D zoom; ``value`` in protocol units."""

    opcodes: ClassVar[dict[PelcoAxis, int]] = _RESPONSE_OPCODE


@dataclass(frozen=True, slots=True)
class PelcoExtended(_Frame):
    """Any other extended command (cmd1 = 0, odd opcode), e.g. write character, zoom speed."""

    address: int
    opcode: int
    data1: int
    data2: int

    def __post_init__(self) -> None:
        for name in ("address", "opcode", "data1", "data2"):
            _check_byte(name, getattr(self, name))
        if not self.opcode & 1:
            raise ValueError(f"extended opcodes are odd, got 0x{self.opcode:02X}")
        if _extended(self.address, self.opcode, self.data1, self.data2) is not None:
            raise ValueError(f"opcode 0x{self.opcode:02X} with these data has its own type")

    def fields(self) -> tuple[int, int, int, int]:
        return 0, self.opcode, self.data1, self.data2


@dataclass(frozen=True, slots=True)
class PelcoRaw(_Frame):
    """A frame with a good checksum that is none of the typed messages (kept, not dropped)."""

    address: int
    cmd1: int
    cmd2: int
    data1: int
    data2: int

    def __post_init__(self) -> None:
        for name in ("address", "cmd1", "cmd2", "data1", "data2"):
            _check_byte(name, getattr(self, name))
        if _specific(self.address, self.cmd1, self.cmd2, self.data1, self.data2) is not None:
            raise ValueError("these bytes decode to a typed message; use that type")

    def fields(self) -> tuple[int, int, int, int]:
        return self.cmd1, self.cmd2, self.data1, self.data2


PelcoMessage = (
    PelcoDrive
    | PelcoPreset
    | PelcoSetPosition
    | PelcoQuery
    | PelcoPositionResponse
    | PelcoExtended
    | PelcoRaw
)


def _extended(address: int, opcode: int, d1: int, d2: int) -> PelcoMessage | None:
    """The typed message of an extended command, or None if it has none (-> PelcoExtended)."""
    entry = _BY_OPCODE.get(opcode)
    if entry is None:
        return None
    kind, arg = entry
    if kind == "preset":
        return PelcoPreset(address, PresetAction(str(arg)), d2) if d1 == 0 else None
    axis = PelcoAxis(str(arg))
    if kind == "query":
        return PelcoQuery(address, axis) if d1 == 0 and d2 == 0 else None
    value = (d1 << 8) | d2
    if kind == "set":
        return PelcoSetPosition(address, axis, value)
    return PelcoPositionResponse(address, axis, value)


def _direction(bits: int, plus: int, minus: int) -> int | None:
    has_plus, has_minus = bool(bits & plus), bool(bits & minus)
    if has_plus and has_minus:
        return None
    return 1 if has_plus else -1 if has_minus else 0


def _drive(address: int, c1: int, c2: int, d1: int, d2: int) -> PelcoDrive | None:
    if c2 & 1 or c1 & _C1_RESERVED or not (_valid_speed(d1) and _valid_speed(d2)):
        return None
    sense = bool(c1 & _C1_SENSE)
    if sense and not c1 & (_C1_CAMERA | _C1_SCAN):
        return None  # a sense bit with nothing to qualify: keep as raw
    pan = _direction(c2, _C2_RIGHT, _C2_LEFT)
    tilt = _direction(c2, _C2_UP, _C2_DOWN)
    zoom = _direction(c2, _C2_TELE, _C2_WIDE)
    iris = _direction(c1, _C1_IRIS_OPEN, _C1_IRIS_CLOSE)
    far, near = bool(c2 & _C2_FOCUS_FAR), bool(c1 & _C1_FOCUS_NEAR)
    if pan is None or tilt is None or zoom is None or iris is None or (far and near):
        return None
    focus = 1 if far else -1 if near else 0
    return PelcoDrive(
        address, pan, tilt, zoom, focus, iris, d1, d2,
        camera=sense if c1 & _C1_CAMERA else None,
        auto_scan=sense if c1 & _C1_SCAN else None,
    )


def _specific(address: int, c1: int, c2: int, d1: int, d2: int) -> PelcoMessage | None:
    """The typed message for these fields, or None when only PelcoRaw can hold them."""
    if not c2 & 1:
        return _drive(address, c1, c2, d1, d2)
    if c1 != 0:
        return None
    return _extended(address, c2, d1, d2) or PelcoExtended(address, c2, d1, d2)


def decode_pelco(frame: bytes | bytearray | memoryview) -> PelcoMessage:
    """Decode exactly one 7-byte frame. Raises FrameError or ChecksumError (DecodeErrors)."""
    if not isinstance(frame, bytes | bytearray | memoryview):
        raise FrameError(f"cannot decode a {type(frame).__name__}")
    raw = bytes(frame)
    if len(raw) != FRAME_LEN:
        raise FrameError(f"a Pelco-D frame is 7 bytes, got {len(raw)}: {raw[:16].hex(' ')}")
    if raw[0] != SYNC:
        raise FrameError(f"a Pelco-D frame starts with FF, got {raw.hex(' ')}")
    address, c1, c2, d1, d2, checksum = raw[1:]
    expected = pelco_checksum(address, c1, c2, d1, d2)
    if checksum != expected:
        raise ChecksumError(
            f"Pelco-D checksum {checksum:02X}, expected {expected:02X}: {raw.hex(' ')}"
        )
    return _specific(address, c1, c2, d1, d2) or PelcoRaw(address, c1, c2, d1, d2)


class PelcoFramer(StreamFramer):
    """Cuts a byte stream into 7-byte frames: FF, then six bytes whose last is the checksum.

    Resynchronisation: bytes before an FF are junk; an FF whose would-be frame has a bad
    checksum is junk too (``resyncs`` += 1) and the search resumes at the next FF, so a valid
    frame after garbage is found again. Frames are stamped with the ``host_ns`` of the chunk
    that completed them. Every byte fed ends up in exactly one of: a frame, ``junk_bytes``,
    ``pending``.
    """

    frame_len: ClassVar[int] = FRAME_LEN

    @property
    def resyncs(self) -> int:
        """FF bytes whose would-be frame had a bad checksum."""
        return self._abandoned

    def _cut(self, buf: bytearray) -> tuple[Cut, int]:
        start = buf.find(SYNC)
        if start != 0:
            return Cut.JUNK, len(buf) if start < 0 else start
        if len(buf) < FRAME_LEN:
            return Cut.WAIT, 0
        if pelco_checksum(*buf[1:6]) == buf[6]:
            return Cut.FRAME, FRAME_LEN
        return Cut.ABANDON, 1
