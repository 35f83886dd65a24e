"""The field simulator (``hil simulate``): a sensor-level log through the real devices, drivers
and recorder; offline it is byte-reproducible for a seed."""

from __future__ import annotations

import math
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader

from hil.cli import main
from hil.head_sweep import parse_command
from hil.pipeline import truth
from hil.pipeline.field import EPOCH_NS
from hil_mocks.sim.field_world import builtin_world
from logs import read_messages
from tests.pipeline.conftest import ROOM_SECONDS, FieldRun, replay, simulate

NS = 1_000_000_000


def test_two_offline_runs_with_one_seed_give_identical_files(tmp_path: Path) -> None:
    room = builtin_world("room")
    a = simulate(room, tmp_path / "a.mcap", seconds=2.0, seed=4).path
    b = simulate(room, tmp_path / "b.mcap", seconds=2.0, seed=4).path
    c = simulate(room, tmp_path / "c.mcap", seconds=2.0, seed=5).path
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != c.read_bytes()  # the seed draws the camera's noise
    images = [r.decode().data for r in read_messages([a], topics=["/camera/image"])]
    other = [r.decode().data for r in read_messages([c], topics=["/camera/image"])]
    assert len(images) == len(other) == 31 and images[0] != other[0]


def test_the_field_log_holds_the_sensors_and_the_truth(room_log: FieldRun) -> None:
    path = room_log.path
    counts: Counter[str] = Counter()
    with open(path, "rb") as f:  # the official reader, through the summary
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        for _, channel, _ in reader.iter_messages():
            counts[channel.topic] += 1
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    secs = ROOM_SECONDS
    # encoder board: ENCODER_TICKS every 10 ms + ENCODER_STATUS every 100 ms (+ the few ticks
    # of the PTZ head's stop at shutdown)
    assert 110 * secs <= counts["/can/rx"] <= 110 * secs + 5
    assert 100 * secs <= counts["/odometry/wheels"] <= 100 * secs + 5
    assert counts["/camera/image"] == counts["/groundtruth/detections"] == 15 * secs + 1
    assert counts["/camera/calibration"] == 1 and counts["/groundtruth/landmarks"] == 1
    assert 50 * secs <= counts["/groundtruth/pose"] <= 50 * secs + 3
    assert counts["/ultrasound/range"] == 10 * secs
    assert 9 * secs <= counts["/ptz/state"] <= 10 * secs + 1  # polled at 10 Hz
    assert counts["/ptz/serial/tx"] > 0 and counts["/ptz/serial/rx"] > 0
    assert counts["/diagnostics"] == secs + 1
    m = meta["hil.recorder"]
    assert m["kind"] == "field" and m["world_name"] == "room" and m["seed"] == "0"
    assert m["world"] == builtin_world("room").text
    first = next(iter(read_messages([path], topics=["/camera/image"])))
    assert first.log_time_ns == EPOCH_NS
    img = cv2.imdecode(np.frombuffer(first.decode().data, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (480, 640, 3)
    cmds = [parse_command(r.decode().message) for r in read_messages([path],
                                                                         topics=["/ptz/commands"])]
    assert cmds[0] == ("move_to", {"pan_rad": math.radians(-70.0), "tilt_rad": 0.0,
                                   "zoom_ratio": 1.0, "speed_rad_s": math.radians(30.0)})
    assert cmds[-1] == ("shutdown", {})
    # the truth: landmarks as the world has them, the pose along the route
    lms = truth.parse_landmarks(next(iter(read_messages(
        [path], topics=["/groundtruth/landmarks"]))).decode())
    assert sorted(lms) == [1, 2, 3, 4, 5, 6, 7, 8, 100]
    assert (lms[100].kind, lms[100].colour, lms[4].marker_id) == ("blob", "yellow", 4)
    poses = [r.decode().pose.position for r in read_messages([path],
                                                              topics=["/groundtruth/pose"])]
    assert math.isclose(poses[-1].x, 2.0 + 0.3 * secs, abs_tol=0.05)  # 0.3 m/s along +x
    # serial ports and the CAN channel are named by the config, not by per-run paths
    chunk = next(iter(read_messages([path], topics=["/ptz/serial/tx"]))).decode()
    can = next(iter(read_messages([path], topics=["/can/rx"]))).decode()
    assert chunk.port.startswith("sim:pty/") and can.channel == "sim:virtual"
    health = room_log.summary.health
    assert health["ptz"]["timeouts"] == 0 and health["encoders"]["checksum_failures"] == 0


def test_the_truth_of_a_frame_is_what_was_drawn(room_log: FieldRun) -> None:
    dets = [r.decode() for r in read_messages([room_log.path],
                                              topics=["/groundtruth/detections"])]
    seen: Counter[int] = Counter()
    for d in dets:
        markers, posts = truth.parse_detections(d)
        view = truth.detections_view(d)
        assert set(view) == {"x_m", "y_m", "theta_rad", "pan_rad", "tilt_rad", "zoom"}
        for m in markers:
            seen[m.landmark_id] += 1
            assert m.landmark_id == m.marker_id and len(m.corners_px) == 4
        assert {p.landmark_id for p in posts} >= {m.landmark_id for m in markers}
    assert set(seen) <= {1, 2, 3, 4, 5, 6, 7, 8} and len(seen) >= 3


def test_hil_simulate_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "f.mcap"
    assert main(["simulate", "--world", "room", "--duration", "1", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "world room, seed 0, 1.0 s simulated" in text and f"wrote {out}" in text
    assert main(["simulate", "--world", "room", "--duration", "1", "-o", str(out)]) == 2
    assert "exists (use --force" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("[route]\nwaypoints = [[1, 2, -1]]\n")
    assert main(["simulate", "--world", str(bad), "-o", str(tmp_path / "g.mcap")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"hil: error: {bad}: route.waypoints[0]: speed must be > 0")
    assert not (tmp_path / "g.mcap").exists()
    assert main(["simulate", "--world", "moon", "-o", str(tmp_path / "g.mcap")]) == 2


def test_hil_simulate_with_writes_failing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                          capsys: pytest.CaptureFixture[str],
                                          caplog: pytest.LogCaptureFixture) -> None:
    """A disk that fills: every write of /ultrasound/range fails. One warning line per topic
    and 10 s (it was a traceback per message: 1198 on a full disk), exit 2, no output file
    (it was 'wrote OUT', exit 0, the ranges missing)."""
    from logs import Recorder
    from logs.errors import RecorderError

    write = Recorder.write

    def failing(self: Recorder, topic: str, message: object, **kw: object) -> None:
        if topic == "/ultrasound/range":
            raise RecorderError("write failed: [Errno 28] No space left on device")
        write(self, topic, message, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(Recorder, "write", failing)
    out = tmp_path / "f.mcap"
    assert main(["simulate", "--world", "room", "--duration", "1", "-o", str(out)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert not [r for r in caplog.records if r.exc_info]  # no traceback logged
    warned = [r.getMessage() for r in caplog.records if "cannot write" in r.getMessage()]
    assert len(warned) == 1 and "/ultrasound/range (1 write errors so far)" in warned[0]
    assert err[-1].startswith(f"hil: error: {out}: ") and "messages could not be written" \
        in err[-1]
    lost = int(err[-1].removeprefix(f"hil: error: {out}: ").split()[0])
    assert lost >= 9  # the ranges: 10 Hz for 1 s
    assert not out.exists() and not list(tmp_path.glob(".f.mcap*"))


def test_realtime_run_on_the_wall_clock(tmp_path: Path) -> None:
    out = tmp_path / "rt.mcap"
    proc = subprocess.run([sys.executable, "-m", "hil.cli", "simulate", "--world", "room",
                           "--duration", "2", "--realtime", "-o", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    counts = Counter(r.topic for r in read_messages([out]))
    # real time on a shared machine: counts are not exact; the devices all ran
    assert counts["/can/rx"] >= 100 and counts["/camera/image"] >= 10
    assert counts["/ptz/state"] >= 5 and counts["/groundtruth/pose"] >= 50
    first = min(r.log_time_ns for r in read_messages([out], topics=["/can/rx"]))
    assert abs(first / NS - time.time()) < 120  # the wall clock, not 2026-01-01
    # the stages use the live driver's /ptz/state of a real-time log (its poll instants cannot
    # be replayed), and decode the rest
    r = replay(out)
    assert r.replay.decode_odometry and r.replay.decode_camera and not r.replay.decode_ptz
    assert [m.message for m in r.topic("/ptz/state")] == [
        m.decode() for m in read_messages([out], topics=["/ptz/state"])]
    assert len(r.topic("/odometry/wheels")) == counts["/odometry/wheels"]


def test_hil_record_with_the_simulated_camera(tmp_path: Path) -> None:
    """``[camera] source = "sim:render"`` in ``hil record``: frames rendered from the simulated
    robot and head (a bare room of the [sim] world: no posts), their truth beside them."""
    cfg = tmp_path / "rec.toml"
    cfg.write_text('[ptz]\nport = "sim:pty"\n[camera]\nsource = "sim:render"\nfps = 10\n')
    out = tmp_path / "rec.mcap"
    proc = subprocess.run([sys.executable, "-m", "hil.cli", "record", "--config", str(cfg),
                           "--duration", "2", "-o", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    counts = Counter(r.topic for r in read_messages([out]))
    assert counts["/camera/image"] >= 8 and counts["/camera/calibration"] == 1
    assert counts["/groundtruth/detections"] == counts["/camera/image"]
    cal = next(iter(read_messages([out], topics=["/camera/calibration"]))).decode()
    assert (cal.width, cal.height) == (640, 480)  # the renderer's default camera
    image = next(iter(read_messages([out], topics=["/camera/image"]))).decode()
    img = cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (480, 640, 3)
