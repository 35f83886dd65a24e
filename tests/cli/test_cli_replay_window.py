"""`hil replay --window`: association over windows of poses (slam.runner.Window) from a log,
on the synthetic loop of tests/cli/test_cli_replay.py (observation sets at 5 Hz): each decision
spans the sets of its window, the output holds one decision per window with the window's
observations, the window is named in the metadata and results.json; a bad value is one line,
exit 2."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from mcap.reader import make_reader

from hil.cli import main
from hil.commands.replay import replay
from hil.pipeline.slam_stage import parse_window, window_spec
from hil.slam_eval import confusion
from logs import read_messages
from slam.evaluation.experiment import CAMERA_WINDOW
from slam.runner import Window, WindowSettingsError
from tests.cli.test_cli_replay import write_log

SETS = 200  # 40 s at 5 Hz


@pytest.fixture(scope="module")
def loop(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("replay_window") / "loop.mcap"
    write_log(path)
    return path


def test_window_spec_parses_to_the_runner_window() -> None:
    assert parse_window("points=4") == CAMERA_WINDOW
    assert parse_window("seconds=1.5, observations=6", "odometry") == Window(
        seconds=1.5, observations=6, compensation="odometry")
    assert window_spec(parse_window("points=4")) == "points=4/clone"
    assert window_spec(None) == "off"
    for bad in ("points", "points=0", "points=2.5", "speed=3", "seconds=-1",
                "seconds=nan", "points=4,points=5", ""):
        with pytest.raises(WindowSettingsError):
            parse_window(bad)
    with pytest.raises(WindowSettingsError):
        parse_window("points=4", "both")


@pytest.mark.parametrize("compensation", ["clone", "odometry"])
def test_a_window_decision_spans_several_sets(
    loop: Path, tmp_path: Path, compensation: str
) -> None:
    out = tmp_path / "out.mcap"
    res = replay(loop, out, da="known", max_range_m=8.0, fov_deg=120.0, window="seconds=1",
                 window_compensation=compensation)
    log, score = res["_log"], res["_score"]
    spans = [len(d.sets) for d in log.decisions]
    # stamps 0.2 s apart: a window closes when its first and last set are 1 s apart (6 sets)
    assert spans[:-1] == [6] * (len(spans) - 1) and 1 <= spans[-1] <= 6
    assert sum(spans) == SETS == res["stream"]["observation_sets"]
    assert score.decisions == len(spans) == 34
    # the true ids: no observation paired wrong, one discarded (measured, either way)
    a = score.association
    assert a["fp"] == 0 and a["false_new"] == 0
    assert a["discarded"] == 1
    assert a["tp"] + a["tn"] + a["discarded"] == res["stream"]["observations"]
    # the confusion table over the window's observations (their true ids in obs_refs order)
    assert set(res["_window_true_ids"]) == {d.index for d in log.decisions}
    conf = confusion(log, res["_window_true_ids"])
    assert all(t == o for t, o in conf) and sum(conf.values()) == a["tp"]
    assert res["window"]["seconds"] == 1 and res["window"]["compensation"] == compensation
    assert res["window"]["spec"] == f"seconds=1.0/{compensation}"
    # the output: one decision per window written during the stream (the last one, closed by
    # the end of the stream, is in the results only), with all of its sets' observations
    assoc = [r.decode() for r in read_messages([out], topics=["/slam/associations"])]
    assert len(assoc) == len(spans) - 1
    obs = [r.decode() for r in read_messages([out], topics=["/perception/landmarks"])]
    n_obs = [len(d.obs_refs) for d in log.decisions]
    assert [len(o.observations) for o in obs] == n_obs[:-1]
    assert sum(len(x.pairs) for x in assoc) == sum(len(d.pairs) for d in log.decisions[:-1])
    with out.open("rb") as f:
        meta = {k: v for m in make_reader(f).iter_metadata() for k, v in m.metadata.items()}
    assert meta["window"] == f"seconds=1.0/{compensation}"


def test_lsda_over_windows_with_associator_options(loop: Path, tmp_path: Path) -> None:
    res = replay(loop, tmp_path / "out.mcap", da="lsda", max_range_m=8.0, fov_deg=120.0,
                 window="points=4", associator_options={"single_pair": True})
    log, a = res["_log"], res["_score"].association
    assert max(len(d.sets) for d in log.decisions) >= 2
    assert a["fp"] == 0 and res["_score"].duplicates == 0
    # 297 true matches in the log (tests/cli/test_cli_replay_filter.py): 289 found (measured)
    assert a["tp"] == 289, a
    assert res["associator_options"] == {"single_pair": True}
    # the option reaches the associator (a name it does not take is refused)
    with pytest.raises(TypeError):
        replay(loop, tmp_path / "bad.mcap", da="lsda", window="points=4",
               associator_options={"no_such_option": 1})


def test_cli_window_report_and_bad_values(
    loop: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, rep = tmp_path / "out.mcap", tmp_path / "rep"
    assert main(["replay", str(loop), "--da", "nn", "--window", "points=4", "-o", str(out),
                 "--report", str(rep)]) == 0
    assert "window points=4/clone" in capsys.readouterr().out
    results = json.loads((rep / "results.json").read_text())
    assert results["window"]["points"] == 4 and results["window"]["compensation"] == "clone"
    for bad in (["--window", "points=x"], ["--window", "frames=3"],
                ["--window", "seconds=0"]):
        capsys.readouterr()
        assert main(["replay", str(loop), "-o", str(tmp_path / "b.mcap"), *bad]) == 2
        err = capsys.readouterr().err
        assert err.startswith("hil: error: window") and err.count("\n") == 1, err
        assert not (tmp_path / "b.mcap").exists()
    with pytest.raises(SystemExit) as exc:  # argparse: usage error, exit 2
        main(["replay", str(loop), "-o", str(tmp_path / "c.mcap"), "--window", "points=4",
              "--window-compensation", "both"])
    assert exc.value.code == 2


@pytest.mark.parametrize("method", ["nn+window", "lsda+window"])
def test_mrclam_windowed_variants_with_moving_observations(
    method: str, shared_data: Path, tmp_path: Path
) -> None:
    """On MRCLAM the other robots' observations are moving (left out): a window of one set with
    no motion since is decided as one scan (its pairs index the set), a real window's pairs
    index its observations; the confusion table counts every right pairing either way."""
    from hil.slam_eval import METHOD_VARIANTS, run_method
    from hil_mocks.datasets import mrclam

    log = tmp_path / "r.mcap"
    mrclam.import_mrclam(shared_data / "mrclam" / "Dataset6", 1, log, skip_bad_lines=True,
                         duration_s=120.0)
    run = run_method(log, tmp_path / "out.mcap", method, {})
    assert run.results["window"]["points"] == 4
    assert METHOD_VARIANTS[method].replay_options["window"] == "points=4"
    assert (run.results["associator_options"] == {"single_pair": True}) == (method ==
                                                                             "lsda+window")
    assert run.row["excluded_moving"] > 0
    diag = sum(n for (t, o), n in run.series["confusion"].items() if t == o)
    off = sum(n for (t, o), n in run.series["confusion"].items() if t != o and o >= 0)
    assert diag == run.row["tp"] and off == run.row["fp"]


def test_a_window_of_one_set_keeps_the_set_indices(loop: Path, tmp_path: Path) -> None:
    """Each set with a moving observation first: with ``points=1`` a set with a landmark is
    decided at once (no motion since), as one scan whose pairs index the set (the moving
    observation left out): the output and the confusion table count every pairing right."""
    from logs import Recorder
    from logs.schemas import LandmarkObservation, LandmarkObservations

    moving = tmp_path / "moving.mcap"
    with Recorder(moving, mode="offline") as rec:
        for r in read_messages([loop]):
            msg = r.decode()
            if r.topic == "/perception/landmarks":
                first = LandmarkObservation(range_m=2.0, bearing_rad=0.0, moving=True,
                                            covariance=msg.observations[0].covariance
                                            if msg.observations else (0.01, 0.0, 0.0, 0.01))
                msg = LandmarkObservations(stamp_ns=msg.stamp_ns,
                                           observations=(first, *msg.observations))
            rec.write(r.topic, msg, log_time_ns=r.log_time_ns)
    out = tmp_path / "out.mcap"
    res = replay(moving, out, da="known", max_range_m=8.0, fov_deg=120.0, window="points=1")
    log, a = res["_log"], res["_score"].association
    # a set of only the moving observation waits for the next one (a window of two sets)
    kinds = {d.windowed for d in log.decisions}
    assert kinds == {True, False} and log.counts["excluded_moving"] == SETS
    assert a["fp"] == 0 and a["false_new"] == 0 and a["discarded"] == 0
    conf = confusion(log, res["_window_true_ids"])
    assert all(t == o for t, o in conf) and sum(conf.values()) == a["tp"] == 297
    assoc = [r.decode() for r in read_messages([out], topics=["/slam/associations"])]
    assert sum(len(x.pairs) for x in assoc) == a["tp"]
