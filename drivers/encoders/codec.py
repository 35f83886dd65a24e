"""Codec of the project's wheel-encoder board (``encoder_board.dbc``). No I/O, no clock.

Wire layout (source: the board's DBC shipped next to this module; Intel/little-endian)::

    ENCODER_TICKS  id 0x101, DLC 8, 100 Hz
      byte 0-1  LEFT_TICKS    uint16, wraps at 65536
      byte 2-3  RIGHT_TICKS   uint16, wraps at 65536
      byte 4-5  BOARD_TIME_MS uint16, board millisecond clock, wraps
      byte 6    bits 0-3 STATUS (bit0 left enc fault, bit1 right enc fault,
                bit2 motor driver fault, bit3 low battery), bits 4-7 COUNTER 0..15
      byte 7    CHECKSUM = sum(byte 0..6) mod 256
    ENCODER_STATUS id 0x102, DLC 8, 10 Hz
      byte 0-1 BATTERY_MV uint16 | byte 2 BOARD_TEMP_C int8 | byte 3 RX_ERROR_COUNT uint8
      byte 4 TX_ERROR_COUNT uint8 | byte 5-6 UPTIME_S uint16
      byte 7 bits 0-3 COUNTER, bits 4-7 spare (ignored on decode, 0 on encode)

Public API (stable)::

    ENCODER_TICKS_ID = 0x101; ENCODER_STATUS_ID = 0x102; DBC_PATH: Path
    board_database() -> cantools.database.can.Database         # cached
    EncoderTicks(left_ticks, right_ticks, board_time_ms, status=0, counter=0)
        .encode() -> bytes; .to_message(timestamp=0.0) -> can.Message
        EncoderTicks.decode(frame: bytes | can.Message) -> EncoderTicks
        .left_fault/.right_fault/.motor_fault/.low_battery -> bool
    EncoderStatus(battery_mv, board_temp_c, rx_error_count, tx_error_count, uptime_s, counter=0)
        (same methods)
    decode_board_frame(frame: can.Message) -> EncoderTicks | EncoderStatus   # by arbitration id
    BoardFrameDecoder()  # WheelFrameDecoder for the built-in board

The shipped DBC is the single source of the layout: encoding goes through cantools; decoding
through an unpacker compiled once from the DBC's signals (:func:`compile_unpacker`: the frame
as one little-endian integer, each signal a shift and a mask; 0.3 us a frame against cantools'
1.6 us, on the replay's 9903 frames), equal to cantools' ``Message.decode(data,
scaling=False)`` on every 8-byte payload (hypothesis tests); a message the unpacker does not
cover (big-endian, multiplexed, floats) is decoded by cantools. The checksum is checked on top.
The tests also check the DBC against an independent struct reading of the layout above. Every
decoder raises only :class:`drivers.errors.DecodeError` (:class:`~drivers.errors.ChecksumError`
on a bad checksum).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Self

import can
import cantools

from drivers.encoders.samples import WheelKind, WheelSample
from drivers.errors import ChecksumError, DecodeError
from drivers.transport import can_timestamp_ns
from hil_base.frozen import fast_init

DBC_PATH = Path(__file__).with_name("encoder_board.dbc")
ENCODER_TICKS_ID = 0x101
ENCODER_STATUS_ID = 0x102
FRAME_LEN = 8

STATUS_LEFT_ENCODER_FAULT = 0x1
STATUS_RIGHT_ENCODER_FAULT = 0x2
STATUS_MOTOR_DRIVER_FAULT = 0x4
STATUS_LOW_BATTERY = 0x8


Frame = bytes | bytearray | memoryview | can.Message


@functools.cache
def board_database() -> Any:
    """The board's DBC loaded by cantools (cached; a ``cantools.database.can.Database``)."""
    return cantools.database.load_file(str(DBC_PATH))


@functools.cache
def _message(frame_id: int) -> Any:
    return board_database().get_message_by_frame_id(frame_id)


def _decode_signals(frame_id: int, data: bytes | bytearray) -> dict[str, int]:
    try:
        signals: dict[str, int] = _message(frame_id).decode(
            data, decode_choices=False, scaling=False)
    except Exception as exc:  # cantools raises several types; normalise to ours
        raise DecodeError(f"cannot decode frame 0x{frame_id:03X}: {exc}") from exc
    return signals


Unpacker = Callable[[bytes | bytearray], tuple[int, ...]]


