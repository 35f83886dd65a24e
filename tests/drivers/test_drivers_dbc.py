"""drivers.dbc: the strict load first, then each named relaxation real cars' DBCs need (29-bit
ids without the extended flag, VAL_ tables of missing signals, overlapping signals decoded
one by one); syntax errors stay errors; the wheel driver checks its own mapped signals."""

from __future__ import annotations

from pathlib import Path

import can
import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.dbc import (
    DbcLoadError,
    MessageDecoder,
    load_dbc,
    load_dbc_text,
    mapped_signals_problem,
    overlapping,
)
from drivers.encoders.mapping import DbcWheelDecoder, WheelSignalMapping
from drivers.errors import ConfigError

HEADER = 'VERSION ""\n\nBU_: XXX\n\n'
#: a 29-bit id written as opendbc writes some: 316558503 = 0x12DE4CA7, without bit 31
WIDE_ID = HEADER + """BO_ 316558503 CAMERA: 8 XXX
 SG_ MODE : 0|2@1+ (1,0) [0|3] "" XXX
 SG_ SPEED : 8|16@1+ (0.01,0) [0|655.35] "km/h" XXX

BO_ 464 WHEEL: 8 XXX
 SG_ RL : 0|16@1+ (0.01,0) [0|655.35] "km/h" XXX

CM_ BO_ 316558503 "the front camera";
BA_DEF_ BO_ "GenMsgCycleTime" INT 0 10000;
BA_ "GenMsgCycleTime" BO_ 316558503 50;
VAL_ 316558503 MODE 2 "sport" 1 "eco" 0 "off" ;
"""
UNUSED_VAL = HEADER + """BO_ 464 WHEEL: 8 XXX
 SG_ RL : 0|16@1+ (0.01,0) [0|655.35] "km/h" XXX

VAL_ 464 GONE 1 "on" 0 "off" ;
VAL_ 464 RL 0 "stopped" ;
"""
#: WHEEL: RL and RR are mapped and apart; ALT reads bytes 1-2 again (another reading)
OVERLAP = HEADER + """BO_ 464 WHEEL: 8 XXX
 SG_ RL : 0|16@1+ (0.01,0) [0|655.35] "km/h" XXX
 SG_ RR : 16|16@1+ (0.01,0) [0|655.35] "km/h" XXX
 SG_ ALT : 8|16@1+ (1,0) [0|65535] "" XXX
 SG_ FLAGS : 32|8@1+ (1,0) [0|255] "" XXX
"""


def test_a_strict_dbc_loads_strictly() -> None:
    loaded = load_dbc_text(HEADER + "BO_ 464 WHEEL: 8 XXX\n SG_ RL : 0|16@1+ (1,0) [0|1] \"\" X\n")
    assert loaded.strict and loaded.notes == ()


def test_wide_ids_without_the_flag_are_extended_everywhere() -> None:
    with pytest.raises(Exception, match="more than 11 bits"):
        cantools.database.load_string(WIDE_ID, database_format="dbc", strict=False)
    loaded = load_dbc_text(WIDE_ID)
    assert loaded.notes == ("1 message id(s) above 0x7FF without the extended flag read as "
                            "extended (29-bit) ids",)
    cam = loaded.db.get_message_by_name("CAMERA")
    assert (cam.frame_id, cam.is_extended_frame) == (0x12DE4CA7, True)
    assert cam.comment == "the front camera" and cam.cycle_time == 50  # references followed
    assert cam.get_signal_by_name("MODE").choices[2] == "sport"
    wheel = loaded.db.get_message_by_name("WHEEL")
    assert (wheel.frame_id, wheel.is_extended_frame) == (464, False)  # a standard id stays
    values = MessageDecoder(cam).decode(bytes([2, 0x10, 0x27, 0, 0, 0, 0, 0]))
    assert str(values["MODE"]) == "sport" and values["SPEED"] == pytest.approx(100.0)


def test_val_tables_of_missing_signals_are_left_out() -> None:
    loaded = load_dbc_text(UNUSED_VAL)
    assert loaded.notes == ("1 VAL_ table(s) of signals that do not exist left out",)
    rl = loaded.db.get_message_by_name("WHEEL").get_signal_by_name("RL")
    assert rl.choices[0] == "stopped"


def test_overlapping_signals_load_and_decode_one_by_one() -> None:
    loaded = load_dbc_text(OVERLAP)
    assert len(loaded.notes) == 1 and "strict checks" in loaded.notes[0]
    msg = loaded.db.get_message_by_name("WHEEL")
    assert overlapping(msg)
    with pytest.raises(Exception, match="unpacking failed"):
        msg.decode(bytes(8))  # what cantools does with such a message
    data = bytes([0x10, 0x27, 0x20, 0x4E, 7, 0, 0, 0])
    assert MessageDecoder(msg).decode(data) == {
        "RL": pytest.approx(100.0), "RR": pytest.approx(200.0), "ALT": 0x2027, "FLAGS": 7}


