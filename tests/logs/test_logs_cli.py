"""``hil log``: output on good files; every bad input gives one line on stderr, exit 2, no
traceback, and leaves the input byte-identical."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from mcap.reader import make_reader

from hil.cli import main
from logs import Recorder
from logs.errors import LogError
from logs.schemas import CanFrame, PtzState

T0 = 1_700_000_000_000_000_000


def _sha(path: Path) -> str | None:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None


@pytest.fixture
def good(tmp_path: Path) -> Path:
    path = tmp_path / "good.mcap"
    with Recorder(path, chunk_size=400) as rec:
        for i in range(50):
            rec.write("/can/rx", CanFrame(0x1D0, bytes([i]) * 8, dlc=8), log_time_ns=T0 + i * 10**7)
            if i % 10 == 0:
                rec.write("/ptz/state", PtzState(T0 + i, 0.5), log_time_ns=T0 + i * 10**7 + 1)
    return path


def _make_bad(kind: str, tmp_path: Path, good: Path) -> Path:
    data = good.read_bytes()
    p = tmp_path / f"{kind}.mcap"
    if kind == "not_mcap":
        p.write_text("timestamp,value\n1,2\n")
    elif kind == "empty":
        p.write_bytes(b"")
    elif kind == "cut_mid_record":
        p.write_bytes(data[: len(data) // 2 + 3])
    elif kind == "length_beyond_file":
        p.write_bytes(data[:8] + b"\x01" + (2**40).to_bytes(8, "little") + b"\x00" * 30)
    elif kind == "directory":
        p.mkdir()
    elif kind == "missing":
        pass
    return p


BAD = ["not_mcap", "empty", "cut_mid_record", "length_beyond_file", "directory", "missing"]
COMMANDS: dict[str, Callable[[Path, Path], list[str]]] = {
    "info": lambda f, _t: ["log", "info", str(f)],
    "cat": lambda f, _t: ["log", "cat", str(f)],
    "recover": lambda f, t: ["log", "recover", str(f), "-o", str(t / "out.mcap")],
}


# a cut file or a bad length is what recover is for (test_recover_*), not bad input to it
CASES = [(c, k) for c in sorted(COMMANDS) for k in BAD
         if not (c == "recover" and k in ("cut_mid_record", "length_beyond_file"))]


@pytest.mark.parametrize(("command", "kind"), CASES)
def test_bad_input_one_line_exit_2_file_untouched(
    tmp_path: Path, good: Path, kind: str, command: str, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _make_bad(kind, tmp_path, good)
    before = _sha(path)
    rc = main(COMMANDS[command](path, tmp_path))
    err = capsys.readouterr().err
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("hil: error: ") and str(path) in lines[0]
    assert "Traceback" not in err
    assert _sha(path) == before
    assert not (tmp_path / "out.mcap").exists()


@pytest.mark.parametrize("kind", ["cut_mid_record", "length_beyond_file", "empty", "not_mcap"])
def test_debug_raises_typed_error(tmp_path: Path, good: Path, kind: str) -> None:
    path = _make_bad(kind, tmp_path, good)
    with pytest.raises(LogError):
        main(["--debug", "log", "info", str(path)])


def test_entry_point_subprocess_no_traceback(tmp_path: Path, good: Path) -> None:
    path = _make_bad("cut_mid_record", tmp_path, good)
    proc = subprocess.run([sys.executable, "-m", "hil.cli", "log", "cat", str(path)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "truncated" in proc.stderr
    assert len(proc.stdout.splitlines()) > 0  # the complete messages before the cut


def test_info_reports_topics_and_status(good: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["log", "info", str(good)]) == 0
    out = capsys.readouterr().out
    assert "status:      complete" in out
    assert f"start:       {T0} ns" in out
    assert f"end:         {T0 + 49 * 10**7} ns" in out
    assert "duration:    0.490000 s" in out
    assert "messages:    55" in out and "compression: zstd" in out
    assert any(line.split()[:3] == ["/can/rx", "50", "hil.CanFrame"] for line in out.splitlines())
    assert any(line.split()[:3] == ["/ptz/state", "5", "hil.PtzState"]
               for line in out.splitlines())


def test_info_on_truncated_file(tmp_path: Path, good: Path,
                                capsys: pytest.CaptureFixture[str]) -> None:
    path = _make_bad("cut_mid_record", tmp_path, good)
    assert main(["log", "info", str(path)]) == 2
    captured = capsys.readouterr()
    assert "status:      truncated; stopped at byte" in captured.out
    assert "truncated" in captured.err and len(captured.err.splitlines()) == 1


def test_cat_json_lines_with_filters(good: Path, capsys: pytest.CaptureFixture[str]) -> None:
    start, end = T0 + 10**7, T0 + 3 * 10**7
    assert main(["log", "cat", str(good), "--topics", "/can/rx", "--start", str(start),
                 "--end", str(end)]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [r["log_time_ns"] for r in rows] == [T0 + 10**7, T0 + 2 * 10**7]
    assert rows[0]["message"]["data"] == "01" * 8 and rows[0]["schema"] == "hil.CanFrame"
    # seconds with an 's' suffix select the same window
    assert main(["log", "cat", str(good), "--topics", "/can/rx", "--start", "1700000000.01s",
                 "--end", "1700000000.03s"]) == 0
    rows_s = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert rows_s == rows


def test_cat_rejects_bad_time(good: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["log", "cat", str(good), "--start", "yesterday"])
    assert exc.value.code == 2
    assert "not a time" in capsys.readouterr().err


def test_recover_truncated(tmp_path: Path, good: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _make_bad("cut_mid_record", tmp_path, good)
    before = _sha(path)
    out = tmp_path / "fixed.mcap"
    assert main(["log", "recover", str(path), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "truncated" in text and "dropped the" in text
    with out.open("rb") as f:
        n = sum(1 for _ in make_reader(f).iter_messages())
    assert f"wrote {out}: {n} messages" in text and n > 0
    assert _sha(path) == before
    # OUT exists now: refused without --force, accepted with it
    assert main(["log", "recover", str(path), "-o", str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["log", "recover", str(path), "-o", str(out), "--force"]) == 0


def test_recover_bad_length_reports_it(tmp_path: Path, good: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    path = _make_bad("length_beyond_file", tmp_path, good)
    out = tmp_path / "fixed.mcap"
    assert main(["log", "recover", str(path), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "larger than the file" in text and "0 messages" in text
    with out.open("rb") as f:
        assert list(make_reader(f).iter_messages()) == []


def test_recover_on_a_full_disk_leaves_no_file(tmp_path: Path, good: Path,
                                               monkeypatch: pytest.MonkeyPatch,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    """ENOSPC while the recovered copy is written, again when the writer closes: one line,
    exit 2, no output and no hidden temporary file (the close's second error skipped the
    clean-up: .OUT.recovering-<pid> stayed behind)."""
    import errno

    from logs.mcap_writer import McapFileWriter

    def full(self: McapFileWriter, *args: object, **kw: object) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(McapFileWriter, "add_message", full)
    monkeypatch.setattr(McapFileWriter, "close", full)
    out = tmp_path / "out.mcap"
    assert main(["log", "recover", str(good), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "No space left on device" in err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["good.mcap"]


def test_recover_refuses_output_equal_input(tmp_path: Path, good: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    before = _sha(good)
    alias = tmp_path / "alias.mcap"
    alias.symlink_to(good)
    for target in (good, tmp_path / "." / "good.mcap", alias):
        assert main(["log", "recover", str(good), "-o", str(target), "--force"]) == 2
        assert "output is the input" in capsys.readouterr().err
    assert _sha(good) == before
