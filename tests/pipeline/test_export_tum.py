"""``hil export tum``: the TUM trajectory format exactly as evo reads it, checked with evo
itself (its reader and ``evo_ape``): a trajectory shifted by a known offset has an ATE of that
offset."""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from hil.cli import main
from hil.pipeline import truth
from hil.pipeline.tum import seconds
from logs import Recorder
from logs.schemas import UltrasoundRange

T0 = 1_767_225_600_123_456_789
OFFSET = (0.3, -0.4, 0.0)  # 0.5 m


def _log(path: Path, n: int = 200) -> list[tuple[int, float, float, float]]:
    poses = []
    with Recorder(path, mode="offline") as rec:
        for i in range(n):
            t = T0 + i * 20_000_001  # odd nanoseconds: the export must keep them
            th = 0.01 * i
            x, y = 2.0 * math.cos(th) + 0.001 * i, 1.5 * math.sin(th)
            poses.append((t, x, y, th))
            rec.write(truth.POSE_TOPIC, truth.pose_message(t, x, y, th), log_time_ns=t)
            rec.write("/slam/pose", truth.pose_message(t, x + OFFSET[0], y + OFFSET[1], th),
                      log_time_ns=t)
        rec.write("/ultrasound/range", UltrasoundRange(T0, 1.0), log_time_ns=T0)
    return poses


def test_the_file_is_evo_s_tum_format(tmp_path: Path) -> None:
    log = tmp_path / "run.mcap"
    poses = _log(log)
    out = tmp_path / "truth.txt"
    assert main(["export", "tum", str(log), "--topic", "/groundtruth/pose", "-o", str(out)]) == 0
    lines = out.read_text().splitlines()
    assert lines[0] == "# timestamp tx ty tz qx qy qz qw" and len(lines) == 201
    assert all(not line.startswith("#") for line in lines[1:])
    first = lines[1].split(" ")
    assert len(first) == 8 and first[0] == "1767225600.123456789"
    t, x, y, th = poses[7]
    fields = lines[8].split(" ")
    assert fields[0] == seconds(t) and float(fields[1]) == x and float(fields[2]) == y
    assert float(fields[6]) == math.sin(th / 2) and float(fields[7]) == math.cos(th / 2)
    from evo.tools import file_interface

    traj = file_interface.read_tum_trajectory_file(str(out))
    assert traj.num_poses == 200
    assert traj.timestamps[1] - traj.timestamps[0] == pytest.approx(0.020000001, abs=1e-6)
    assert traj.positions_xyz[7][0] == x


def test_evo_ape_gives_the_known_offset(tmp_path: Path) -> None:
    log = tmp_path / "run.mcap"
    _log(log)
    gt, est = tmp_path / "gt.txt", tmp_path / "est.txt"
    assert main(["export", "tum", str(log), "--topic", "/groundtruth/pose", "-o", str(gt)]) == 0
    assert main(["export", "tum", str(log), "-o", str(est)]) == 0  # default /slam/pose
    evo_ape = shutil.which("evo_ape", path=str(Path(sys.executable).parent))
    assert evo_ape is not None
    env = {**os.environ, "HOME": str(tmp_path)}  # evo keeps its settings in ~/.evo
    proc = subprocess.run([evo_ape, "tum", str(gt), str(est), "--no_warnings"],
                          capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 0, proc.stderr
    rmse = float(re.search(r"rmse\s+([0-9.eE+-]+)", proc.stdout).group(1))  # type: ignore
    assert rmse == pytest.approx(math.hypot(*OFFSET), abs=1e-9)
    aligned = subprocess.run([evo_ape, "tum", str(gt), str(est), "--align", "--no_warnings"],
                             capture_output=True, text=True, timeout=120, env=env)
    assert float(re.search(r"rmse\s+([0-9.eE+-]+)", aligned.stdout).group(1)) < 1e-6  # type: ignore


def test_export_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "run.mcap"
    _log(log, 3)
    assert main(["export", "tum", str(log), "--topic", "/nope", "-o", str(tmp_path / "a")]) == 2
    assert "no messages on /nope" in capsys.readouterr().err
    assert not (tmp_path / "a").exists()
    assert main(["export", "tum", str(log), "--topic", "/ultrasound/range",
                 "-o", str(tmp_path / "a")]) == 2
    assert "carries hil.UltrasoundRange" in capsys.readouterr().err
    assert main(["export", "tum", str(log), "-o", str(log), "--force"]) == 2
    assert "is the input file" in capsys.readouterr().err


def test_poses_evo_cannot_use_are_left_out_and_counted(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A NaN position, an unset (zero) orientation, a stamp repeated and one going back: evo's
    check refuses such a file (they were written as they came); left out, counted, and what
    is written passes evo's check. Nothing usable: one error line, no file."""
    from evo.tools import file_interface
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame

    def pose(t: int, x: float, w: float = 1.0) -> PoseInFrame:
        p = PoseInFrame(frame_id="map")
        p.timestamp.FromNanoseconds(t)
        p.pose.position.x = x
        p.pose.orientation.w = w
        return p

    log = tmp_path / "odd.mcap"
    ms = 1_000_000
    stamps = [T0, T0 + 10 * ms, T0 + 20 * ms, T0 + 30 * ms, T0 + 30 * ms, T0 + 5 * ms,
              T0 + 40 * ms]
    values = [(0.0, 1.0), (1.0, 1.0), (math.nan, 1.0), (3.0, 0.0), (4.0, 1.0), (5.0, 1.0),
              (6.0, 1.0)]
    with Recorder(log, mode="offline") as rec:
        for i, (t, (x, w)) in enumerate(zip(stamps, values, strict=True)):
            rec.write("/slam/pose", pose(t, x, w), log_time_ns=T0 + i)
    out = tmp_path / "odd.txt"
    assert main(["export", "tum", str(log), "-o", str(out)]) == 0
    cap = capsys.readouterr()
    assert "4 poses of /slam/pose" in cap.out
    assert cap.err.strip() == (
        "hil export tum: warning: left out 3 poses: 1 non-finite position or orientation, "
        "1 orientation not a unit quaternion, 1 stamp not after the previous pose")
    assert [float(line.split()[1]) for line in out.read_text().splitlines()[1:]] == \
        [0.0, 1.0, 4.0, 6.0]
    ok, details = file_interface.read_tum_trajectory_file(str(out)).check()
    assert ok, details
    bad = tmp_path / "bad.mcap"
    with Recorder(bad, mode="offline") as rec:
        rec.write("/slam/pose", pose(T0, math.inf), log_time_ns=T0)
    assert main(["export", "tum", str(bad), "-o", str(tmp_path / "b.txt")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"hil: error: {bad}: no pose on /slam/pose evo could use "
                   "(1 non-finite position or orientation)"]
    assert not (tmp_path / "b.txt").exists()
