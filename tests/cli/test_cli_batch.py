"""hil batch: good, truncated and wrong logs in one batch; reruns skip what is up to date;
--force redoes; Dask (a LocalCluster and an existing scheduler) gives what the in-process run
gives; unavailable task kinds are one line (replay and score: test_cli_batch_slam.py)."""

from __future__ import annotations

import csv
import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from hil import batch
from hil.cli import main
from logs import Recorder
from logs.schemas import LandmarkObservation, LandmarkObservations, PtzState, WheelOdometry

T0 = 1_700_000_000_000_000_000
REQUIRE = "/odometry/wheels,/perception/landmarks"


def _good_log(path: Path, n: int, *, chunk_size: int = 1 << 20) -> None:
    with Recorder(path, mode="offline", chunk_size=chunk_size) as rec:
        for i in range(n):
            t = T0 + i * 10_000_000
            rec.write("/odometry/wheels", WheelOdometry(t, v_mps=0.1, dx_m=0.001), log_time_ns=t)
            if i % 10 == 0:
                rec.write("/perception/landmarks", LandmarkObservations(
                    t, (LandmarkObservation(2.0, 0.1, true_id=i),)), log_time_ns=t)


@pytest.fixture
def logs_dir(tmp_path: Path) -> Path:
    d = tmp_path / "logs"
    d.mkdir()
    _good_log(d / "good1.mcap", 500)
    _good_log(d / "good2.mcap", 300)
    _good_log(tmp_path / "whole.mcap", 3000, chunk_size=4096)
    data = (tmp_path / "whole.mcap").read_bytes()
    (d / "cut.mcap").write_bytes(data[: len(data) // 2])  # what a crash leaves
    (d / "text.mcap").write_text("hello\n")
    with Recorder(d / "ptz.mcap", mode="offline") as rec:  # a log without the expected topics
        for i in range(20):
            rec.write("/ptz/state", PtzState(T0 + i, 0.1), log_time_ns=T0 + i)
    return d


def _rows(path: Path) -> dict[str, dict[str, str]]:
    with path.open(newline="") as f:
        return {Path(r["log"]).name: r for r in csv.DictReader(f)}


def _run(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as exc:  # usage errors come from argparse
        return int(exc.code or 0)


def test_summary_lists_every_log_with_its_reason(logs_dir: Path, tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    code = main(["batch", "info", str(logs_dir), "--require", REQUIRE, "--workers", "0",
                 "-o", str(out)])
    assert code == 2
    io = capsys.readouterr()
    assert io.err.strip().splitlines()[-1] == (
        f"hil: error: 3 of 5 logs did not succeed (see {out / 'info_summary.md'})")
    assert "hil batch info: 100%" in io.err  # the progress bar, on stderr
    rows = _rows(out / "info_summary.csv")
    assert list(rows) == ["cut.mcap", "good1.mcap", "good2.mcap", "ptz.mcap", "text.mcap"]
    good = rows["good1.mcap"]
    assert (good["outcome"], good["reason"], good["status"], good["messages"],
            good["topics"]) == ("ok", "", "complete", "550", "2")
    assert good["duration_s"] == "4.99" and good["start (UTC)"] == "2023-11-14T22:13:20.000+00:00"
    assert rows["good2.mcap"]["messages"] == "330"
    cut = rows["cut.mcap"]
    assert (cut["outcome"], cut["status"]) == ("failed", "truncated")
    assert cut["reason"].startswith("truncated; stopped at byte ")
    assert 0 < int(cut["messages"]) < 3300
    assert rows["text.mcap"]["outcome"] == "failed"
    assert rows["text.mcap"]["reason"] == "not an MCAP file (bad magic b'hello\\n')"
    assert rows["text.mcap"]["status"] == ""
    assert rows["ptz.mcap"]["reason"] == ("no messages on /odometry/wheels, "
                                         "/perception/landmarks (topics with messages: "
                                         "/ptz/state)")
    md = (out / "info_summary.md").read_text()
    assert "5 logs: 2 ok, 3 failed, 0 error; 5 run in this batch, 0 reused" in md
    assert md.count("\n| ") == 6  # header + 5 rows
    docs = {json.loads(p.read_text())["log"]: json.loads(p.read_text())
            for p in (out / "info").glob("*.json")}
    assert len(docs) == 5
    g = docs[str((logs_dir / "good1.mcap").resolve())]
    assert g["outcome"] == "ok" and g["result"]["topics"]["/odometry/wheels"]["count"] == 500
    assert g["input"]["size_bytes"] == (logs_dir / "good1.mcap").stat().st_size
    assert docs[str((logs_dir / "text.mcap").resolve())]["result"] is None


# ---- reruns ---------------------------------------------------------------------------------
CALLS: list[str] = []


def counting_info(path: str, options: dict[str, Any]) -> dict[str, Any]:
    CALLS.append(Path(path).name)
    if Path(path).name in options.get("crash_on", ()):
        raise TypeError("a bug in the task")
    return batch.info_task(path, options)


@pytest.fixture
def counting() -> Iterator[list[str]]:
    batch.register_task("count-info", counting_info, columns=batch.INFO_COLUMNS,
                        description="info, counted (tests)")
    CALLS.clear()
    yield CALLS
    batch.TASKS.pop("count-info")


def test_rerun_skips_up_to_date_results(logs_dir: Path, tmp_path: Path,
                                        counting: list[str]) -> None:
    out = tmp_path / "out"

    def run(**kw: Any) -> batch.BatchReport:
        opts = kw.pop("options", {"require": ["/odometry/wheels"]})
        return batch.run_batch("count-info", [str(logs_dir)], out, options=opts, workers=0,
                               progress=lambda items, total: items, **kw)

    first = run()
    assert (first.ran, first.reused, len(counting)) == (5, 0, 5)
    summary = (out / "count-info_summary.csv").read_text()
    second = run()
    assert (second.ran, second.reused, len(counting)) == (0, 5, 5)  # nothing ran again
    assert (out / "count-info_summary.csv").read_text() == summary
    assert [o.outcome for o in second.logs] == [o.outcome for o in first.logs]
    forced = run(force=True)
    assert (forced.ran, len(counting)) == (5, 10)
    st = (logs_dir / "good2.mcap").stat()
    os.utime(logs_dir / "good2.mcap", ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))
    touched = run()
    assert (touched.ran, counting[-1]) == (1, "good2.mcap")
    other = run(options={"require": []})  # other options: every log again
    assert other.ran == 5 and len(counting) == 16


def test_cli_rerun_reuses(logs_dir: Path, tmp_path: Path,
                          capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    argv = ["batch", "info", str(logs_dir / "good1.mcap"), str(logs_dir / "good2.mcap"),
            "--workers", "0", "-o", str(out)]
    assert main(argv) == 0
    assert "2 ok, 0 failed, 0 error; ran 2 (in this process" in capsys.readouterr().out
    assert main(argv) == 0
    assert "ran 0 (nothing to run" in capsys.readouterr().out
    assert main([*argv, "--force"]) == 0
    assert "ran 2 (in this process" in capsys.readouterr().out


def test_internal_error_is_reported_not_recorded(logs_dir: Path, tmp_path: Path,
                                                 counting: list[str]) -> None:
    out = tmp_path / "out"
    opts = {"crash_on": ["good2.mcap"]}
    rep = batch.run_batch("count-info", [str(logs_dir)], out, options=opts, workers=0,
                          progress=lambda items, total: items)
    bad = next(o for o in rep.logs if o.log.name == "good2.mcap")
    assert bad.outcome == "error" and bad.result_file is None
    assert bad.reason == "internal error: TypeError: a bug in the task (not recorded)"
    assert [o.outcome for o in rep.logs] == ["failed", "ok", "error", "ok", "failed"]
    again = batch.run_batch("count-info", [str(logs_dir)], out, options=opts, workers=0,
                            progress=lambda items, total: items)
    assert again.ran == 1 and counting[-1] == "good2.mcap"  # only the unrecorded one


# ---- Dask -----------------------------------------------------------------------------------
def test_local_cluster_gives_the_in_process_summary(logs_dir: Path, tmp_path: Path) -> None:
    a = batch.run_batch("info", [str(logs_dir)], tmp_path / "a", workers=0,
                        progress=lambda items, total: items)
    b = batch.run_batch("info", [str(logs_dir)], tmp_path / "b", workers=2,
                        progress=lambda items, total: items)
    assert b.workers == "2 local worker process(es)"
    assert (tmp_path / "a" / "info_summary.csv").read_text() == \
        (tmp_path / "b" / "info_summary.csv").read_text()
    assert [(o.outcome, o.reason) for o in a.logs] == [(o.outcome, o.reason) for o in b.logs]


def test_existing_scheduler(logs_dir: Path, tmp_path: Path,
                            capsys: pytest.CaptureFixture[str]) -> None:
    from distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                      dashboard_address=":0") as cluster:
        code = main(["batch", "info", str(logs_dir / "good1.mcap"), "--scheduler",
                     cluster.scheduler_address, "-o", str(tmp_path / "out")])
    assert code == 0
    assert f"ran 1 (scheduler {cluster.scheduler_address}" in capsys.readouterr().out
    assert _rows(tmp_path / "out" / "info_summary.csv")["good1.mcap"]["outcome"] == "ok"


def test_unreachable_scheduler_is_one_line(logs_dir: Path, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["batch", "info", str(logs_dir), "--scheduler", "tcp://127.0.0.1:1",
                 "--connect-timeout-s", "2", "-o", str(tmp_path / "out")])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--scheduler tcp://127.0.0.1:1" in err[0]
    assert not (tmp_path / "out").exists()


# ---- refusals -------------------------------------------------------------------------------
def test_an_unavailable_kind_is_one_line(logs_dir: Path, tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    batch.register_task("later", None, columns=(), description="a kind to come",
                        unavailable="it needs something")
    try:
        with pytest.raises(batch.BatchError, match=r"^hil batch later: not available in this "
                           r"build yet \(it needs something\)$"):
            batch.run_batch("later", [str(logs_dir)], tmp_path / "o", workers=0)
    finally:
        del batch.TASKS["later"]
    assert not (tmp_path / "o").exists()


def test_patterns(logs_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    found = batch.find_logs([str(logs_dir), str(logs_dir / "good*.mcap"),
                             str(logs_dir / "good1.mcap")])
    assert [p.name for p in found] == ["cut.mcap", "good1.mcap", "good2.mcap", "ptz.mcap",
                                       "text.mcap"]
    (logs_dir / "sub").mkdir()
    _good_log(logs_dir / "sub" / "deep.mcap", 5)
    deep = batch.find_logs([str(logs_dir / "**" / "*.mcap")])
    assert [p.name for p in deep] == ["cut.mcap", "good1.mcap", "good2.mcap", "ptz.mcap",
                                      "deep.mcap", "text.mcap"]  # path order: sub/ < text
    assert batch.find_logs([str(logs_dir / "**")], exclude=logs_dir / "sub") == found
    assert _run(["batch", "info", str(tmp_path / "none*.mcap"), "-o", str(tmp_path / "o")]) == 2
    assert "matches no log file" in capsys.readouterr().err
    assert _run(["batch", "info", str(tmp_path / "missing.mcap"), "-o",
                 str(tmp_path / "o")]) == 2
    assert "missing.mcap: no such file or directory" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_outputs_inside_the_glob_are_not_inputs(logs_dir: Path) -> None:
    out = logs_dir / "results"
    pattern = str(logs_dir / "**" / "*")
    first = batch.run_batch("info", [pattern], out, workers=0,
                            progress=lambda items, total: items)
    again = batch.run_batch("info", [pattern], out, workers=0,
                            progress=lambda items, total: items)
    assert len(first.logs) == len(again.logs) == 5 and again.ran == 0


def test_foreign_output_directory_needs_force(logs_dir: Path, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    argv = ["batch", "info", str(logs_dir / "good1.mcap"), "--workers", "0", "-o", str(out)]
    assert main(argv) == 2
    assert "holds files not written by hil batch (use --force" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    assert main([*argv, "--force"]) == 0
    assert (out / "notes.txt").read_text() == "mine"
    result = next((out / "info").glob("good1-*.json"))
    result.write_text("not a result")
    assert main(argv) == 2  # a file in a result's place that is not one: refused
    assert "is not a hil batch result (use --force" in capsys.readouterr().err
    assert main([*argv, "--force"]) == 0
    assert json.loads(result.read_text())["outcome"] == "ok"


def test_corrupt_log_is_failed_with_its_reason(tmp_path: Path) -> None:
    whole = tmp_path / "whole.mcap"
    _good_log(whole, 3000, chunk_size=4096)
    data = bytearray(whole.read_bytes())
    data[len(data) // 2] ^= 0xFF  # inside a compressed chunk: its CRC or zstd fails
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "corrupt.mcap").write_bytes(bytes(data))
    rep = batch.run_batch("info", [str(tmp_path / "d")], tmp_path / "out", workers=0,
                          progress=lambda items, total: items)
    (o,) = rep.logs
    assert o.outcome == "failed" and o.result is not None
    assert o.result["status"] == "damaged" and len(o.result["dropped"]) == 1
    assert o.reason.startswith("damaged; 1 record(s) dropped")
    assert 0 < o.result["messages"] < 3300


def not_json_task(path: str, options: dict[str, Any]) -> dict[str, Any]:
    return {"value": object()}


def test_a_result_that_is_not_json_is_an_error_not_a_crash(logs_dir: Path,
                                                           tmp_path: Path) -> None:
    batch.register_task("not-json", not_json_task, columns=(("value", "value"),),
                        description="a broken task (tests)")
    try:
        rep = batch.run_batch("not-json", [str(logs_dir / "good1.mcap")], tmp_path / "out",
                              workers=0, progress=lambda items, total: items)
    finally:
        batch.TASKS.pop("not-json")
    (o,) = rep.logs
    assert o.outcome == "error" and o.result_file is None
    assert o.reason.startswith("internal error: the task's result is not JSON")
    assert not list((tmp_path / "out").glob("not-json/*.json"))
    assert "| error |" in (tmp_path / "out" / "not-json_summary.md").read_text()


def _no_semaphores(monkeypatch: pytest.MonkeyPatch) -> None:
    """As for a user without POSIX semaphores (a sandbox's uid, no /dev/shm): multiprocessing
    cannot make a lock, so Dask's nannies cannot start."""
    import multiprocessing.synchronize

    def no_semaphore(self: object, *args: object, **kwargs: object) -> None:
        raise OSError(38, "Function not implemented")

    monkeypatch.setattr(multiprocessing.synchronize.SemLock, "__init__", no_semaphore)


def test_workers_that_cannot_start_run_the_batch_in_this_process(
        logs_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        caplog: pytest.LogCaptureFixture) -> None:
    """The local cluster does not start: one warning with the reason, then the batch runs in
    this process with the same summary (it was 'internal error: RuntimeError: Nanny failed
    to start', exit 1, after the nannies' tracebacks)."""
    ref = tmp_path / "ref"
    assert _run(["batch", "info", str(logs_dir), "--workers", "0", "-o", str(ref)]) == 2
    _no_semaphores(monkeypatch)
    out = tmp_path / "out"
    assert _run(["batch", "info", str(logs_dir), "--workers", "2", "-o", str(out)]) == 2
    warned = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"
              and "local Dask worker" in r.getMessage()]
    assert warned == ["cannot start 2 local Dask worker process(es) ([Errno 38] Function not "
                      "implemented); running in this process instead (as --workers 0)"]
    assert "Traceback" not in caplog.text
    strip = ("seconds", "wall_s")
    a, b = _rows(ref / "info_summary.csv"), _rows(out / "info_summary.csv")
    assert {k: {f: v for f, v in r.items() if f not in strip} for k, r in a.items()} == {
        k: {f: v for f, v in r.items() if f not in strip} for k, r in b.items()}


def test_paper_experiment_falls_back_to_this_process(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        caplog: pytest.LogCaptureFixture) -> None:
    _no_semaphores(monkeypatch)
    out = tmp_path / "paper"
    assert main(["eval", "paper", "--runs", "1", "--route-waypoints", "2", "--noise", "low",
                 "--methods", "known", "--workers", "2", "-o", str(out)]) == 0
    assert "running in this process instead" in caplog.text
    doc = json.loads((out / "results.json").read_text())
    assert doc["parallelism"]["where"] == "in this process"