def compile_unpacker(message: Any, names: Sequence[str]) -> Unpacker | None:
    """A function of a payload of exactly ``message.length`` bytes to the raw values of the
    signals ``names`` (in that order), equal to ``message.decode(data, decode_choices=False,
    scaling=False)``; None when the message is not one it covers: every signal little-endian,
    integer, not multiplexed, inside the payload (otherwise cantools decodes). The caller checks
    the length. The expression is generated from the DBC's numbers only (shifts, masks)."""
    by_name = {s.name: s for s in message.signals}
    if message.is_multiplexed() or any(n not in by_name for n in names):
        return None
    terms = []
    for name in names:
        sig = by_name[name]
        if (sig.byte_order != "little_endian" or sig.is_float or sig.length < 1
                or sig.start + sig.length > 8 * message.length):
            return None
        raw = f"((v >> {sig.start}) & {(1 << sig.length) - 1})"
        if sig.is_signed:  # two's complement of the signal's width
            raw = f"({raw} ^ {1 << (sig.length - 1)}) - {1 << (sig.length - 1)}"
        terms.append(raw)
    body = eval(f"lambda v: ({', '.join(terms)},)", {"__builtins__": {}})
    from_bytes = int.from_bytes

    def unpack(data: bytes | bytearray) -> tuple[int, ...]:
        return body(from_bytes(data, "little"))  # type: ignore[no-any-return]

    return unpack


_TICKS_SIGNALS = ("LEFT_TICKS", "RIGHT_TICKS", "BOARD_TIME_MS", "STATUS", "COUNTER", "CHECKSUM")
_STATUS_SIGNALS = ("BATTERY_MV", "BOARD_TEMP_C", "RX_ERROR_COUNT", "TX_ERROR_COUNT", "UPTIME_S",
                   "COUNTER")


@functools.cache
def _unpacker(frame_id: int) -> Unpacker:
    """The board message's signals (``_TICKS_SIGNALS`` / ``_STATUS_SIGNALS`` order) from its
    8 payload bytes: compiled from the DBC, else through cantools."""
    names = _TICKS_SIGNALS if frame_id == ENCODER_TICKS_ID else _STATUS_SIGNALS
    fast = compile_unpacker(_message(frame_id), names)
    if fast is not None:
        return fast

    def slow(data: bytes | bytearray) -> tuple[int, ...]:
        sig = _decode_signals(frame_id, data)
        return tuple(sig[n] for n in names)

    return slow


def _ticks_checksum(data: bytes | bytearray) -> int:
    """Sum of bytes 0..6 mod 256 (the board firmware's rule, byte 7 carries it)."""
    return sum(data[:7]) & 0xFF


def _payload(frame: Frame, expected_id: int) -> bytes:
    """The 8 payload bytes of ``frame``, checking id and flags when it is a can.Message."""
    if isinstance(frame, can.Message):
        if frame.is_error_frame or frame.is_remote_frame:
            raise DecodeError(f"frame 0x{frame.arbitration_id:X} is an error or remote frame")
        if frame.is_extended_id or frame.arbitration_id != expected_id:
            raise DecodeError(
                f"frame id 0x{frame.arbitration_id:X} is not 0x{expected_id:03X}"
            )
        data = bytes(frame.data)
    elif isinstance(frame, bytes | bytearray | memoryview):
        data = bytes(frame)
    else:
        raise DecodeError(f"cannot decode a {type(frame).__name__}")
    if len(data) != FRAME_LEN:
        raise DecodeError(f"frame 0x{expected_id:03X} needs {FRAME_LEN} bytes, got {len(data)}")
    return data


def _check_range(name: str, value: int, lo: int, hi: int) -> None:
    if not isinstance(value, int) or not lo <= value <= hi:
        raise ValueError(f"{name}={value!r} outside [{lo}, {hi}]")


@fast_init
@dataclass(frozen=True, slots=True)
class EncoderTicks:
    """ENCODER_TICKS: cumulative tick counters, board time, status and rolling counter."""

    ARBITRATION_ID: ClassVar[int] = ENCODER_TICKS_ID

    left_ticks: int
    right_ticks: int
    board_time_ms: int
    status: int = 0
    counter: int = 0

    def __post_init__(self) -> None:
        _check_range("left_ticks", self.left_ticks, 0, 0xFFFF)
        _check_range("right_ticks", self.right_ticks, 0, 0xFFFF)
        _check_range("board_time_ms", self.board_time_ms, 0, 0xFFFF)
        _check_range("status", self.status, 0, 0xF)
        _check_range("counter", self.counter, 0, 0xF)

    @property
    def left_fault(self) -> bool:
        return bool(self.status & STATUS_LEFT_ENCODER_FAULT)

    @property
    def right_fault(self) -> bool:
        return bool(self.status & STATUS_RIGHT_ENCODER_FAULT)

    @property
    def motor_fault(self) -> bool:
        return bool(self.status & STATUS_MOTOR_DRIVER_FAULT)

    @property
    def low_battery(self) -> bool:
        return bool(self.status & STATUS_LOW_BATTERY)

    def _signals(self, checksum: int) -> dict[str, int]:
        return {"LEFT_TICKS": self.left_ticks, "RIGHT_TICKS": self.right_ticks,
                "BOARD_TIME_MS": self.board_time_ms, "STATUS": self.status,
                "COUNTER": self.counter, "CHECKSUM": checksum}

    def encode(self) -> bytes:
        message = _message(ENCODER_TICKS_ID)
        unsigned = message.encode(self._signals(0), scaling=False)
        return bytes(message.encode(self._signals(_ticks_checksum(unsigned)), scaling=False))

    def to_message(self, timestamp: float = 0.0) -> can.Message:
        return can.Message(timestamp=timestamp, arbitration_id=ENCODER_TICKS_ID,
                           is_extended_id=False, data=self.encode())

    @classmethod
    def decode(cls, frame: Frame) -> Self:
        data = _payload(frame, ENCODER_TICKS_ID)
        left, right, time_ms, status, counter, checksum = _unpacker(ENCODER_TICKS_ID)(data)
        expected = _ticks_checksum(data)
        if checksum != expected:
            raise ChecksumError(
                f"ENCODER_TICKS checksum 0x{checksum:02X}, expected 0x{expected:02X}")
        return cls(left, right, time_ms, status, counter)


