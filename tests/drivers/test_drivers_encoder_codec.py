"""The encoder board codec: golden bytes, round trips, an independent struct reference, fuzzing."""

from __future__ import annotations

import contextlib
import struct
from collections.abc import Callable
from typing import Any

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.encoders import codec
from drivers.encoders.codec import (
    DBC_PATH,
    ENCODER_STATUS_ID,
    ENCODER_TICKS_ID,
    BoardFrameDecoder,
    EncoderStatus,
    EncoderTicks,
    board_database,
    decode_board_frame,
)
from drivers.errors import ChecksumError, DecodeError

u16 = st.integers(0, 0xFFFF)
nib = st.integers(0, 15)
ticks_st = st.builds(EncoderTicks, u16, u16, u16, nib, nib)
status_st = st.builds(EncoderStatus, u16, st.integers(-128, 127), st.integers(0, 255),
                      st.integers(0, 255), u16, nib)


def test_dbc_layout_is_the_documented_one() -> None:
    db = board_database()
    ticks = db.get_message_by_frame_id(ENCODER_TICKS_ID)
    assert DBC_PATH.name == "encoder_board.dbc"
    assert (ticks.name, ticks.length, ticks.cycle_time, ticks.is_extended_frame) == (
        "ENCODER_TICKS", 8, 10, False)
    layout = {s.name: (s.start, s.length, s.byte_order, s.is_signed) for s in ticks.signals}
    assert layout == {
        "LEFT_TICKS": (0, 16, "little_endian", False),
        "RIGHT_TICKS": (16, 16, "little_endian", False),
        "BOARD_TIME_MS": (32, 16, "little_endian", False),
        "STATUS": (48, 4, "little_endian", False),
        "COUNTER": (52, 4, "little_endian", False),
        "CHECKSUM": (56, 8, "little_endian", False),
    }
    status = db.get_message_by_frame_id(ENCODER_STATUS_ID)
    assert (status.name, status.length, status.cycle_time) == ("ENCODER_STATUS", 8, 100)
    assert status.get_signal_by_name("BOARD_TEMP_C").is_signed


def test_golden_bytes() -> None:
    t = EncoderTicks(left_ticks=0x1234, right_ticks=0xFFFF, board_time_ms=1000, status=0b0101,
                     counter=9)
    # 34 12 | FF FF | E8 03 | 0x95 (counter 9 << 4 | status 5) | sum mod 256
    expected = bytes([0x34, 0x12, 0xFF, 0xFF, 0xE8, 0x03, 0x95])
    assert t.encode() == expected + bytes([sum(expected) % 256])
    assert t.encode()[7] == 0xC4  # 964 mod 256
    assert t.left_fault and not t.right_fault and t.motor_fault and not t.low_battery
    s = EncoderStatus(12600, -5, 3, 4, 3600, 2)
    assert s.encode() == bytes([0x38, 0x31, 0xFB, 3, 4, 0x10, 0x0E, 0x02])


# the layout of the task/firmware spec, read with struct: independent of the DBC and cantools
TICKS_REF = struct.Struct("<HHHBB")  # left, right, time, status | counter << 4, checksum
STATUS_REF = struct.Struct("<HbBBHB")  # battery, temp, rx, tx, uptime, counter | spare << 4


@settings(max_examples=300, deadline=None)
@given(ticks_st)
def test_ticks_round_trip_and_struct_reference_agree(t: EncoderTicks) -> None:
    data = t.encode()
    assert EncoderTicks.decode(data) == t
    assert EncoderTicks.decode(t.to_message()) == t
    assert decode_board_frame(t.to_message()) == t
    ref = TICKS_REF.pack(t.left_ticks, t.right_ticks, t.board_time_ms,
                         t.status | t.counter << 4, 0)
    assert data[:7] == ref[:7] and data[7] == sum(ref[:7]) % 256