SINGLE = {name: cantools.database.load_string(
    HEADER + f"BO_ 464 WHEEL: 8 XXX\n{line}\n", database_format="dbc").messages[0]
    for name, line in (
        ("RL", ' SG_ RL : 0|16@1+ (0.01,0) [0|655.35] "km/h" XXX'),
        ("RR", ' SG_ RR : 16|16@1+ (0.01,0) [0|655.35] "km/h" XXX'),
        ("ALT", ' SG_ ALT : 8|16@1+ (1,0) [0|65535] "" XXX'),
        ("FLAGS", ' SG_ FLAGS : 32|8@1+ (1,0) [0|255] "" XXX'))}


@settings(max_examples=200, deadline=None)
@given(data=st.binary(min_size=8, max_size=8))
def test_one_by_one_equals_each_signal_alone(data: bytes) -> None:
    """Each signal of the overlapping message decodes as a strict one-signal DBC decodes it."""
    msg = load_dbc_text(OVERLAP).db.get_message_by_name("WHEEL")
    got = MessageDecoder(msg).decode(data)
    assert got == {name: m.decode(data)[name] for name, m in SINGLE.items()}
    plain = SINGLE["RL"]
    assert MessageDecoder(plain).decode(data) == plain.decode(data)  # no overlap: cantools'


def test_syntax_errors_and_missing_files_stay_errors(tmp_path: Path) -> None:
    with pytest.raises(DbcLoadError, match="x.dbc: cannot load DBC: .*Invalid syntax"):
        load_dbc_text(HEADER + "BO_ 464 2WHEEL: 8 XXX\n", "x.dbc")
    with pytest.raises(DbcLoadError, match="cannot read DBC"):
        load_dbc(tmp_path / "none.dbc")


def test_the_wheel_driver_checks_its_own_signals(tmp_path: Path) -> None:
    """A mapped message whose other signals overlap decodes (signal by signal); mapped
    signals that share bits, or run past the message, are refused in one ConfigError."""
    dbc = tmp_path / "car.dbc"
    dbc.write_text(OVERLAP)
    mapping = {"message": "WHEEL", "left_signal": "RL", "right_signal": "RR",
               "kind": "speed", "speed_unit": "km/h"}
    dec = DbcWheelDecoder(dbc, WheelSignalMapping.from_config(mapping))
    assert dec.dbc_notes and "strict checks" in dec.dbc_notes[0]
    sample = dec.decode(can.Message(arbitration_id=464, is_extended_id=False,
                                    data=bytes([0x10, 0x0E, 0x20, 0x1C, 0, 0, 0, 0])))
    assert sample is not None
    assert (sample.left, sample.right) == pytest.approx((36.0 / 3.6, 72.0 / 3.6))
    with pytest.raises(ConfigError, match="signals RL and ALT share bits"):
        DbcWheelDecoder(dbc, WheelSignalMapping.from_config({**mapping, "right_signal": "ALT"}))
    msg = load_dbc_text(OVERLAP).db.get_message_by_name("WHEEL")
    assert mapped_signals_problem(msg, ["RL", "RR", "FLAGS"]) is None
    past = load_dbc_text(HEADER + 'BO_ 464 W: 2 XXX\n SG_ A : 0|8@1+ (1,0) [0|1] "" X\n'
                         ' SG_ B : 8|16@1+ (1,0) [0|1] "" X\n').db.messages[0]
    assert mapped_signals_problem(past, ["A", "B"]) == "signal B does not fit in the 2-byte message"


def test_comments_semicolons_and_bare_fractions() -> None:
    """Three syntax slips of real DBCs (opendbc's Honda common file, Hyundai, Stellantis):
    a signal comment without the signal's name, a VAL_ line without its ';', '.25'."""
    text = HEADER + """BO_ 304 GAS: 8 XXX
 SG_ TORQ : 4|13@0+ (.25,-500) [-500|1547.5] "Nm" XXX
 SG_ GEAR : 32|3@1+ (1,0) [0|7] "" XXX

VAL_ 304 GEAR 2 "D" 1 "R" 0 "P"
VAL_ 304 TORQ 0 "none" ;
CM_ SG_ 304 "Seems to be platform-agnostic";
CM_ 145 "a message comment without BO_";
CM_ SG_ 304 GEAR "the gear,
over two lines";
"""
    with pytest.raises(Exception, match="Invalid syntax"):
        cantools.database.load_string(text, database_format="dbc", strict=False)
    loaded = load_dbc_text(text)
    assert set(loaded.notes) == {
        "2 comment(s) (CM_) in a form cantools does not parse left out",
        "1 VAL_ line(s) without their closing ';' closed",
        "1 number(s) without a leading zero (.25) in signal lines read as 0.25"}
    msg = loaded.db.get_message_by_name("GAS")
    torq, gear = msg.get_signal_by_name("TORQ"), msg.get_signal_by_name("GEAR")
    assert (torq.scale, torq.offset) == (0.25, -500)
    assert gear.comment == "the gear,\nover two lines" and gear.choices[2] == "D"