@fast_init
@dataclass(frozen=True, slots=True)
class EncoderStatus:
    """ENCODER_STATUS: battery, temperature, CAN error counters, uptime."""

    ARBITRATION_ID: ClassVar[int] = ENCODER_STATUS_ID

    battery_mv: int
    board_temp_c: int
    rx_error_count: int
    tx_error_count: int
    uptime_s: int
    counter: int = 0

    def __post_init__(self) -> None:
        _check_range("battery_mv", self.battery_mv, 0, 0xFFFF)
        _check_range("board_temp_c", self.board_temp_c, -128, 127)
        _check_range("rx_error_count", self.rx_error_count, 0, 0xFF)
        _check_range("tx_error_count", self.tx_error_count, 0, 0xFF)
        _check_range("uptime_s", self.uptime_s, 0, 0xFFFF)
        _check_range("counter", self.counter, 0, 0xF)

    def encode(self) -> bytes:
        return bytes(_message(ENCODER_STATUS_ID).encode(
            {"BATTERY_MV": self.battery_mv, "BOARD_TEMP_C": self.board_temp_c,
             "RX_ERROR_COUNT": self.rx_error_count, "TX_ERROR_COUNT": self.tx_error_count,
             "UPTIME_S": self.uptime_s, "COUNTER": self.counter}, scaling=False))

    def to_message(self, timestamp: float = 0.0) -> can.Message:
        return can.Message(timestamp=timestamp, arbitration_id=ENCODER_STATUS_ID,
                           is_extended_id=False, data=self.encode())

    @classmethod
    def decode(cls, frame: Frame) -> Self:
        return cls(*_unpacker(ENCODER_STATUS_ID)(_payload(frame, ENCODER_STATUS_ID)))


def decode_board_frame(frame: can.Message) -> EncoderTicks | EncoderStatus:
    """Decode either board frame, chosen by arbitration id."""
    if not isinstance(frame, can.Message):
        raise DecodeError(f"cannot decode a {type(frame).__name__}: need a can.Message")
    if frame.arbitration_id == ENCODER_STATUS_ID:
        return EncoderStatus.decode(frame)
    return EncoderTicks.decode(frame)


class BoardFrameDecoder:
    """:class:`~drivers.encoders.samples.WheelFrameDecoder` for the built-in board."""

    arbitration_ids = frozenset({ENCODER_TICKS_ID, ENCODER_STATUS_ID})
    kind: WheelKind = "ticks"

    def __init__(self) -> None:
        self._ticks = _unpacker(ENCODER_TICKS_ID)

    def decode(self, msg: can.Message) -> WheelSample | EncoderStatus | None:
        if msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            return None
        ident = msg.arbitration_id
        if ident == ENCODER_TICKS_ID:
            # per-frame path: the checks of EncoderTicks.decode without the dataclass
            data = msg.data
            if len(data) != FRAME_LEN:
                raise DecodeError(f"frame 0x101 needs {FRAME_LEN} bytes, got {len(data)}")
            left, right, time_ms, status, counter, checksum = self._ticks(data)
            expected = sum(data[:7]) & 0xFF  # _ticks_checksum, inlined
            if checksum != expected:
                raise ChecksumError(
                    f"ENCODER_TICKS checksum 0x{checksum:02X}, expected 0x{expected:02X}")
            # positional, in WheelSample's field order: frame_ns, kind, left, right,
            # tick_modulus, counter, counter_modulus, device_time_ms, device_time_modulus_ms,
            # status, arbitration_id
            return WheelSample(can_timestamp_ns(msg), "ticks", left, right, 65536, counter, 16,
                               time_ms, 65536, status, ENCODER_TICKS_ID)
        if ident == ENCODER_STATUS_ID:
            return EncoderStatus.decode(msg)
        return None
