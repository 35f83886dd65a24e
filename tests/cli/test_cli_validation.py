"""Bad arguments and bad files: checked before any work, one line on stderr, exit 2 (issue 7,
items 6-11), DBC loading and undecodable reasons (19), pipe safety (21)."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from hil.cli import main
from logs import Recorder
from logs.schemas import CanFrame, PtzState

HIL = [sys.executable, "-m", "hil.cli"]
HONDA = "can/civic_19_type_r_turnonanddrive.log"
DBC = "can/honda_wheel_speeds_subset.dbc"
T0 = 1_700_000_000_000_000_000


@pytest.fixture
def mcap_file(tmp_path: Path) -> Path:
    path = tmp_path / "in.mcap"
    with Recorder(path) as rec:
        for i in range(20):
            rec.write("/can/rx", CanFrame(0x1D0, bytes([i]) * 8, dlc=8),
                      log_time_ns=T0 + i * 10**7)
        rec.write("/ptz/state", PtzState(T0, 0.5), log_time_ns=T0 + 1)
    return path


def _one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("hil: error: "), err
    assert "Traceback" not in err and "internal error" not in err
    return lines[0]


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse usage errors
        rc = int(exc.code or 0)
    return rc, capsys.readouterr().err


# -- 6, 7, 8: exit 2 with one line, for values that make no sense -------------------------
BAD_ARGS = [
    (["eval", "run", "--run", "-1", "-o", "{tmp}/a.mcap"], "--run: must be >= 0"),
    (["eval", "run", "--seed", "-1", "-o", "{tmp}/a.mcap"], "--seed: must be >= 0"),
    (["eval", "run", "--waypoints", "0", "-o", "{tmp}/a.mcap"], "--waypoints: must be >= 1"),
    (["eval", "run", "--waypoints", "-1", "-o", "{tmp}/a.mcap"], "--waypoints: must be >= 1"),
    (["demo", "--duration", "-1", "-o", "{tmp}/d"], "--duration: must be > 0"),
    (["demo", "--duration", "nan", "-o", "{tmp}/d"], "--duration: must be a finite number"),
    (["demo", "--seed", "-1", "-o", "{tmp}/d"], "--seed: must be >= 0"),
    (["record", "--duration", "nan", "-o", "{tmp}/r.mcap"], "--duration: must be a finite"),
    (["record", "--duration", "inf", "-o", "{tmp}/r.mcap"], "--duration: must be a finite"),
    (["record", "--duration", "-2", "-o", "{tmp}/r.mcap"], "--duration: must be > 0"),
    (["eval", "paper", "--route-waypoints", "0", "-o", "{tmp}/e"], "must be >= 1"),
    (["eval", "paper", "--route-waypoints", "-1", "-o", "{tmp}/e"], "must be >= 1"),
    (["eval", "paper", "--density", "inf", "-o", "{tmp}/e"], "--density: must be a finite"),
    (["eval", "paper", "--scheduler", "garbage", "-o", "{tmp}/e"], "not a scheduler address"),
    (["log", "cat", "{mcap}", "--start", "-1"], "before the Unix epoch"),
    (["log", "cat", "{mcap}", "--start", "1700000000.5s", "--end", "1700000000.1s"],
     "is not after --start"),
    (["log", "cat", "{mcap}", "--start", "1800000000s"], "is after the last message"),
    (["log", "cat", "{mcap}", "--topics", "/can/rx", "/typo"],
     "no topic /typo in {mcap} (topics: /can/rx, /ptz/state)"),
    (["can", "decode", "{data}/" + HONDA, "--dbc", "{data}/" + DBC, "--limit", "-1"],
     "--limit: must be >= 0"),
    (["replay", "{mcap}", "--fov-deg", "720", "-o", "{tmp}/o.mcap"], "--fov-deg: must be <= 360"),
    (["replay", "{mcap}", "--fov-deg", "0", "-o", "{tmp}/o.mcap"], "--fov-deg: must be > 0"),
]


@pytest.mark.parametrize(("argv", "needle"), BAD_ARGS)
def test_nonsense_is_one_line_exit_2(argv: list[str], needle: str, tmp_path: Path,
                                     mcap_file: Path, shared_data: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    fmt = {"tmp": tmp_path, "mcap": mcap_file, "data": shared_data}
    t0 = time.monotonic()
    rc, err = _run([a.format(**fmt) for a in argv], capsys)
    assert rc == 2
    assert needle.format(**fmt) in _one_error_line(err)
    assert time.monotonic() - t0 < 10  # refused before any work
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.mcap"]  # nothing written


def _blf(kind: str, path: Path) -> Path:
    if kind == "empty":
        path.write_bytes(b"")
    elif kind == "text":
        path.write_text("this is text, not BLF\n" * 20)
    elif kind == "random":
        path.write_bytes(bytes((i * 37 + 11) % 256 for i in range(500)))
    elif kind == "short":
        path.write_bytes(b"LOGG" + b"\x00" * 20)
    return path


@pytest.mark.parametrize("kind", ["empty", "text", "random", "short"])
@pytest.mark.parametrize("command", ["decode", "convert"])
def test_bad_blf_is_a_user_error(kind: str, command: str, tmp_path: Path, shared_data: Path,
                                 capsys: pytest.CaptureFixture[str]) -> None:
    src = _blf(kind, tmp_path / "x.blf")
    if command == "decode":
        argv = ["can", "decode", str(src), "--dbc", str(shared_data / DBC)]
    else:
        argv = ["can", "convert", str(src), str(tmp_path / "out.mcap")]
    rc, err = _run(argv, capsys)
    assert rc == 2
    line = _one_error_line(err)
    assert "x.blf: cannot read as .blf" in line or "x.blf: empty file, not a .blf log" in line
    assert not (tmp_path / "out.mcap").exists()


@pytest.mark.parametrize("suffix", [".asc", ".trc", ".csv", ".log"])
def test_text_file_read_as_a_can_log_is_refused(suffix: str, tmp_path: Path,
                                                shared_data: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    src = tmp_path / f"notes{suffix}"
    src.write_text("Shopping list\nmilk and eggs\n\nnothing here is a CAN frame\n")
    rc, err = _run(["can", "decode", str(src), "--dbc", str(shared_data / DBC)], capsys)
    assert rc == 2
    line = _one_error_line(err)  # python-can's own warnings are not printed
    assert f"notes{suffix}" in line and "WARNING" not in err


def test_empty_blf_written_by_python_can_is_an_empty_log(tmp_path: Path, shared_data: Path,
                                                         capsys: pytest.CaptureFixture[str]
                                                         ) -> None:
    import can

    src = tmp_path / "empty.blf"
    with can.Logger(src):
        pass
    rc, err = _run(["can", "decode", str(src), "--dbc", str(shared_data / DBC)], capsys)
    assert rc == 0
    assert "warning" in err and "no CAN frames" in err and "0 frames" in err


@pytest.mark.parametrize("data", [b"", b"\x00" * 64])
def test_bad_mcap_path_is_not_repeated(data: bytes, tmp_path: Path, shared_data: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    src = tmp_path / "x.mcap"
    src.write_bytes(data)
    rc, err = _run(["can", "decode", str(src), "--dbc", str(shared_data / DBC)], capsys)
    assert rc == 2
    line = _one_error_line(err)
    assert line.count("x.mcap") == 1, line


# -- 6: a scheduler that answers garbage, or nothing ---------------------------------------
@pytest.fixture
def garbage_server() -> Iterator[str]:
    """A local TCP server that answers every connection with bytes no scheduler sends."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    srv.settimeout(0.2)
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set():
            try:
                conn, _ = srv.accept()
            except OSError:
                continue
            with conn:
                try:
                    conn.sendall(b"\x00\x01\x02\x03" * 8 + b"garbage" * 10)
                    time.sleep(0.2)
                except OSError:
                    pass

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    yield f"tcp://127.0.0.1:{srv.getsockname()[1]}"
    stop.set()
    t.join(5)
    srv.close()


