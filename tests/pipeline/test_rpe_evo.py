"""RPE (slam.evaluation.trajectory.rpe) against evo's own ``evo_rpe --delta 1 --delta_unit m
--pairs_from_reference`` on the TUM export of the same run, and golden values: no error for an
estimate in another frame, the known error of a scaled path."""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hil.cli import main
from hil.pipeline import truth
from logs import Recorder
from slam.errors import ModelError
from slam.evaluation.trajectory import Trajectory, path_pairs, rpe

T0 = 1_767_225_600_123_456_789
DT_NS = 50_000_001  # odd nanoseconds: the export keeps them


def _paths(n: int = 400, seed: int = 3) -> tuple[np.ndarray, Trajectory, Trajectory]:
    """A curving true path at about 0.3 m/s and an estimate drifting from it (random walk of
    position and heading)."""
    rng = np.random.default_rng(seed)
    stamps = T0 + DT_NS * np.arange(n, dtype=np.int64)
    th = 0.004 * np.arange(n) + 0.3 * np.sin(0.01 * np.arange(n))
    step = 0.015 + 0.005 * np.sin(0.03 * np.arange(n))
    xy = np.cumsum(np.column_stack((step * np.cos(th), step * np.sin(th))), axis=0)
    true = np.column_stack((xy, th))
    drift = np.cumsum(rng.normal(0.0, [0.004, 0.004, 0.003], (n, 3)), axis=0)
    est = true + drift
    est[:, 2] = np.arctan2(np.sin(est[:, 2]), np.cos(est[:, 2]))
    return stamps, Trajectory(stamps, true), Trajectory(stamps, est)


def _evo_rmse(tmp_path: Path, gt: Path, est: Path, relation: str) -> float:
    evo_rpe = shutil.which("evo_rpe", path=str(Path(sys.executable).parent))
    assert evo_rpe is not None
    env = {**os.environ, "HOME": str(tmp_path)}  # evo keeps its settings in ~/.evo
    proc = subprocess.run([evo_rpe, "tum", str(gt), str(est), "--delta", "1", "--delta_unit",
                           "m", "--pairs_from_reference", "--pose_relation", relation,
                           "--no_warnings"], capture_output=True, text=True, timeout=120,
                          env=env)
    assert proc.returncode == 0, proc.stderr
    return float(re.search(r"rmse\s+([0-9.eE+-]+)", proc.stdout).group(1))  # type: ignore


def test_rpe_is_evo_rpe_per_metre(tmp_path: Path) -> None:
    stamps, true, est = _paths()
    log = tmp_path / "run.mcap"
    with Recorder(log, mode="offline") as rec:
        for t, p, q in zip(stamps.tolist(), true.poses, est.poses):
            rec.write(truth.POSE_TOPIC, truth.pose_message(t, *map(float, p)), log_time_ns=t)
            rec.write("/slam/pose", truth.pose_message(t, *map(float, q)), log_time_ns=t)
    gt_txt, est_txt = tmp_path / "gt.txt", tmp_path / "est.txt"
    assert main(["export", "tum", str(log), "--topic", truth.POSE_TOPIC, "-o", str(gt_txt)]) == 0
    assert main(["export", "tum", str(log), "-o", str(est_txt)]) == 0
    ours = rpe(est, true)
    path_m = float(np.sum(np.hypot(*np.diff(true.poses[:, :2], axis=0).T)))
    assert ours.n == len(path_pairs(true.poses[:, :2], 1.0)) and ours.n >= int(path_m) - 1 > 3
    assert ours.trans_rmse_m > 0.01 and ours.rot_rmse_rad > 0.01  # a real error to compare
    # the TUM file holds 4 decimals of position and quaternion (9 of time): so close
    assert _evo_rmse(tmp_path, gt_txt, est_txt, "trans_part") == pytest.approx(
        ours.trans_rmse_m, abs=2e-4)
    assert _evo_rmse(tmp_path, gt_txt, est_txt, "angle_deg") == pytest.approx(
        math.degrees(ours.rot_rmse_rad), abs=2e-2)


def test_rpe_golden_values() -> None:
    stamps, true, _ = _paths()
    # the estimate in another frame (rotated 0.7 rad, moved): no relative error
    c, s = math.cos(0.7), math.sin(0.7)
    p = true.poses
    moved = np.column_stack((c * p[:, 0] - s * p[:, 1] + 5.0, s * p[:, 0] + c * p[:, 1] - 2.0,
                             np.arctan2(np.sin(p[:, 2] + 0.7), np.cos(p[:, 2] + 0.7))))
    r = rpe(Trajectory(stamps, moved), true)
    assert r.trans_rmse_m < 1e-12 and r.rot_rmse_rad < 1e-12
    # a straight path at 0.1 m per pose, the estimate 10 % longer: 0.1 m error per metre
    st = T0 + DT_NS * np.arange(101, dtype=np.int64)
    line = np.column_stack((0.1 * np.arange(101), np.zeros(101), np.zeros(101)))
    longer = line * np.array([1.1, 1.0, 1.0])
    r = rpe(Trajectory(st, longer), Trajectory(st, line))
    # 1 m is reached at indices 10, 20, ... (0.1 m steps, summed in floating point: may
    # reach 0.99999 first; each pair spans at least 1 m of truth)
    pairs = path_pairs(line[:, :2], 1.0)
    spans = np.array([line[j, 0] - line[i, 0] for i, j in pairs])
    assert r.n == len(pairs) >= 9 and np.all(spans >= 1.0 - 1e-9)
    assert r.trans_mean_m == pytest.approx(float(np.mean(0.1 * spans)), abs=1e-12)
    assert r.rot_max_rad == 0.0
    with pytest.raises(ModelError):
        rpe(Trajectory(st[:3], line[:3]), Trajectory(st[:3], line[:3]))  # 0.2 m of path
    with pytest.raises(ModelError):
        rpe(Trajectory(st, longer), Trajectory(st, line), delta_m=0.0)
