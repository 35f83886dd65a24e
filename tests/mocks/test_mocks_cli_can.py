"""``hil can decode`` / ``hil can convert``, including bad input (one line, exit 2)."""

from __future__ import annotations

import itertools
import json
from datetime import UTC, datetime
from pathlib import Path

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.cli import main
from hil_mocks.can_tools import asc_datetime

from ..conftest import SimCanLog

HONDA = "can/civic_19_type_r_turnonanddrive.log"
DBC = "can/honda_wheel_speeds_subset.dbc"


def test_convert_reports_counts(shared_data: Path, tmp_path: Path,
                                capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "civic.mcap"
    assert main(["can", "convert", str(shared_data / HONDA), str(out)]) == 0
    assert "28835 frames read, 28835 written" in capsys.readouterr().out
    asc = tmp_path / "civic.asc"
    assert main(["can", "convert", str(out), str(asc)]) == 0
    back = list(can.LogReader(asc))
    assert len(back) == 28835
    assert [(m.arbitration_id, bytes(m.data)) for m in back[:50]] == [
        (m.arbitration_id, bytes(m.data))
        for m in itertools.islice(can.LogReader(shared_data / HONDA), 50)
    ]


def test_decode_wheel_speeds_json(shared_data: Path, third_party_data: Path, tmp_path: Path,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    mcap = tmp_path / "civic.mcap"
    main(["can", "convert", str(shared_data / HONDA), str(mcap)])
    capsys.readouterr()
    rc = main(["can", "decode", str(mcap), "--dbc", str(third_party_data / DBC),
               "--messages", "WHEEL_SPEEDS", "--json"])
    assert rc == 0
    cap = capsys.readouterr()
    rows = [json.loads(line) for line in cap.out.splitlines()]
    assert len(rows) == 803 and {r["id"] for r in rows} == {0x1D0}
    fl = [r["signals"]["WHEEL_SPEED_FL"] for r in rows]
    assert fl[0] == 0 and fl[-1] == 0 and 9.0 < max(fl) < 10.5  # 0 -> ~9.5 km/h -> 0
    assert "28835 frames, 803 decoded" in cap.err
    assert "filtered out" in cap.err and "not in the DBC" in cap.err


def test_decode_text_lines_and_undecodable_counted(third_party_data: Path, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "x.log"
    log.write_text("(1.000000) can0 1D0#0000000000000000\n"
                   "(1.010000) can0 1D0#00\n"  # too short for WHEEL_SPEEDS: undecodable
                   "(1.020000) can0 123#01\n")  # not in the DBC
    assert main(["can", "decode", str(log), "--dbc", str(third_party_data / DBC)]) == 0
    cap = capsys.readouterr()
    lines = cap.out.splitlines()
    assert len(lines) == 1 and lines[0].startswith("1.000000 0x1D0 WHEEL_SPEEDS WHEEL_SPEED_FL=0")
    assert "3 frames, 1 decoded, 0 filtered out, 1 not in the DBC (1 ids), 1 undecodable" in cap.err
    assert "0x1D0: 1 frame undecodable (DecodeError: Wrong data size: 1 instead of 8 bytes)" \
        in cap.err.splitlines()[-1]


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["can", "decode", "{tmp}/missing.log", "--dbc", "{data}/" + DBC], "no such CAN log"),
        (["can", "decode", "{log}", "--dbc", "{tmp}/bad.dbc"], "cannot load DBC"),
        (["can", "decode", "{log}", "--dbc", "{tmp}/none.dbc"], "no such DBC"),
        (["can", "decode", "{tmp}/x.xyz", "--dbc", "{data}/" + DBC], "unknown CAN log format"),
        (["can", "decode", "{log}", "--dbc", "{data}/" + DBC, "--messages", "NOPE"],
         "not in the DBC"),
        (["can", "convert", "{log}", "{tmp}/out.xyz"], "unknown CAN log format"),
        (["can", "convert", "{tmp}/garbage.log", "{tmp}/out.mcap"], "cannot read as .log"),
        (["can", "decode", "{tmp}/junk.mcap", "--dbc", "{data}/" + DBC], "junk.mcap"),
    ],
)
def test_bad_input_is_one_line_exit_2(argv: list[str], needle: str, third_party_data: Path,
                                      sim_can_log: SimCanLog, tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "bad.dbc").write_text("BO_ this is not a dbc\n SG_ ???\n")
    (tmp_path / "x.xyz").write_text("hello\n")
    (tmp_path / "junk.mcap").write_bytes(b"\x00" * 64)
    (tmp_path / "garbage.log").write_text("(1.0) can0 123#0102\n(xyz) can0 12#zz\n")
    args = [a.format(tmp=tmp_path, data=third_party_data, log=sim_can_log.path) for a in argv]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hil: error:") and needle in err[0], err


