"""hil eval dataset mrclam: import + replay + score + report on a synthetic MRCLAM dataset
(the table is the replays' rows; the outputs are reproducible; bad arguments are one line),
and the regression on MRCLAM Dataset6 (robots 1 and 2, the first 300 s, LSDA, ids hidden)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from hil.cli import main
from hil.dataset_eval import output_names
from hil.slam_eval import run_method
from hil_mocks.datasets import mrclam
from hil_mocks.datasets import synthetic as sy


@pytest.fixture(scope="module")
def syn_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("syn_mrclam")
    sy.write_mrclam(d, sy.synthesize(sy.SyntheticConfig(duration_s=20.0, seed=3)), robot=1)
    sy.write_mrclam(d, sy.synthesize(sy.SyntheticConfig(duration_s=20.0, seed=4)), robot=2)
    return d


@pytest.fixture(scope="module")
def evaluated(syn_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ev") / "out"
    assert main(["eval", "dataset", "mrclam", str(syn_dir), "--methods", "known,lsda",
                 "--workers", "0", "-o", str(out)]) == 0
    return out


def test_writes_every_output_and_the_table_is_the_replays(evaluated: Path,
                                                         tmp_path: Path) -> None:
    assert sorted(p.name for p in evaluated.iterdir()) == sorted(
        output_names((1, 2), ("known", "lsda")))
    with (evaluated / "scores.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert [(r["robot"], r["method"]) for r in rows] == [
        ("1", "known"), ("1", "lsda"), ("2", "known"), ("2", "lsda")]
    for r in rows:
        if r["method"] == "known":
            assert (r["precision"], r["false pairings"], r["duplicates"]) == ("1.0", "0", "0")
    direct = run_method(evaluated / "robot2.mcap", tmp_path / "d.mcap", "lsda", {})
    doc = json.loads((evaluated / "results.json").read_text())
    assert doc["rows"][3] == json.loads(json.dumps(dict(direct.row, robot=2)))
    assert (tmp_path / "d.mcap").read_bytes() == (evaluated / "robot2_lsda.mcap").read_bytes()
    report = (evaluated / "report.md").read_text()
    assert "| robot | method | decisions | observations | precision | recall |" in report
    assert "## Confusion (false pairings)" in report
    assert (evaluated / "paths_robot1.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_same_input_same_results(evaluated: Path, syn_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "again"
    assert main(["eval", "dataset", "mrclam", str(syn_dir), "--methods", "known,lsda",
                 "--workers", "0", "-o", str(out)]) == 0
    for name in ("results.json", "scores.csv", "robot1.mcap", "robot1_lsda.mcap"):
        assert (out / name).read_bytes() == (evaluated / name).read_bytes(), name
    # an existing output is refused without --force, before any work
    assert main(["eval", "dataset", "mrclam", str(syn_dir), "--methods", "known",
                 "--workers", "0", "-o", str(out)]) == 2


@pytest.mark.parametrize(("argv", "text"), [
    (["--robots", "3"], "--robots: no robot 3 in the dataset (robots there: 1, 2)"),
    (["--robots", "1,1"], "--robots: robot 1 listed twice"),
    (["--methods", "lsda,foo"], "unknown association method 'foo'")])
def test_bad_arguments_are_one_line(argv: list[str], text: str, syn_dir: Path, tmp_path: Path,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["eval", "dataset", "mrclam", str(syn_dir), *argv, "--workers", "0",
                 "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and text in err[0]
    assert not (tmp_path / "o").exists()


# ---- the regression on real data ------------------------------------------------------------
#: measured on Dataset6, the first 300 s, LSDA, ids hidden, the importer's noise model, no field
#: of view, the default (FEJ) filter (docs/datasets.md): (tp, false pairings) and the precision
#: they give (the standard filter gave (308, 106) and (320, 433))
MEASURED = {1: (309, 105), 2: (362, 378)}
PRECISION_TOLERANCE = 0.05


@pytest.mark.parametrize("robot", [1, 2])
def test_lsda_precision_first_300_s(robot: int, shared_data: Path, tmp_path: Path) -> None:
    """LSDA's per-post precision is far below 0.99 on MRCLAM (measured 0.746 and 0.489), and
    every false pairing is with another post of the same cluster (posts 0.15 to 0.36 m apart,
    clusters 1.72 m or more apart): the cluster precision is at least 0.99 (measured 1.0)."""
    log = tmp_path / "r.mcap"
    mrclam.import_mrclam(shared_data / "mrclam" / "Dataset6", robot, log, skip_bad_lines=True,
                         duration_s=300.0)
    row = run_method(log, tmp_path / "out.mcap", "lsda", {}).row
    tp, fp = MEASURED[robot]
    assert row["precision"] == pytest.approx(tp / (tp + fp), abs=PRECISION_TOLERANCE)
    assert row["cluster_precision"] >= 0.99
    assert row["fp_within_cluster"] == row["fp"] > 0
