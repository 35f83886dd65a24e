"""`hil eval run`: one SLAM run to a Foxglove-ready MCAP, checked against the run's own numbers."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from hil.cli import main
from hil.eval_run import simulate_to_mcap
from logs import read_messages


def test_simulate_writes_every_scan(tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    res = simulate_to_mcap(out, method="nn", noise="low", route_waypoints=3)
    assert res.failure is None and res.scans_done > 50
    with out.open("rb") as f:
        official = list(make_reader(f).iter_messages())
    topics = [ch.topic for _, ch, _ in official]
    for topic in ("/slam/pose", "/slam/map", "/groundtruth/pose", "/slam/associations",
                  "/perception/landmarks", "/tf", "/slam/pose_covariance"):
        assert topics.count(topic) == res.scans_done, topic
    assert topics.count("/groundtruth/landmarks") == 1
    poses = [r.decode() for r in read_messages([out], topics=["/slam/pose"])]
    got = np.array([[p.pose.position.x, p.pose.position.y] for p in poses])
    np.testing.assert_allclose(got, res.est_poses[: res.scans_done, :2], rtol=0, atol=1e-9)
    assoc = [r.decode() for r in read_messages([out], topics=["/slam/associations"])]
    assert sum(len(a.pairs) for a in assoc) == res.totals()["tp"] + res.totals()["fp"]
    # /slam/nis: the run's own NIS, its chi-square interval, each pairing's, the window's
    assert topics.count("/slam/nis") == res.scans_done
    nis = [r.decode() for r in read_messages([out], topics=["/slam/nis"])]
    assert all(m.jacobians == "fej" and m.gated for m in nis)
    updated = [m for m in nis if m.nis is not None]
    assert len(updated) == int(np.sum(res.nis_dof > 0))
    np.testing.assert_array_equal([m.nis for m in updated], res.nis[res.nis_dof > 0])
    assert [m.dof for m in updated] == res.nis_dof[res.nis_dof > 0].tolist()
    assert all(m.lower < m.dof < m.upper for m in updated)
    assert [len(m.pair_nis) for m in updated] == [len(a.pairs) for a in assoc if a.pairs]
    assert [m.pair_landmark_ids for m in updated] == [
        tuple(p.landmark_id for p in a.pairs) for a in assoc if a.pairs]
    later = [m for m in updated if m.stamp_ns - nis[0].stamp_ns > 10e9]
    assert later and all(m.window_lower < 1.0 < m.window_upper for m in later)
    assert 0.85 < float(np.median([m.window_nis_per_dof for m in later])) < 1.1
    layout = json.loads((tmp_path / "slam_demo.foxglove-layout.json").read_text())
    assert "3D!slam" in layout["configById"]


def test_simulate_cli_bad_output(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    assert main(["eval", "run", "-o", str(tmp_path / "x.txt")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "must be a .mcap" in err[0]


def test_simulate_cli_unknown_method(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    assert main(["eval", "run", "--method", "nope", "-o", str(tmp_path / "x.mcap")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nope" in err[0]