@settings(max_examples=200, deadline=None)
@given(status_st)
def test_status_round_trip_and_struct_reference_agree(s: EncoderStatus) -> None:
    assert EncoderStatus.decode(s.encode()) == s
    assert decode_board_frame(s.to_message()) == s
    assert s.encode() == STATUS_REF.pack(s.battery_mv, s.board_temp_c, s.rx_error_count,
                                         s.tx_error_count, s.uptime_s, s.counter)


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=8, max_size=8))
def test_decoding_arbitrary_payloads_matches_struct_reference(data: bytes) -> None:
    left, right, time_ms, sc, checksum = TICKS_REF.unpack(data)
    if checksum != sum(data[:7]) % 256:
        with pytest.raises(ChecksumError):
            EncoderTicks.decode(data)
    else:
        assert EncoderTicks.decode(data) == EncoderTicks(left, right, time_ms, sc & 15, sc >> 4)
    battery, temp, rx, tx, uptime, cs = STATUS_REF.unpack(data)
    assert EncoderStatus.decode(data) == EncoderStatus(battery, temp, rx, tx, uptime, cs & 15)


def test_checksum_failure_is_typed() -> None:
    data = bytearray(EncoderTicks(1, 2, 3).encode())
    data[0] ^= 0x01
    with pytest.raises(ChecksumError):
        EncoderTicks.decode(bytes(data))
    with pytest.raises(ChecksumError):
        decode_board_frame(can.Message(arbitration_id=ENCODER_TICKS_ID, data=bytes(data),
                                         is_extended_id=False))


@pytest.mark.parametrize(
    "frame",
    [
        b"",
        bytes(7),
        bytes(9),
        can.Message(arbitration_id=0x102, data=bytes(8), is_extended_id=False),
        can.Message(arbitration_id=0x101, data=bytes(8), is_extended_id=True),
        can.Message(arbitration_id=0x101, is_remote_frame=True, is_extended_id=False, dlc=8),
        "not bytes",
    ],
)
def test_wrong_frames_raise_decode_error(frame: object) -> None:
    with pytest.raises(DecodeError):
        EncoderTicks.decode(frame)  # type: ignore[arg-type]


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=12))
def test_arbitrary_bytes_only_decode_error(data: bytes) -> None:
    decoders: list[Callable[[Any], object]] = [
        EncoderTicks.decode, EncoderStatus.decode, decode_board_frame]
    for decode in decoders:
        with contextlib.suppress(DecodeError):
            decode(data)


frames_st = st.builds(
    can.Message,
    arbitration_id=st.sampled_from([0x101, 0x102, 0x103, 0x7FF]),
    data=st.binary(max_size=8),
    is_extended_id=st.booleans(),
    is_error_frame=st.booleans(),
    is_remote_frame=st.just(False),
)


@settings(max_examples=400, deadline=None)
@given(frames_st)
def test_arbitrary_frames_only_decode_error(msg: can.Message) -> None:
    decoder = BoardFrameDecoder()
    for decode in (decoder.decode, decode_board_frame, EncoderTicks.decode):
        with contextlib.suppress(DecodeError):
            decode(msg)


def test_board_decoder_sample() -> None:
    t = EncoderTicks(65535, 3, 65530, 0b1000, 15)
    sample = BoardFrameDecoder().decode(t.to_message(timestamp=1.25))
    assert sample is not None and not isinstance(sample, EncoderStatus)
    assert (sample.left, sample.right, sample.device_time_ms, sample.counter, sample.status) == (
        65535, 3, 65530, 15, 8)
    assert sample.frame_ns == 1_250_000_000
    assert BoardFrameDecoder().decode(
        can.Message(arbitration_id=0x300, data=bytes(8), is_extended_id=False)) is None


@settings(max_examples=300, deadline=None)
@given(ticks_st, st.floats(0, 2e9))
def test_fast_path_matches_codec(t: EncoderTicks, stamp_s: float) -> None:
    sample = BoardFrameDecoder().decode(t.to_message(timestamp=stamp_s))
    assert sample is not None and not isinstance(sample, EncoderStatus)
    assert (sample.left, sample.right, sample.device_time_ms, sample.status, sample.counter) == (
        t.left_ticks, t.right_ticks, t.board_time_ms, t.status, t.counter)
    assert sample.frame_ns == round(stamp_s * 1e6) * 1000