def test_scheduler_answering_garbage_is_one_line(garbage_server: str, tmp_path: Path) -> None:
    t0 = time.monotonic()
    proc = subprocess.run([*HIL, "eval", "paper", "--scheduler", garbage_server, "-o",
                           str(tmp_path / "e")], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    line = _one_error_line(proc.stderr)
    assert "does not speak the Dask protocol" in line and garbage_server in line
    assert time.monotonic() - t0 < 60
    assert not (tmp_path / "e").exists()


def test_scheduler_not_listening_times_out_in_one_line(tmp_path: Path) -> None:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now
    t0 = time.monotonic()
    proc = subprocess.run([*HIL, "eval", "paper", "--scheduler", f"tcp://127.0.0.1:{port}",
                           "--connect-timeout-s", "1", "-o", str(tmp_path / "e")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "cannot connect" in _one_error_line(proc.stderr)
    assert time.monotonic() - t0 < 30


# -- 11: --debug and -v anywhere ----------------------------------------------------------
def test_debug_and_verbose_anywhere(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = str(tmp_path / "x.mcap")
    rc, err = _run(["log", "info", missing, "-v"], capsys)
    assert rc == 2 and "usage" not in err and "x.mcap" in _one_error_line(err)
    from logs.errors import LogError

    with pytest.raises(LogError):
        main(["log", "info", missing, "--debug"])
    with pytest.raises(LogError):
        main(["log", "--debug", "info", missing])


def test_usage_errors_are_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    rc, err = _run(["log", "info"], capsys)
    assert rc == 2 and "(see: hil log info --help)" in _one_error_line(err)
    rc, err = _run(["nosuchcommand"], capsys)
    assert rc == 2 and "invalid choice" in _one_error_line(err)


# -- 19: DBCs are loaded as the drivers load them; reasons per id --------------------------
OVERLAPPING_DBC = """VERSION ""

BO_ 464 WHEEL: 8 XXX
 SG_ A : 0|16@1+ (1,0) [0|65535] "" XXX
 SG_ B : 8|16@1+ (1,0) [0|65535] "" XXX
"""


def test_dbc_with_overlapping_signals_decodes_with_a_note(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Overlapping signals (alternative readings of the same bits, as 10 of opendbc's 58
    production DBCs have) were refused; the DBC now loads without cantools' strict checks,
    says so in a note, and both signals decode from the same bytes."""
    dbc = tmp_path / "overlap.dbc"
    dbc.write_text(OVERLAPPING_DBC)
    log = tmp_path / "x.log"
    log.write_text("(1.000000) can0 1D0#0102030405060708\n")
    assert main(["can", "decode", str(log), "--dbc", str(dbc), "--json"]) == 0
    out, err = capsys.readouterr()
    note = [ln for ln in err.splitlines() if ln.startswith("hil can decode: note:")]
    assert len(note) == 1 and f"{dbc}: loaded without cantools' strict checks" in note[0]
    assert "are overlapping in message WHEEL" in note[0]
    assert json.loads(out)["signals"] == {"A": 0x0201, "B": 0x0302}  # both from bytes 0-2
    assert "1 decoded" in err and "0 undecodable" in err


def test_dbc_syntax_error_is_refused_with_the_reason(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    dbc = tmp_path / "syntax.dbc"
    dbc.write_text('VERSION ""\n\nBO_ 464 2WHEEL: 8 XXX\n SG_ A : 0|16@1+ (1,0) [0|1] "" X\n')
    log = tmp_path / "x.log"
    log.write_text("(1.000000) can0 1D0#0102030405060708\n")
    rc, err = _run(["can", "decode", str(log), "--dbc", str(dbc)], capsys)
    assert rc == 2
    line = _one_error_line(err)
    assert "syntax.dbc: cannot load DBC" in line and "Invalid syntax" in line


def test_undecodable_frames_are_counted_per_id_with_the_reason(
        tmp_path: Path, shared_data: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "x.log"
    log.write_text("".join(f"(1.{i:06d}) can0 1D0#00\n" for i in range(1032))
                   + "(2.000000) can0 1D0#0000000000000000\n")
    rc, err = _run(["can", "decode", str(log), "--dbc", str(shared_data / DBC)], capsys)
    assert rc == 0
    assert ("hil can decode: 0x1D0: 1032 frames undecodable "
            "(DecodeError: Wrong data size: 1 instead of 8 bytes)") in err.splitlines()


# -- 21: stdout closed early ---------------------------------------------------------------
@pytest.mark.parametrize("command", ["decode", "cat"])
def test_closed_stdout_ends_quietly(command: str, tmp_path: Path, shared_data: Path) -> None:
    if command == "decode":
        argv = ["can", "decode", str(shared_data / HONDA), "--dbc", str(shared_data / DBC)]
    else:
        mcap = tmp_path / "civic.mcap"
        assert main(["can", "convert", str(shared_data / HONDA), str(mcap)]) == 0
        argv = ["log", "cat", str(mcap)]
    script = (" ".join([*HIL, *argv]) + " 2>err.txt; echo $? > rc.txt")
    proc = subprocess.run(["sh", "-c", f"({script}) | head -n 2 > /dev/null"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0
    assert (tmp_path / "rc.txt").read_text().strip() == "0"
    assert (tmp_path / "err.txt").read_text() == ""
