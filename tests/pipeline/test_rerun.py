"""Rerun opens the field log for real: ``rerun mcap convert`` then ``rerun rrd stats`` list the
camera's EncodedImage and Pinhole components (from foxglove.CompressedImage and
foxglove.CameraCalibration), the truth's poses (InstancePoses3D from foxglove.PoseInFrame) and
landmark points (Points3D from foxglove.PointCloud). (The SLAM output's Transform3D etc. come
with the SLAM side.)"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from hil.commands.perceive import perceive_to_mcap
from tests.pipeline.conftest import FieldRun

RERUN = shutil.which("rerun", path=str(Path(sys.executable).parent))


def _components(mcap: Path, tmp_path: Path) -> dict[str, int]:
    assert RERUN is not None, "rerun-sdk is a dev dependency (pyproject.toml)"
    rrd = tmp_path / (mcap.stem + ".rrd")
    conv = subprocess.run([RERUN, "mcap", "convert", str(mcap), "-o", str(rrd)],
                          capture_output=True, text=True, timeout=300)
    assert conv.returncode == 0, conv.stderr[-2000:]
    stats = subprocess.run([RERUN, "rrd", "stats", str(rrd)], capture_output=True, text=True,
                           timeout=300)
    assert stats.returncode == 0, stats.stderr[-2000:]
    section = stats.stdout.split("Num chunks per component", 1)[1].split("\n\n", 1)[0]
    return {m.group(1): int(m.group(2))
            for m in re.finditer(r"^([A-Za-z0-9_.]+:[A-Za-z0-9_]+): (\d+)$", section, re.M)}


@pytest.mark.skipif(RERUN is None, reason="rerun-sdk not installed")
def test_rerun_converts_the_camera_and_the_truth(room_log: FieldRun, tmp_path: Path) -> None:
    c = _components(room_log.path, tmp_path)
    for name in ("EncodedImage:blob", "EncodedImage:media_type", "Pinhole:image_from_camera",
                 "Pinhole:resolution", "InstancePoses3D:translations", "Points3D:positions"):
        assert c.get(name, 0) >= 1, (name, sorted(c))


@pytest.mark.skipif(RERUN is None, reason="rerun-sdk not installed")
def test_rerun_converts_the_decoded_log(room_log: FieldRun, tmp_path: Path) -> None:
    decoded = tmp_path / "decoded.mcap"
    perceive_to_mcap(room_log.path, decoded)
    c = _components(decoded, tmp_path)
    assert c.get("InstancePoses3D:translations", 0) >= 1 and c.get("Points3D:positions", 0) >= 1
    assert "EncodedImage:blob" not in c  # the decoded log has no frames