MUX_DBC = """VERSION ""

NS_ :

BS_:

BU_: ECU

BO_ 464 WHEELS: 8 ECU
 SG_ MUX M : 0|8@1+ (1,0) [0|255] "" ECU
 SG_ LEFT_A m0 : 15|16@0+ (0.01,0) [0|655.35] "km/h" ECU
 SG_ LEFT_B m1 : 8|16@1- (0.01,0) [-327|327] "km/h" ECU

BO_ 2566853172 EXTMSG: 8 ECU
 SG_ BIG : 7|32@0+ (1,0) [0|4294967295] "" ECU
"""


def test_decode_summary_of_many_reasons_and_standard_vs_extended_ids(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A multiplexed message whose multiplexer takes 50 values the DBC does not list: cantools
    gives 50 different reasons; the summary keeps 3 lines and one for the rest (it printed 50).
    A frame is that of a DBC message only when standard/extended agree too (an extended 0x1D0
    was decoded as the standard WHEELS)."""
    dbc = tmp_path / "mux.dbc"
    dbc.write_text(MUX_DBC)
    lines = ["(1.000000) can0 1D0#0010270000000000",  # MUX 0: LEFT_A big-endian 0x1027
             "(1.001000) can0 1D0#0110270000000000",  # MUX 1: LEFT_B little-endian 0x2710
             "(1.002000) can0 000001D0#0010270000000000",  # extended 0x1D0: not WHEELS
             "(1.003000) can0 18FF1234#0000000500000000",  # extended EXTMSG, BIG = 5
             "(1.004000) can0 234#0000000500000000"]  # standard 0x234: not EXTMSG
    lines += [f"(2.{i:06d}) can0 1D0#{i + 2:02X}00000000000000" for i in range(50)]
    log = tmp_path / "mux.log"
    log.write_text("\n".join(lines) + "\n")
    assert main(["can", "decode", str(log), "--dbc", str(dbc), "--json"]) == 0
    cap = capsys.readouterr()
    rows = [json.loads(line) for line in cap.out.splitlines()]
    assert [(r["name"], r["signals"]) for r in rows] == [
        ("WHEELS", {"MUX": 0, "LEFT_A": 41.35}), ("WHEELS", {"MUX": 1, "LEFT_B": 100.0}),
        ("EXTMSG", {"BIG": 5})]
    err = cap.err.strip().splitlines()
    assert "55 frames, 3 decoded, 0 filtered out, 2 not in the DBC (2 ids), 50 undecodable" \
        in err[0]
    assert len(err) == 5, err
    assert err[1].startswith("hil can decode: 0x1D0: 1 frame undecodable (DecodeError: ")
    assert err[4] == "hil can decode: 0x1D0: 47 frames more undecodable for 47 other reasons"


def test_convert_counts_frames_the_output_format_cannot_hold(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """python-can's TRC writer warns and writes nothing for CAN FD, error and remote frames:
    'written' counts what is in the output and the rest is one warning line (before, all were
    'written' and the writer's warnings were reported as lines the reader skipped)."""
    log = tmp_path / "mixed.log"
    log.write_text("(1.000000) can0 1D0#0102030405060708\n"
                   "(1.001000) can0 123##10011223344556677\n"  # CAN FD, 8 bytes
                   "(1.002000) can0 20000080#0000000000000000\n"  # error frame
                   "(1.003000) can0 1D0#R\n"  # remote frame
                   "(1.004000) can0 18FF1234#00\n")  # extended, 1 byte
    out = tmp_path / "mixed.trc"
    assert main(["can", "convert", str(log), str(out)]) == 0
    cap = capsys.readouterr()
    assert "5 frames read, 2 written\n" in cap.out and "skipped" not in cap.out
    assert cap.err.strip() == (
        "hil can convert: warning: 3 frames not written, the output format cannot hold them: "
        "1 (TRCWriter: Logging CAN FD is not implemented), 1 (TRCWriter: Logging error frames "
        "is not implemented), 1 (TRCWriter: Logging remote frames is not implemented)")
    back = list(can.LogReader(out))
    assert [(m.arbitration_id, bytes(m.data)) for m in back] == [
        (0x1D0, bytes(range(1, 9))), (0x18FF1234, b"\x00")]
    assert main(["can", "convert", str(log), str(tmp_path / "mixed.asc")]) == 0
    cap = capsys.readouterr()
    assert "5 frames read, 5 written\n" in cap.out and cap.err == ""


# -- .asc times: absolute, from the header's date in a named zone -------------------------
_WALLS = st.datetimes(min_value=datetime(1980, 1, 1), max_value=datetime(2100, 12, 31))


@settings(max_examples=300, deadline=None)
@given(wall=_WALLS, twelve=st.booleans())
def test_asc_dates_read_back_as_written(wall: datetime, twelve: bool) -> None:
    """The header dates python-can's writer makes (24 h, ms) and Vector's 12 h am/pm form,
    weekday removed as python-can's reader does, give the wall time back in UTC."""
    wall = wall.replace(microsecond=wall.microsecond // 1000 * 1000)
    ms = f"{wall.microsecond // 1000:03d}"
    text = (wall.strftime(f"%b %d %I:%M:%S.{ms} %p %Y") if twelve
            else wall.strftime(f"%b %d %H:%M:%S.{ms} %Y"))
    assert asc_datetime(text) == wall.replace(tzinfo=UTC).timestamp()


def test_asc_dates_in_other_forms() -> None:
    utc = datetime(2026, 12, 15, 22, 40, tzinfo=UTC).timestamp()
    assert asc_datetime("Dez 15 10:40:00 pm 2026") == utc  # German month, no fraction
    assert asc_datetime("Dec 15 22:40:00 2026", "Europe/Berlin") == utc - 3600
    assert asc_datetime("Jul 1 12:00:00 2026", "Europe/Berlin") == datetime(
        2026, 7, 1, 10, tzinfo=UTC).timestamp()  # summer time: UTC + 2
    for bad in ("", "Foo 15 10:40:00 2026", "Dec 32 10:40:00 2026", "Dec 15 13:00:00 pm 2026",
                "Dec 15 10:40 2026", "Dec 15 10:40:00 xm 2026"):
        assert asc_datetime(bad) is None, bad


def test_convert_asc_times_from_the_header_in_its_zone(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """python-can's ASC writer, run in Tokyo's zone, writes wall times of that zone; converted
    with ``--tz Asia/Tokyo`` the frames keep their times exactly; the default (UTC) is 9 h
    off, as the note says; python-can's own reader gave 1970 (times from 0 s)."""
    import os
    import subprocess
    import sys

    t0 = 1797331200.25
    asc = tmp_path / "tokyo.asc"
    code = ("import can, sys; w = can.ASCWriter(sys.argv[1]); "
            f"[w.on_message_received(can.Message(timestamp={t0} + k * 0.5, "
            "arbitration_id=0x100 + k, data=bytes([k]))) for k in range(3)]; w.stop()")
    subprocess.run([sys.executable, "-c", code, str(asc)], check=True,
                   env={**os.environ, "TZ": "Asia/Tokyo"})
    assert [m.timestamp for m in can.ASCReader(str(asc))][0] < 1e6  # python-can: from 0 s
    out = tmp_path / "tokyo.log"
    assert main(["can", "convert", str(asc), str(out), "--tz", "Asia/Tokyo"]) == 0
    assert "read as Asia/Tokyo" in capsys.readouterr().out
    got = [m.timestamp for m in can.LogReader(str(out))]
    assert got == pytest.approx([t0, t0 + 0.5, t0 + 1.0], abs=1e-6)
    out_utc = tmp_path / "utc.log"
    assert main(["can", "convert", str(asc), str(out_utc)]) == 0
    assert "read as UTC" in capsys.readouterr().out
    utc = [m.timestamp for m in can.LogReader(str(out_utc))]
    assert utc == pytest.approx([t + 9 * 3600 for t in got], abs=1e-6)


def test_convert_asc_without_a_readable_date_and_a_bad_zone(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    asc = tmp_path / "nodate.asc"
    asc.write_text("base hex  timestamps absolute\ninternal events logged\n"
                   " 1.500000 1  123  Rx   d 1 07\n")
    out = tmp_path / "nodate.log"
    assert main(["can", "convert", str(asc), str(out)]) == 0
    assert "no date in its header: times from 0 s" in capsys.readouterr().out
    assert [m.timestamp for m in can.LogReader(str(out))] == [1.5]
    bad = tmp_path / "baddate.asc"
    bad.write_text("date Tue Smarch 40 99:00:00 2026\nbase hex  timestamps absolute\n"
                   "internal events logged\n 1.500000 1  123  Rx   d 1 07\n")
    assert main(["can", "convert", str(bad), str(tmp_path / "b.log")]) == 0
    assert "is not readable: times from 0 s" in capsys.readouterr().out
    assert main(["can", "convert", str(asc), str(tmp_path / "z.log"), "--tz", "Mars/Base"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--tz Mars/Base: not a time zone" in err[0]
    assert not (tmp_path / "z.log").exists()
