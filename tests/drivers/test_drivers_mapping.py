"""User DBCs: the real Honda log (checksums, speed profile) and the comma body DBC."""

from __future__ import annotations

import contextlib
import math
from pathlib import Path

import can
import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.canlog import read_candump
from drivers.checksums import honda_checksum, sum8
from drivers.encoders.mapping import DbcWheelDecoder, WheelSignalMapping
from drivers.encoders.odometry import DiffDriveGeometry, DiffDriveOdometry
from drivers.errors import ChecksumError, ConfigError, DecodeError

HONDA_MAPPING = {
    "message": "WHEEL_SPEEDS", "left_signal": "WHEEL_SPEED_FL", "right_signal": "WHEEL_SPEED_FR",
    "kind": "speed", "speed_unit": "km/h", "checksum_signal": "CHECKSUM",
    "checksum_algorithm": "honda",
}
BODY_MAPPING = {
    "message": "MOTORS_DATA", "left_signal": "SPEED_L", "right_signal": "SPEED_R",
    "kind": "speed", "speed_scale_mps": 0.01, "counter_signal": "COUNTER",
    "checksum_signal": "CHECKSUM", "checksum_algorithm": "sum8",
}


@pytest.fixture(scope="module")
def honda(third_party_data: Path) -> DbcWheelDecoder:
    return DbcWheelDecoder(third_party_data / "can/honda_wheel_speeds_subset.dbc",
                           WheelSignalMapping.from_config(HONDA_MAPPING))


@pytest.fixture(scope="module")
def civic_frames(shared_data: Path) -> list[can.Message]:
    return [m for m in read_candump(shared_data / "can/civic_19_type_r_turnonanddrive.log")
            if m.arbitration_id == 0x1D0]


def test_honda_log_checksums_and_profile(honda: DbcWheelDecoder,
                                         civic_frames: list[can.Message]) -> None:
    assert len(civic_frames) == 803
    samples = []
    failures = 0
    for m in civic_frames:
        try:
            s = honda.decode(m)
        except ChecksumError:
            failures += 1
            continue
        assert s is not None
        samples.append(s)
    assert failures == 0 and len(samples) == 803
    kmh = [3.6 * max(s.left, s.right) for s in samples]
    assert 9.0 <= max(kmh) <= 10.0
    assert max(kmh) == pytest.approx(9.56, abs=0.005)  # FR, 0.01 km/h resolution
    assert kmh[0] == pytest.approx(0.0, abs=0.05) and kmh[-1] == pytest.approx(0.0, abs=0.05)
    # all four wheels (cantools directly): the fastest wheel's profile is 0 -> ~9.5 -> 0 km/h
    wheels = ("FL", "FR", "RL", "RR")
    profile = [max(honda.db.decode_message(0x1D0, m.data)[f"WHEEL_SPEED_{w}"] for w in wheels)
               for m in civic_frames]
    assert 9.0 <= max(profile) <= 10.0
    assert profile[0] == pytest.approx(0.0, abs=0.05)
    assert profile[-1] == pytest.approx(0.0, abs=0.05)


def test_honda_checksum_rejects_corruption(honda: DbcWheelDecoder,
                                          civic_frames: list[can.Message]) -> None:
    m = civic_frames[400]
    data = bytearray(m.data)
    data[2] ^= 0x10
    bad = can.Message(arbitration_id=m.arbitration_id, data=bytes(data), is_extended_id=False)
    assert not honda.checksum_ok(bad)
    with pytest.raises(ChecksumError):
        honda.decode(bad)


def test_honda_odometry_distance_matches_speed_integral(
    honda: DbcWheelDecoder, civic_frames: list[can.Message]
) -> None:
    odo = DiffDriveOdometry(DiffDriveGeometry(wheel_radius_m=0.33, track_width_m=1.6),
                            max_gap_s=1.0)
    dist = 0.0
    for m in civic_frames:
        s = honda.decode(m)
        assert s is not None
        ev = odo.update(s, host_ns=0)
        if ev is not None:
            dist += 0.5 * (ev.d_left_m + ev.d_right_m)
    t = [m.timestamp for m in civic_frames]
    cantools_db = honda.db
    v = [0.5 / 3.6 * (cantools_db.decode_message(0x1D0, m.data)["WHEEL_SPEED_FL"]
                      + cantools_db.decode_message(0x1D0, m.data)["WHEEL_SPEED_FR"])
         for m in civic_frames]
    steps = [(i, t[i + 1] - t[i]) for i in range(len(t) - 1)]
    ref = sum(0.5 * (v[i] + v[i + 1]) * dt for i, dt in steps if dt <= 1.0)
    assert dist == pytest.approx(ref, rel=1e-6)
    # the log has silences longer than max_gap_s: each one restarts the baseline, counted
    assert odo.counters.resyncs == sum(dt > 1.0 for _, dt in steps) > 0
    assert 10.0 < dist < 200.0  # a short low-speed drive


