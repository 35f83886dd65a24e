"""hil batch replay|score: one row per log and method, through the same replay() as hil replay
(the same numbers, the same output bytes); a log without truth, a truncated, a text and a
wrong-topic log are each reported with their reason and do not stop the batch; reruns reuse;
a LocalCluster gives the in-process table; one real MRCLAM import."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from hil import batch
from hil.cli import main
from hil.slam_eval import METHOD_VARIANTS, ROW_COLUMNS, register_method, run_method
from hil_mocks.datasets import mrclam
from hil_mocks.datasets import synthetic as sy
from logs import Recorder
from logs.schemas import LandmarkObservation, LandmarkObservations, PtzState, WheelOdometry

T0 = 1_700_000_000_000_000_000


def _synthetic_log(tmp: Path, name: str, seed: int) -> Path:
    d = tmp / f"ds_{name}"
    d.mkdir()
    sy.write_mrclam(d, sy.synthesize(sy.SyntheticConfig(duration_s=30.0, seed=seed)))
    out = tmp / "logs" / f"{name}.mcap"
    mrclam.import_mrclam(d, 1, out)
    return out


@pytest.fixture(scope="module")
def logs_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("batch_slam")
    d = tmp / "logs"
    d.mkdir()
    syn = _synthetic_log(tmp, "syn_a", 3)
    _synthetic_log(tmp, "syn_b", 4)
    data = syn.read_bytes()
    (d / "cut.mcap").write_bytes(data[: len(data) // 2])  # what a crash leaves
    (d / "text.mcap").write_text("hello\n")
    with Recorder(d / "ptz.mcap", mode="offline") as rec:  # no SLAM topics
        for i in range(20):
            rec.write("/ptz/state", PtzState(T0 + i, 0.1), log_time_ns=T0 + i)
    with Recorder(d / "notruth.mcap", mode="offline") as rec:  # SLAM topics, no truth
        for i in range(200):
            t = T0 + i * 10_000_000
            rec.write("/odometry/wheels", WheelOdometry(
                t, v_mps=0.1, dx_m=0.001, covariance=(1e-6, 0, 0, 0, 1e-6, 0, 0, 0, 1e-6)),
                log_time_ns=t)
            if i % 10 == 0:
                rec.write("/perception/landmarks", LandmarkObservations(t, (LandmarkObservation(
                    2.0, 0.1, covariance=(0.01, 0, 0, 0.001), true_id=7),)), log_time_ns=t)
    return d


def _csv_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def scored(logs_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> batch.BatchReport:
    out = tmp_path_factory.mktemp("score_out") / "out"
    return batch.run_batch("score", [str(logs_dir)], out, options={"da": ["known", "lsda"]},
                           workers=0, progress=lambda items, total: items)


def test_score_lists_every_log_and_method_with_its_reason(scored: batch.BatchReport) -> None:
    by_log = {o.log.name: o for o in scored.logs}
    assert {k: (o.outcome, o.ran) for k, o in by_log.items()} == {
        "cut.mcap": ("failed", True), "notruth.mcap": ("failed", True),
        "ptz.mcap": ("failed", True), "syn_a.mcap": ("ok", True), "syn_b.mcap": ("ok", True),
        "text.mcap": ("failed", True)}
    assert by_log["notruth.mcap"].reason == batch.NO_TRUTH
    assert by_log["cut.mcap"].reason.startswith("truncated; stopped at byte ")
    assert by_log["cut.mcap"].reason.endswith("(the scores are of the messages before it)")
    assert by_log["text.mcap"].reason.startswith("not an MCAP file")
    ptz = by_log["ptz.mcap"].reason  # hil replay's one line (its wording is replay's)
    assert ptz.startswith("no /odometry/wheels") and "/perception/landmarks" in ptz
    rows = _csv_rows(scored.summary_csv)
    # one row per method of a replayed log, one row for a log that did not replay
    assert [(Path(r["log"]).name, r["method"]) for r in rows] == [
        ("cut.mcap", "known"), ("cut.mcap", "lsda"), ("notruth.mcap", "known"),
        ("notruth.mcap", "lsda"), ("ptz.mcap", ""), ("syn_a.mcap", "known"),
        ("syn_a.mcap", "lsda"), ("syn_b.mcap", "known"), ("syn_b.mcap", "lsda"),
        ("text.mcap", "")]
    assert list(rows[0]) == ["log", "outcome", "reason", *(h for h, _ in ROW_COLUMNS)]
    for r in rows:
        if r["method"] == "known" and r["log"].endswith(("syn_a.mcap", "syn_b.mcap")):
            assert (r["precision"], r["recall"], r["false pairings"], r["duplicates"]) == (
                "1", "1", "0", "0")
            assert 0.0 < float(r["ATE m"]) < 0.5
    # the JSON table holds the same rows, numbers as numbers
    doc = json.loads(scored.summary_csv.with_suffix(".json").read_text())
    assert [(Path(r["log"]).name, r["method"]) for r in doc["rows"]] == [
        (Path(r["log"]).name, r["method"] or None) for r in rows]
    syn_a = [r for r in doc["rows"] if r["log"].endswith("syn_a.mcap")]
    assert syn_a[0]["fp"] == 0 and isinstance(syn_a[1]["precision"], float)
    md = scored.summary_md.read_text().splitlines()
    assert md[2] == "6 logs: 2 ok, 4 failed, 0 error; 6 run in this batch, 0 reused (up to date)."
    assert len([line for line in md if line.startswith("| /")]) == len(rows)


def test_score_row_is_the_replay_of_hil_replay(scored: batch.BatchReport, logs_dir: Path,
                                               tmp_path: Path) -> None:
    """The batch's numbers are those of one direct replay() of the same log."""
    res = next(o for o in scored.logs if o.log.name == "syn_a.mcap").result
    assert res is not None
    direct = run_method(logs_dir / "syn_a.mcap", tmp_path / "direct.mcap", "lsda", {})
    assert res["rows"][1] == direct.row
    assert res["runs"]["lsda"]["score"] == json.loads(json.dumps(direct.results["score"]))


