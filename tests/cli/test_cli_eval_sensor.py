"""``hil eval paper --sensor``: the shipped sensor file, a bad one, and a tiny camera run."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hil.cli import main
from hil.eval_paper import SENSOR_DIR, read_sensor
from slam.errors import SlamError
from slam.sim.camera import CameraSensor


def test_the_shipped_sensor_file() -> None:
    assert (SENSOR_DIR / "camera.toml").is_file()
    assert read_sensor("camera") == CameraSensor()


def test_a_bad_sensor_file_is_one_typed_error(tmp_path: Path) -> None:
    with pytest.raises(SlamError, match="shipped: camera"):
        read_sensor("nope")
    bad = tmp_path / "s.toml"
    bad.write_text("[lidar]\n")
    with pytest.raises(SlamError, match="no \\[camera\\] table"):
        read_sensor(str(bad))


def test_bad_sensor_on_the_command_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["eval", "paper", "--runs", "1", "--route-waypoints", "2", "--noise", "low",
                 "--methods", "known", "--workers", "0", "--sensor", "nope", "-o",
                 str(tmp_path / "o")])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--sensor nope" in err[0]


def test_a_camera_run_reports_per_scan_and_windowed(tmp_path: Path) -> None:
    out = tmp_path / "cam"
    assert main(["eval", "paper", "--runs", "1", "--route-waypoints", "3", "--noise", "low",
                 "--methods", "known,lsda,lsda+window", "--workers", "0", "--sensor", "camera",
                 "-o", str(out)]) == 0
    report = (out / "report.md").read_text()
    assert "## Camera sensor: per scan and windowed association" in report
    cam = json.loads((out / "results.json").read_text())["camera"]["low"]
    # both filters (the default): the library's default (fej) under the method's name, the
    # other one named
    assert set(cam) == {"known", "lsda", "lsda+window", "known (standard)", "lsda (standard)",
                        "lsda+window (standard)"}
    assert cam["known"]["fp"] == 0 and cam["known"]["observations"] > 0
    assert cam["lsda (standard)"]["observations"] == cam["lsda"]["observations"]
    assert cam["lsda+window"]["decisions"] < cam["lsda"]["decisions"]
    assert cam["lsda+window"]["own_method_fraction"] >= 0.95
    assert cam["lsda"]["observations"] == cam["lsda+window"]["observations"]


def test_a_route_that_goes_nowhere_is_one_line_exit_2(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A waypoint file whose only waypoint is within reach of the start pose: no scan; the
    run scored nothing (NEES nan) with exit 0 before. Nothing is written."""
    wp = tmp_path / "wp.csv"
    wp.write_text("x,y\n0.3,0.2\n")
    code = main(["eval", "paper", "--runs", "1", "--noise", "low", "--methods", "known",
                 "--workers", "0", "--waypoints", str(wp), "-o", str(tmp_path / "o")])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "the route ends where it starts" in err[0]
    assert not (tmp_path / "o").exists()