def test_honda_checksum_golden() -> None:
    # a Civic frame from the log: 00 00 00 00 00 00 00 0a -> checksum nibble 0xA
    assert honda_checksum(0x1D0, bytes(7) + b"\x00") == 0xA
    assert sum8(b"\x01\x02\xff") == 2


@pytest.fixture(scope="module")
def body(third_party_data: Path) -> DbcWheelDecoder:
    return DbcWheelDecoder(third_party_data / "can/comma_body.dbc",
                           WheelSignalMapping.from_config(BODY_MAPPING))


@settings(max_examples=150, deadline=None)
@given(st.integers(-1000, 1000), st.integers(-1000, 1000), st.integers(0, 15))
def test_comma_body_round_trip(body: DbcWheelDecoder, left: int, right: int,
                               counter: int) -> None:
    db = body.db
    values = {"SPEED_L": left, "SPEED_R": right, "ELEC_ANGLE_L": 0, "ELEC_ANGLE_R": 0,
              "COUNTER": counter, "CHECKSUM": 0}
    data = bytearray(db.encode_message("MOTORS_DATA", values))
    data[7] = sum(data[:7]) & 0xFF  # CHECKSUM is the whole byte 7 (63|8@0+)
    msg = can.Message(arbitration_id=513, data=bytes(data), is_extended_id=False)
    s = body.decode(msg)
    assert s is not None
    assert (s.left, s.right, s.counter) == (pytest.approx(left * 0.01),
                                            pytest.approx(right * 0.01), counter)
    assert body.encode(left, right, counter=counter).data == msg.data


def test_body_counter_modulus_from_dbc(body: DbcWheelDecoder) -> None:
    s = body.decode(body.encode(1, 2, counter=15))
    assert s is not None and s.counter_modulus == 16


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=10), st.sampled_from([0x1D0, 513, 0x158]), st.booleans())
def test_dbc_decoders_arbitrary_frames_only_decode_error(
    honda: DbcWheelDecoder, body: DbcWheelDecoder, data: bytes, ident: int, ext: bool
) -> None:
    msg = can.Message(arbitration_id=ident, data=data, is_extended_id=ext)
    for decoder in (honda, body):
        with contextlib.suppress(DecodeError):
            decoder.decode(msg)


def test_ticks_mapping_wraps(third_party_data: Path) -> None:
    mapping = WheelSignalMapping.from_config(
        {"message": "MOTORS_ANGLE", "left_signal": "LEFT_HALL_SENSOR",
         "right_signal": "RIGHT_HALL_SENSOR", "kind": "ticks", "tick_modulus": 360})
    dec = DbcWheelDecoder(third_party_data / "can/comma_body.dbc", mapping)
    s = dec.decode(dec.encode(359, 10))
    assert s is not None and (s.left, s.right, s.kind) == (359, 10, "ticks")


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"kind": "pulses"}, "kind"),
        ({"speed_unit": "furlong/h"}, "speed_unit"),
        ({"checksum_algorithm": "crc99"}, "checksum_algorithm"),
        ({"checksum_signal": None}, "go together"),
    ],
)
def test_mapping_config_errors(change: dict[str, object], match: str) -> None:
    cfg = {**HONDA_MAPPING, **change}
    cfg = {k: v for k, v in cfg.items() if v is not None}
    with pytest.raises(ConfigError, match=match):
        WheelSignalMapping.from_config(cfg)


