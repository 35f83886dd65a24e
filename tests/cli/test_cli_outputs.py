"""The output rule of every command (hil.outputs), signals (hil.signals) and the simulators'
runtime directories: inputs never destroyed, outputs never replaced without --force, never
half written under the final name; SIGTERM/SIGHUP close logs; SIGKILL leaves nothing stale."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hil.cli import main
from hil.outputs import OutputError, StagedFiles, atomic_output, check_output, same_file
from hil_base.owner import pid_namespace, start_time
from logs import Recorder, read_messages
from logs.schemas import CanFrame

HONDA = "can/civic_19_type_r_turnonanddrive.log"
HIL = [sys.executable, "-m", "hil.cli"]
T0 = 1_700_000_000_000_000_000


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _leftovers(directory: Path) -> list[str]:
    """Temporary files of the output rule left in ``directory``."""
    return sorted(p.name for p in directory.iterdir()
                  if p.name.startswith(".") and (".tmp" in p.name or "staging" in p.name))


@pytest.fixture
def small_log(shared_data: Path, tmp_path: Path) -> Path:
    """The first 2000 lines of the Civic trace (86,320 bytes)."""
    lines = (shared_data / HONDA).read_text().splitlines(keepends=True)[:2000]
    path = tmp_path / "x.log"
    path.write_text("".join(lines))
    return path


@pytest.fixture
def mcap_file(tmp_path: Path) -> Path:
    path = tmp_path / "in.mcap"
    with Recorder(path) as rec:
        for i in range(20):
            rec.write("/can/rx", CanFrame(0x1D0, bytes([i]) * 8, dlc=8),
                      log_time_ns=T0 + i * 10**7)
    return path


# -- 1: an output that is the input (same file, not same path) ------------------------------
@pytest.mark.parametrize("alias", ["hardlink", "symlink"])
def test_convert_refuses_an_alias_of_its_input(small_log: Path, alias: str,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    other = small_log.with_name("y.log")
    if alias == "hardlink":
        os.link(small_log, other)
    else:
        other.symlink_to(small_log)
    before = _sha(small_log)
    for force in ([], ["--force"]):
        assert main(["can", "convert", str(small_log), str(other), *force]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "is the input file" in err[0], err
    assert small_log.stat().st_size == 86_320 and _sha(small_log) == before


def test_recover_refuses_a_hard_link_of_its_input(mcap_file: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    link = mcap_file.with_name("link.mcap")
    os.link(mcap_file, link)
    before = _sha(mcap_file)
    assert main(["log", "recover", str(mcap_file), "-o", str(link), "--force"]) == 2
    assert "is the input file" in capsys.readouterr().err
    assert _sha(mcap_file) == before


def test_same_file_is_by_inode(tmp_path: Path) -> None:
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    a.write_text("x")
    os.link(a, b)
    c.write_text("x")
    assert same_file(a, b) and same_file(a, tmp_path / "." / "a")
    assert not same_file(a, c) and not same_file(a, tmp_path / "missing")


# -- 2: refuse existing unless --force; temporary file + rename ----------------------------
def test_convert_refuses_existing_output(small_log: Path, tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "existing.csv"
    out.write_text("keep me\n")
    assert main(["can", "convert", str(small_log), str(out)]) == 2
    assert "exists (use --force" in capsys.readouterr().err
    assert out.read_text() == "keep me\n"
    assert main(["can", "convert", str(small_log), str(out), "--force"]) == 0
    assert out.read_text().startswith("timestamp,") and len(out.read_text().splitlines()) == 2001
    assert _leftovers(tmp_path) == []


def test_failed_convert_leaves_no_output(tmp_path: Path, small_log: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.log"
    bad.write_text(small_log.read_text() + "(xyz) can0 12#zz\n")  # 2000 good lines, then junk
    out = tmp_path / "out.mcap"
    assert main(["can", "convert", str(bad), str(out)]) == 2
    assert "cannot read as .log" in capsys.readouterr().err
    assert not out.exists() and _leftovers(tmp_path) == []
    old = tmp_path / "old.mcap"
    old.write_bytes(b"old")
    assert main(["can", "convert", str(bad), str(old), "--force"]) == 2
    assert old.read_bytes() == b"old" and _leftovers(tmp_path) == []


def test_empty_can_log_warns_and_writes_nothing(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    empty = tmp_path / "empty.log"
    empty.write_text("")
    header_only = tmp_path / "header.csv"
    header_only.write_text("timestamp,arbitration_id,extended,remote,error,dlc,data\n")
    for src in (empty, header_only):
        out = tmp_path / "out.mcap"
        assert main(["can", "convert", str(src), str(out)]) == 0
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "warning" in err[0] and "no CAN frames" in err[0], err
        assert not out.exists() and _leftovers(tmp_path) == []


def test_simulate_refuses_existing_mcap_and_layout(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "existing.mcap"
    out.write_bytes(b"keep")
    t0 = time.monotonic()
    assert main(["eval", "run", "--waypoints", "1", "-o", str(out)]) == 2
    assert "existing.mcap: exists" in capsys.readouterr().err
    out.unlink()
    layout = tmp_path / "slam_demo.foxglove-layout.json"
    layout.write_text("{}")
    assert main(["eval", "run", "--waypoints", "1", "-o", str(out)]) == 2
    assert "slam_demo.foxglove-layout.json: exists" in capsys.readouterr().err
    assert time.monotonic() - t0 < 10  # refused before the run, not after it
    assert not out.exists() and layout.read_text() == "{}"


def test_failed_simulate_leaves_neither_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    from slam.errors import SlamError

    def boom(*args: object, **kwargs: object) -> None:
        raise SlamError("the run failed half way")

    monkeypatch.setattr("hil.eval_run.run_method", boom)
    out = tmp_path / "run.mcap"
    assert main(["eval", "run", "--waypoints", "1", "-o", str(out)]) == 2
    assert "the run failed half way" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_record_refuses_existing_output_and_leftover_part(tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]
                                                          ) -> None:
    out = tmp_path / "existing.mcap"
    out.write_bytes(b"keep")
    assert main(["record", "-o", str(out), "--duration", "0.2"]) == 2
    assert "existing.mcap: exists (use --force" in capsys.readouterr().err
    assert out.read_bytes() == b"keep"
    out.unlink()
    part = tmp_path / "existing.mcap.part"
    part.write_bytes(b"killed recording")
    assert main(["record", "-o", str(out), "--duration", "0.2"]) == 2
    assert "existing.mcap.part: exists" in capsys.readouterr().err
    assert part.read_bytes() == b"killed recording" and not out.exists()


def test_eval_paper_checks_outputs_before_running(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    a_file = tmp_path / "EXISTING_FILE"
    a_file.write_text("x")
    t0 = time.monotonic()
    assert main(["eval", "paper", "--runs", "1", "--workers", "0", "-o", str(a_file)]) == 2
    assert "not a directory" in capsys.readouterr().err
    out = tmp_path / "paper"
    out.mkdir()
    (out / "report.md").write_text("my notes")
    assert main(["eval", "paper", "--runs", "1", "--workers", "0", "-o", str(out)]) == 2
    assert "report.md: exists (use --force" in capsys.readouterr().err
    assert time.monotonic() - t0 < 10  # no experiment ran
    assert (out / "report.md").read_text() == "my notes"


def test_eval_paper_force_replaces_and_leaves_no_staging(tmp_path: Path) -> None:
    out = tmp_path / "paper"
    out.mkdir()
    (out / "report.md").write_text("old")
    args = ["eval", "paper", "--runs", "1", "--route-waypoints", "1", "--methods", "known",
            "--noise", "low", "--workers", "0", "-o", str(out), "--force"]
    assert main(args) == 0
    assert (out / "report.md").read_text().startswith("#")
    assert sorted(p.name for p in out.iterdir()) == [
        "map_fej.png", "map_lm.csv", "map_standard.png", "nees_fej_low.png", "nees_filters.png",
        "nees_standard_low.png", "nis_fej_low.png", "nis_standard_low.png", "report.md",
        "results.json"]


def test_demo_checks_everything_before_recording(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "demo"
    (out / "report").mkdir(parents=True)
    (out / "report" / "results.json").write_text("{}")
    t0 = time.monotonic()
    assert main(["demo", "-o", str(out)]) == 2
    assert "results.json: exists (use --force" in capsys.readouterr().err
    for seed in ("x", "-1"):
        with pytest.raises(SystemExit) as exc:
            main(["demo", "--seed", seed, "-o", str(tmp_path / "other")])
        assert exc.value.code == 2
    assert time.monotonic() - t0 < 5  # nothing simulated
    assert sorted(p.name for p in out.iterdir()) == ["report"]
    assert not (tmp_path / "other").exists()


def test_atomic_output_unit(tmp_path: Path) -> None:
    out = tmp_path / "sub" / "x.log.gz"
    with atomic_output(out, force=False) as tmp:
        assert tmp.parent == out.parent and "".join(tmp.suffixes[-2:]) == ".log.gz"
        tmp.write_text("a")
    assert out.read_text() == "a"
    with pytest.raises(RuntimeError), atomic_output(out, force=True) as tmp:
        tmp.write_text("half")
        raise RuntimeError("stopped")
    assert out.read_text() == "a" and sorted(p.name for p in out.parent.iterdir()) == [
        "x.log.gz"]
    with pytest.raises(OutputError, match="appeared while"), \
            atomic_output(tmp_path / "race", force=False) as tmp:
        tmp.write_text("new")
        (tmp_path / "race").write_text("someone else's")
    assert (tmp_path / "race").read_text() == "someone else's"
    with pytest.raises(OutputError, match="is a directory"):
        check_output(tmp_path, force=True)
    fresh = tmp_path / "a" / "b" / "c.txt"
    with pytest.raises(KeyboardInterrupt), StagedFiles(force=False) as staged:
        staged.add(fresh).write_text("x")
        raise KeyboardInterrupt
    assert not (tmp_path / "a").exists()  # directories it made are removed again


# -- 3: SIGTERM / SIGHUP during a recording ------------------------------------------------
def _start_record(out: Path, *extra: str, nohup: bool = False) -> subprocess.Popen[str]:
    def ignore_hup() -> None:
        signal.signal(signal.SIGHUP, signal.SIG_IGN)

    # the simulators' pty directory of a killed recording stays in this test's directory
    env = {**os.environ, "HIL_RUNTIME_DIR": str(out.parent / "runtime")}
    proc = subprocess.Popen([*HIL, "record", "-o", str(out), "--duration", "60", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=ignore_hup if nohup else None, env=env)
    assert proc.stderr is not None
    deadline = time.monotonic() + 60
    for line in proc.stderr:
        if ("odometry" in line and " 0.0/" not in line) or time.monotonic() > deadline:
            break
    return proc


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGTERM, 143), (signal.SIGHUP, 129)])
def test_stop_signal_closes_the_recording(tmp_path: Path, sig: signal.Signals,
                                          code: int) -> None:
    out = tmp_path / "run.mcap"
    proc = _start_record(out)
    try:
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == code, stderr
    assert f"stopped by {sig.name}, log complete" in stdout
    info = subprocess.run([*HIL, "log", "info", str(out)], capture_output=True, text=True,
                          timeout=60)
    assert info.returncode == 0, info.stderr
    assert "status:      complete" in info.stdout
    assert not (tmp_path / "run.mcap.part").exists()
    stream = read_messages([out])
    topics = {r.topic for r in stream}
    assert stream.reports[0].has_footer and {"/can/rx", "/diagnostics"} <= topics


def test_sighup_stays_ignored_under_nohup(tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    proc = _start_record(out, nohup=True)
    try:
        proc.send_signal(signal.SIGHUP)
        time.sleep(1.0)
        assert proc.poll() is None  # still recording, as nohup promises
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 143, stderr
    assert "stopped by SIGTERM, log complete" in stdout and out.is_file()


def test_sigkill_leaves_a_part_file_that_recover_completes(tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    proc = _start_record(out)
    time.sleep(1.5)  # > the recorder's 1 s crash-loss bound: something is on disk
    proc.kill()
    proc.communicate(timeout=30)
    part = tmp_path / "run.mcap.part"
    assert not out.exists() and part.is_file()
    rec = subprocess.run([*HIL, "log", "recover", str(part), "-o", str(out)],
                         capture_output=True, text=True, timeout=60)
    assert rec.returncode == 0, rec.stderr
    assert sum(1 for r in read_messages([out]) if r.topic == "/can/rx") > 50


def test_sigterm_during_simulate_leaves_no_output(tmp_path: Path) -> None:
    out = tmp_path / "slam.mcap"
    proc = subprocess.Popen([*HIL, "eval", "run", "-o", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not any(tmp_path.iterdir()):
            time.sleep(0.05)  # the run has started writing its temporary file
        proc.send_signal(signal.SIGTERM)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 143, stderr
    assert stderr.strip() == "hil: stopped by SIGTERM"
    assert list(tmp_path.iterdir()) == []


# -- 4: SIGKILL must not leave simulator directories behind --------------------------------
RIG_CHILD = """
import sys, time
from hil_mocks.sim.rig import SimRig
rig = SimRig({}, start_ns=0, encoder_backend="sim:slcan", rangefinder=True)
print(rig.workdir, flush=True)
time.sleep(60)
"""


def test_killed_rig_directory_is_cleaned_on_the_next_start(tmp_path: Path) -> None:
    from hil_mocks.sim.rig import SimRig, runtime_dir

    env = {**os.environ, "HIL_RUNTIME_DIR": str(tmp_path / "run")}
    proc = subprocess.Popen([sys.executable, "-c", RIG_CHILD], stdout=subprocess.PIPE, text=True,
                            env=env)
    assert proc.stdout is not None
    workdir = Path(proc.stdout.readline().strip())
    proc.kill()
    proc.wait()
    assert workdir.parent == tmp_path / "run"
    links = sorted(p.name for p in workdir.iterdir())
    assert links == ["ttyCAN0", "ttyUS0"]
    assert not (workdir / "ttyCAN0").exists()  # dangling: the pty died with its owner
    os.environ["HIL_RUNTIME_DIR"] = env["HIL_RUNTIME_DIR"]
    try:
        assert runtime_dir() == tmp_path / "run"
        with SimRig({}, start_ns=0, encoder_backend="sim:virtual") as rig:
            assert not workdir.exists()
            assert [p.name for p in (tmp_path / "run").iterdir()] == [rig.workdir.name]
        assert list((tmp_path / "run").iterdir()) == []
    finally:
        del os.environ["HIL_RUNTIME_DIR"]
    assert oct((tmp_path / "run").stat().st_mode & 0o777) == "0o700"


def test_runtime_dir_of_another_mode_is_refused(tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    from hil_mocks.errors import SimConfigError
    from hil_mocks.sim.rig import runtime_dir

    shared = tmp_path / "shared"
    shared.mkdir(mode=0o777)
    shared.chmod(0o777)
    monkeypatch.setenv("HIL_RUNTIME_DIR", str(shared))
    with pytest.raises(SimConfigError, match="not a private directory"):
        runtime_dir()


def test_help_documents_force() -> None:
    for argv in (["record"], ["eval", "run"], ["demo"], ["eval", "paper"], ["can", "convert"],
                 ["log", "recover"]):
        proc = subprocess.run([*HIL, *argv, "--help"], capture_output=True, text=True,
                              timeout=60)
        assert proc.returncode == 0 and "--force" in proc.stdout, argv
        assert "replace" in proc.stdout.split("\n  --force", 1)[1][:200], argv


def test_clean_stale_keeps_live_and_foreign_directories(tmp_path: Path) -> None:
    from hil_mocks.sim import rig

    ns = pid_namespace()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    dead_pid = int(dead.stdout)  # exited: no process has this pid now (until reused)
    me = os.getpid()
    names = {
        "ours_dead": f"sim-{ns}-{dead_pid}-0-aa",
        "ours_alive": f"sim-{ns}-{me}-{start_time(me)}-bb",
        "ours_reused_pid": f"sim-{ns}-{me}-1-cc",  # same pid, another start time
        "foreign_ns": f"sim-{ns + 1}-{dead_pid}-0-dd",
        "not_a_rig": "notes",
    }
    for name in names.values():
        (tmp_path / name).mkdir()
        (tmp_path / name / "ttyCAN0").symlink_to("/dev/pts/nonexistent")
    assert rig.clean_stale(tmp_path) == 2
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == sorted([names["ours_alive"], names["foreign_ns"], names["not_a_rig"]])


class _FillingSession:
    """A live session whose writes fail as on a full disk from its third diagnostics on; it
    has written ``OUT.part`` (a real recorder's file) before."""

    def __init__(self, part: Path) -> None:
        self.part = part
        self.diagnostics = 0
        self.closed = False

    def __enter__(self) -> _FillingSession:
        self.rec = Recorder(self.part, mode="offline")
        self.rec.__enter__()
        self.rec.write("/can/rx", CanFrame(0x101, b"\x01", dlc=1),
                       log_time_ns=1)
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def write_diagnostics(self) -> None:
        self.diagnostics += 1
        if self.diagnostics >= 3:
            raise OSError(28, "No space left on device")

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.rec.close()


def test_a_recording_stopped_by_a_full_disk_names_what_is_kept(tmp_path: Path) -> None:
    """An OSError while recording (ENOSPC) ends the command with one line that names the
    ``.part`` kept and the command that completes it; it was the bare '[Errno 28] No space
    left on device'. The part is not removed and it recovers."""
    from hil.commands._live import _run_session

    out = tmp_path / "run.mcap"
    part = tmp_path / "run.mcap.part"
    with pytest.raises(OutputError) as err:
        _run_session(lambda: _FillingSession(part), None, part, out, force=False,
                     duration_s=5.0, diagnostics_interval_s=0.001, progress_interval_s=10.0,
                     progress=lambda s, e: "", tick_s=None)
    text = str(err.value)
    assert "No space left on device" in text and f"hil log recover {part} -o {out}" in text
    assert part.exists() and not out.exists()
    assert main(["log", "recover", str(part), "-o", str(out)]) == 0
    with read_messages([out]) as stream:
        assert [r.topic for r in stream] == ["/can/rx"]


def test_hil_record_stops_at_the_first_failed_flush(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
        caplog: pytest.LogCaptureFixture) -> None:
    """The disk fills during ``hil record`` (chunk writes fail from the 3rd on): the command
    stops then, with one ERROR line and the one-line message naming the ``.part``; it kept
    recording (and logging an ERROR a second) to the end of the duration before."""
    from logs.mcap_writer import McapFileWriter

    real = McapFileWriter.finish_chunk
    calls = {"n": 0}

    def filling(self: McapFileWriter) -> None:
        calls["n"] += 1
        if calls["n"] >= 3:
            raise OSError(28, "No space left on device")
        real(self)

    monkeypatch.setattr(McapFileWriter, "finish_chunk", filling)
    out = tmp_path / "rec.mcap"
    start = time.monotonic()
    rc = main(["record", "-o", str(out), "--duration", "30"])
    took = time.monotonic() - start
    err = capsys.readouterr().err
    assert rc == 2
    assert took < 20.0  # a flush every 0.5 s: stopped within a second or two, not at 30 s
    assert caplog.text.count("cannot write chunk") == 1
    assert f"{out}.part: the recording stopped (No space left on device)" in err
    assert not out.exists() and Path(f"{out}.part").exists()


def test_stale_temporary_files_of_killed_runs_are_removed(tmp_path: Path) -> None:
    """``temp_path`` removes the temporaries of the same output left by dead processes, and
    keeps a running process's, another host's (or pid namespace's) and other outputs'."""
    from hil.outputs import remove_stale_temps, temp_path
    from hil_base.owner import host_tag

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    dead_pid = int(dead.stdout)
    me = os.getpid()
    here = host_tag()
    out = tmp_path / "o.mcap"
    names = {
        "dead": f".o.mcap.{here}-{dead_pid}-0-0123abcd.tmp.mcap",
        "reused": f".o.mcap.{here}-{me}-1-0123abce.tmp.mcap",  # our pid, another start: gone
        "alive": f".o.mcap.{here}-{me}-{start_time(me)}-0123abcf.tmp.mcap",
        "other_host": f".o.mcap.{'0' * 8 if here != '0' * 8 else '1' * 8}-{dead_pid}-0-"
                      "0123abd0.tmp.mcap",
        "other_output": f".p.mcap.{here}-{dead_pid}-0-0123abd1.tmp.mcap",
        "old_format": f".o.mcap.{dead_pid}-0123abd2.tmp.mcap",
    }
    for name in names.values():
        (tmp_path / name).write_bytes(b"x")
    fresh = temp_path(out)
    assert fresh.name.startswith(f".o.mcap.{here}-{me}-{start_time(me)}-")
    left = {p.name for p in tmp_path.iterdir()}
    assert left == {names[k] for k in ("alive", "other_host", "other_output", "old_format")}
    assert remove_stale_temps(out) == 0


def test_a_killed_offline_command_leaves_a_temporary_the_next_run_removes(
        tmp_path: Path) -> None:
    """SIGKILL of ``hil eval run`` while it writes: its hidden temporary stays (nothing can
    run at a SIGKILL); the next run writing the same output removes it and succeeds."""
    out = tmp_path / "run.mcap"
    proc = subprocess.Popen([*HIL, "eval", "run", "-o", str(out)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while not any(".tmp" in p.name for p in tmp_path.iterdir()):
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.005)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()
    left = [p.name for p in tmp_path.iterdir() if ".tmp" in p.name]
    assert left and not out.exists()
    assert main(["eval", "run", "--waypoints", "2", "-o", str(out)]) == 0
    assert out.exists()
    assert not [p.name for p in tmp_path.iterdir() if ".tmp" in p.name]
