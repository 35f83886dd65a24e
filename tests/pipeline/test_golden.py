"""The golden field log (tests/data/golden, under 1 MB) gives fixed results through the
replay stages: message counts, observations per landmark, the faults it holds, and ranges and
bearings within tolerances of the truth."""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from hil.pipeline import truth
from hil_mocks.sim.field_world import parse_world
from logs import read_messages
from tests.pipeline.conftest import Replayed, replay

GOLDEN = Path(__file__).resolve().parents[1] / "data" / "golden" / "field_golden.mcap"


@pytest.fixture(scope="module")
def golden() -> Replayed:
    return replay(GOLDEN)


def test_the_golden_log_is_small_and_complete() -> None:
    assert GOLDEN.stat().st_size <= 1 << 20
    assert sum(1 for _ in read_messages([GOLDEN], topics=["/camera/image"])) == 41


def test_golden_counts(golden: Replayed) -> None:
    counts = Counter(m.topic for m in golden.messages)
    assert counts["/odometry/wheels"] == 779
    assert counts["/ptz/state"] == 79
    assert counts["/perception/landmarks"] == 38  # 41 frames: 2 corrupt, 1 before the head
    assert counts["/groundtruth/pose"] == 401
    per_id = Counter(o.true_id for m in golden.topic("/perception/landmarks")
                     for o in m.message.observations)
    assert per_id == {8: 16, 6: 7, 7: 4, 4: 1}
    assert golden.replay.fault_counts() == {
        "can_checksum_failures": 14, "can_counter_gaps": 23, "can_decode_errors": 0,
        "ptz_timeouts": 0, "ptz_garbled": 0, "ptz_failed_commands": 0,
        "camera_undecodable": 2, "frames_without_pointing": 1, "log_truncated": 0}
    f = golden.replay.faults
    assert f["odometry"]["frames"] == 874 and f["odometry"]["events"] == 779
    assert f["perception"]["detections"] == f["perception"]["observations"] == 28


def test_golden_observations_against_the_truth(golden: Replayed) -> None:
    meta = golden.replay.metadata
    world = parse_world(meta["world"])
    posts = {p.landmark_id: p.post for p in world.posts}
    views = {r.log_time_ns: truth.detections_view(r.decode())
             for r in read_messages([GOLDEN], topics=["/groundtruth/detections"])}
    dr, db = [], []
    for m in golden.topic("/perception/landmarks"):
        v = views[m.log_time_ns]
        c, s = math.cos(v["theta_rad"]), math.sin(v["theta_rad"])
        for o in m.message.observations:
            p = posts[o.true_id]
            dx, dy = p.x_m - v["x_m"], p.y_m - v["y_m"]
            x, y = c * dx + s * dy, -s * dx + c * dy
            dr.append(o.range_m - math.hypot(x, y))
            db.append((o.bearing_rad - math.atan2(y, x) + math.pi) % (2 * math.pi) - math.pi)
            sr, sb = np.sqrt(np.diag(np.array(o.covariance).reshape(2, 2)))
            assert abs(dr[-1]) < 4 * sr + 0.01 and abs(db[-1]) < 4 * sb + 0.002
    assert len(dr) == 28
    # every error inside 4 of its own standard deviations (above); in metres and degrees:
    # the median bearing error is the polled pan's timing bias (about 0.35 deg at 30 deg/s,
    # docs/pipeline.md), the largest a frame extrapolated past the last position (at 4 m)
    assert np.abs(dr).max() < 0.05 and np.median(np.degrees(np.abs(db))) < 0.4
    assert np.degrees(np.abs(db)).max() < 2.5