def test_rerun_reuses_and_force_redoes(scored: batch.BatchReport, logs_dir: Path) -> None:
    again = batch.run_batch("score", [str(logs_dir)], scored.out_dir,
                            options={"da": ["known", "lsda"]}, workers=0,
                            progress=lambda items, total: items)
    assert (again.ran, again.reused) == (0, 6)
    text = scored.summary_csv.read_text()
    assert again.summary_csv.read_text() == text
    forced = batch.run_batch("score", [str(logs_dir / "syn_b.mcap")], scored.out_dir,
                             options={"da": ["known", "lsda"]}, workers=0, force=True,
                             progress=lambda items, total: items)
    assert (forced.ran, forced.reused) == (1, 0)
    other = batch.run_batch("score", [str(logs_dir / "syn_b.mcap")], scored.out_dir,
                            options={"da": ["known"]}, workers=0,
                            progress=lambda items, total: items)
    assert other.ran == 1  # other options: redone
    (scored.out_dir / "score_summary.csv").write_text(text)  # as the other tests expect it


def test_replay_keeps_each_methods_output_byte_identical_to_hil_replay(
        logs_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = logs_dir / "syn_b.mcap"
    out = tmp_path / "out"
    assert main(["batch", "replay", str(log), "--da", "nn,known", "--workers", "0",
                 "-o", str(out)]) == 0
    res_file = batch.result_path(out, "replay", log.resolve())
    doc = json.loads(res_file.read_text())
    assert doc["outcome"] == "ok"
    assert doc["result"]["outputs"] == {m: f"{res_file.stem}.{m}.mcap" for m in ("nn", "known")}
    assert main(["replay", str(log), "--da", "nn", "-o", str(tmp_path / "nn.mcap")]) == 0
    assert (res_file.parent / f"{res_file.stem}.nn.mcap").read_bytes() == \
        (tmp_path / "nn.mcap").read_bytes()
    text = capsys.readouterr().out
    assert "hil batch replay: 1 logs, 1 ok, 0 failed, 0 error" in text
    # deterministic: a second batch elsewhere writes the same result file
    out2 = tmp_path / "out2"
    assert main(["batch", "replay", str(log), "--da", "nn,known", "--workers", "0",
                 "-o", str(out2)]) == 0
    res2 = batch.result_path(out2, "replay", log.resolve())
    assert res2.read_text() == res_file.read_text()
    assert (out2 / "replay_summary.csv").read_text() == (out / "replay_summary.csv").read_text()


def test_local_cluster_gives_the_in_process_table(scored: batch.BatchReport, logs_dir: Path,
                                                  tmp_path: Path) -> None:
    rep = batch.run_batch("score", [str(logs_dir)], tmp_path / "dask",
                          options={"da": ["known", "lsda"]}, workers=2,
                          progress=lambda items, total: items)
    assert rep.workers == "2 local worker process(es)"
    assert rep.summary_csv.read_text() == scored.summary_csv.read_text()


def test_a_new_method_variant_is_a_new_row(logs_dir: Path, tmp_path: Path) -> None:
    """The method column carries variants: one registered with its own replay options."""
    register_method("lsda-fov", "lsda", description="lsda with a 60 deg field of view",
                    max_range_m=6.0, fov_deg=60.0)
    try:
        rep = batch.run_batch("score", [str(logs_dir / "syn_a.mcap")], tmp_path / "o",
                              options={"da": ["lsda", "lsda-fov"]}, workers=0,
                              progress=lambda items, total: items)
    finally:
        del METHOD_VARIANTS["lsda-fov"]
    res = rep.logs[0].result
    assert res is not None
    assert [r["method"] for r in res["rows"]] == ["lsda", "lsda-fov"]
    assert res["runs"]["lsda-fov"]["field_of_view"] == {"max_range_m": 6.0,
                                                        "fov_deg": pytest.approx(60.0)}
    assert res["runs"]["lsda"]["field_of_view"] is None


@pytest.mark.parametrize(("da", "text"), [
    ("lsda,bogus", "unknown association method 'bogus' (known: known, nn, jcbb, lsda"),
    ("nn,nn", "association method listed twice: nn"),
    (",", "no association method given")])
def test_bad_methods_are_one_line_before_any_work(da: str, text: str, logs_dir: Path,
                                                  tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["batch", "score", str(logs_dir), "--da", da, "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and text in err[0]
    assert not (tmp_path / "o").exists()


def test_real_mrclam_import_scores(shared_data: Path, tmp_path: Path) -> None:
    """MRCLAM Dataset6 robot 1, its first 60 s: known is exact; lsda's row is the replay's."""
    log = tmp_path / "r1.mcap"
    mrclam.import_mrclam(shared_data / "mrclam" / "Dataset6", 1, log, skip_bad_lines=True,
                         duration_s=60.0)
    rep = batch.run_batch("score", [str(log)], tmp_path / "o",
                          options={"da": ["known", "lsda"]}, workers=0,
                          progress=lambda items, total: items)
    assert rep.counts == {"ok": 1, "failed": 0, "error": 0}
    res = rep.logs[0].result
    assert res is not None
    known, lsda = res["rows"]
    assert (known["fp"], known["false_new"], known["duplicates"], known["precision"]) == (
        0, 0, 0, 1.0)
    # 184 measurements in the first 60 s, 31 of them of the other robots: left out, counted
    assert known["observations"] == lsda["observations"] == 153
    assert known["excluded_moving"] == lsda["excluded_moving"] == 31
    direct = run_method(log, tmp_path / "direct.mcap", "lsda", {})
    assert lsda == direct.row