# the unpacker compiled from the DBC against cantools (the reference it replaces per frame)
def _cantools(frame_id: int, data: bytes, names: tuple[str, ...]) -> tuple[int, ...]:
    sig = board_database().get_message_by_frame_id(frame_id).decode(
        data, decode_choices=False, scaling=False)
    return tuple(sig[n] for n in names)


@settings(max_examples=500, deadline=None)
@given(st.binary(min_size=8, max_size=8))
def test_compiled_unpacker_equals_cantools(data: bytes) -> None:
    for frame_id, names in ((ENCODER_TICKS_ID, codec._TICKS_SIGNALS),
                            (ENCODER_STATUS_ID, codec._STATUS_SIGNALS)):
        message = board_database().get_message_by_frame_id(frame_id)
        unpack = codec.compile_unpacker(message, names)
        assert unpack is not None
        assert unpack(data) == unpack(bytearray(data)) == _cantools(frame_id, data, names)
        assert codec._unpacker(frame_id)(data) == _cantools(frame_id, data, names)


_OTHER_DBC = """VERSION ""
BS_:
BU_: A
BO_ 1 MIXED: 8 A
 SG_ S3 : 0|3@1- (1,0) [0|0] "" A
 SG_ S12 : 3|12@1- (1,0) [0|0] "" A
 SG_ U1 : 15|1@1+ (1,0) [0|0] "" A
 SG_ S48 : 16|48@1- (1,0) [0|0] "" A
BO_ 4 WHOLE: 8 A
 SG_ S64 : 0|64@1- (1,0) [0|0] "" A
BO_ 2 BIG: 8 A
 SG_ B : 7|16@0+ (1,0) [0|0] "" A
BO_ 3 MUX: 8 A
 SG_ M M : 0|8@1+ (1,0) [0|0] "" A
 SG_ X m1 : 8|8@1+ (1,0) [0|0] "" A
"""


@settings(max_examples=300, deadline=None)
@given(st.binary(min_size=8, max_size=8))
def test_compiled_unpacker_signed_and_odd_widths_equal_cantools(data: bytes) -> None:
    import cantools

    db = cantools.database.load_string(_OTHER_DBC, "dbc")
    for name, names in (("MIXED", ("S48", "S3", "U1", "S12")), ("WHOLE", ("S64",))):
        msg = db.get_message_by_name(name)
        unpack = codec.compile_unpacker(msg, names)
        assert unpack is not None
        sig = msg.decode(data, decode_choices=False, scaling=False)
        assert unpack(data) == tuple(sig[n] for n in names)


def test_compile_unpacker_refuses_what_it_does_not_cover() -> None:
    import cantools

    db = cantools.database.load_string(_OTHER_DBC, "dbc")
    assert codec.compile_unpacker(db.get_message_by_name("BIG"), ("B",)) is None
    assert codec.compile_unpacker(db.get_message_by_name("MUX"), ("M",)) is None
    assert codec.compile_unpacker(db.get_message_by_name("MIXED"), ("NOPE",)) is None


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=8, max_size=8))
def test_cantools_fallback_equals_the_compiled_path(data: bytes) -> None:
    fast = codec._unpacker(ENCODER_TICKS_ID)
    codec._unpacker.cache_clear()
    try:
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(codec, "compile_unpacker", lambda message, names: None)
            slow = codec._unpacker(ENCODER_TICKS_ID)
            assert slow is not fast
            assert slow(data) == fast(data)
            slow_status = codec._unpacker(ENCODER_STATUS_ID)
            assert slow_status(data) == _cantools(ENCODER_STATUS_ID, data,
                                                  codec._STATUS_SIGNALS)
    finally:
        codec._unpacker.cache_clear()