def test_mapping_against_dbc_errors(third_party_data: Path, tmp_path: Path) -> None:
    dbc = third_party_data / "can/honda_wheel_speeds_subset.dbc"
    with pytest.raises(ConfigError, match="no message"):
        DbcWheelDecoder(dbc, WheelSignalMapping.from_config({**HONDA_MAPPING, "message": "X"}))
    with pytest.raises(ConfigError, match="no signal"):
        DbcWheelDecoder(dbc, WheelSignalMapping.from_config(
            {**HONDA_MAPPING, "left_signal": "NOPE"}))
    with pytest.raises(ConfigError, match="missing key"):
        WheelSignalMapping.from_config({"message": "WHEEL_SPEEDS"})
    broken = tmp_path / "broken.dbc"
    broken.write_text("BO_ nonsense")
    with pytest.raises(ConfigError, match="cannot load DBC"):
        DbcWheelDecoder(broken, WheelSignalMapping.from_config(HONDA_MAPPING))
    assert isinstance(cantools.database.load_file(str(dbc)), cantools.database.can.Database)
    assert math.isclose(WheelSignalMapping.from_config(HONDA_MAPPING).speed_scale_mps, 1 / 3.6)


MUX_DBC = """VERSION ""

NS_ :

BS_:

BU_: ECU

BO_ 464 WHEELS: 8 ECU
 SG_ PAGE M : 0|8@1+ (1,0) [0|255] "" ECU
 SG_ LEFT m0 : 15|16@0+ (0.01,0) [0|655.35] "km/h" ECU
 SG_ RIGHT m0 : 31|16@0+ (0.01,0) [0|655.35] "km/h" ECU
 SG_ OTHER m1 : 8|16@1+ (0.01,0) [0|655.35] "km/h" ECU
"""


def test_multiplexed_wheel_signals(tmp_path: Path) -> None:
    """Wheel speeds on multiplexer page 0 (big-endian): a page-0 frame decodes, a frame of
    another page is a DecodeError (it was a KeyError out of the receive loop: an internal
    error of hil perceive); signals on different pages are refused when the decoder is made."""
    dbc = tmp_path / "mux.dbc"
    dbc.write_text(MUX_DBC)
    mapping = {"message": "WHEELS", "left_signal": "LEFT", "right_signal": "RIGHT",
               "kind": "speed", "speed_unit": "km/h"}
    dec = DbcWheelDecoder(dbc, WheelSignalMapping.from_config(mapping))
    s = dec.decode(can.Message(arbitration_id=464, is_extended_id=False,
                               data=bytes([0, 0x10, 0x27, 0x03, 0xE8, 0, 0, 0])))
    assert s is not None and (s.left, s.right) == pytest.approx((41.35 / 3.6, 10.0 / 3.6))
    page1 = can.Message(arbitration_id=464, is_extended_id=False, data=bytes([1] + [0] * 7))
    with pytest.raises(DecodeError, match="frame without LEFT, RIGHT"):
        dec.decode(page1)
    with pytest.raises(ConfigError, match="LEFT, OTHER are never in one frame"):
        DbcWheelDecoder(dbc, WheelSignalMapping.from_config({**mapping, "right_signal": "OTHER"}))


FLOAT_DBC = """VERSION ""

NS_ :

BS_:

BU_: ECU

BO_ 2566853172 WHEELS_F: 8 ECU
 SG_ LEFT : 0|32@1- (1,0) [0|0] "m/s" ECU
 SG_ RIGHT : 32|32@1- (1,0) [0|0] "m/s" ECU

SIG_VALTYPE_ 2566853172 LEFT : 1;
SIG_VALTYPE_ 2566853172 RIGHT : 1;
"""


@pytest.mark.parametrize("kind", ["speed", "ticks"])
def test_non_finite_float_wheel_signals_are_decode_errors(tmp_path: Path, kind: str) -> None:
    """IEEE float signals (extended id) holding NaN or inf: a DecodeError. Before, ticks raised
    ValueError / OverflowError out of the receive loop and speeds went on as NaN / inf."""
    import struct

    dbc = tmp_path / "float.dbc"
    dbc.write_text(FLOAT_DBC)
    dec = DbcWheelDecoder(dbc, WheelSignalMapping.from_config(
        {"message": "WHEELS_F", "left_signal": "LEFT", "right_signal": "RIGHT", "kind": kind,
         **({"speed_unit": "m/s"} if kind == "speed" else {})}))

    def frame(left: float, right: float) -> can.Message:
        return can.Message(arbitration_id=0x18FF1234, is_extended_id=True,
                           data=struct.pack("<ff", left, right))

    s = dec.decode(frame(1.5, -2.0))
    assert s is not None
    assert (s.left, s.right) == ((1.5, -2.0) if kind == "speed" else (1, 65534))
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(DecodeError, match="not finite"):
            dec.decode(frame(0.0, bad))
