"""The replay stages (``hil perceive``): a field log through the unchanged drivers on the MCAP
replay backends and perception decodes as the robot did, with the pan at each frame's stamp
interpolated from the head's polled positions."""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from hil.cli import main
from hil.commands.perceive import perceive_to_mcap
from hil.pipeline import truth
from hil.pipeline.stages import FieldReplay, PipelineError
from hil_mocks.sim.field_world import parse_world
from logs import read_messages
from tests.pipeline.conftest import FieldRun, Replayed, replay

NS = 1_000_000_000


def _live(path: Path, topic: str) -> list[tuple[int, object]]:
    return [(r.log_time_ns, r.decode()) for r in read_messages([path], topics=[topic])]


def test_replay_decodes_exactly_as_live(room_log: FieldRun, room_replay: Replayed) -> None:
    """The drivers see the recorded inputs at the recorded instants: the decoded topics of
    the replay equal those the devices published live, message for message."""
    for topic in ("/odometry/wheels", "/ptz/state"):
        live = _live(room_log.path, topic)
        again = [(m.log_time_ns, m.message) for m in room_replay.topic(topic)]
        assert len(live) > 50 and again == live, topic
    f = room_replay.replay.faults
    assert f["ptz"]["tx_mismatches"] == 0 and f["ptz"]["timeouts"] == 0
    assert f["ptz"]["commands"] == sum(1 for _ in read_messages([room_log.path],
                                                                topics=["/ptz/commands"])) - 1
    assert f["log"] == {"status": "complete", "reason": ""}
    times = [m.log_time_ns for m in room_replay.messages]
    assert times == sorted(times)
    counts = Counter(m.topic for m in room_replay.messages)
    assert counts["/groundtruth/pose"] == sum(1 for _ in read_messages(
        [room_log.path], topics=["/groundtruth/pose"]))
    assert counts["/perception/landmarks"] == counts["/groundtruth/detections"] - 1  # frame 0:
    assert f["perception"]["frames_without_pointing"] == 1  # no position yet at t = 0


def test_a_frame_mid_sweep_gets_the_interpolated_pan(room_log: FieldRun,
                                                     room_replay: Replayed) -> None:
    views = {r.log_time_ns: truth.detections_view(r.decode())
             for r in read_messages([room_log.path], topics=["/groundtruth/detections"])}
    polled = [(r.publish_time_ns, r.decode().pan_rad)
              for r in read_messages([room_log.path], topics=["/ptz/state"])]
    stamps = np.array([t for t, _ in polled])
    pans = np.array([p for _, p in polled])
    stamps_sorted = sorted(views)
    rate = {t: (views[b]["pan_rad"] - views[a]["pan_rad"]) / ((b - a) / NS)
            for a, t, b in zip(stamps_sorted, stamps_sorted[1:], stamps_sorted[2:])}
    interp, held, n = [], [], 0
    for stamp, pan, _tilt, zoom, std in room_replay.replay.frame_pointing:
        if abs(rate.get(stamp, 0.0)) < math.radians(20):  # mid-sweep only (30 deg/s)
            continue
        true_pan = views[stamp]["pan_rad"]
        k = int(np.searchsorted(stamps, stamp, side="right")) - 1
        if k + 1 >= len(stamps):
            continue  # after the last position (extrapolated at the end of the log)
        interp.append(abs(pan - true_pan))
        held.append(abs(pans[k] - true_pan))
        assert stamps[k] < stamp < stamps[k + 1]  # between two polled positions
        assert zoom == 1.0 and std > math.radians(0.2)  # |rate| x the stamps' uncertainty
        n += 1
    interp_deg, held_deg = np.degrees(interp), np.degrees(held)
    assert n >= 30
    # interpolated: within half a degree (the polled stamps' own timing, ~7 ms at 30 deg/s);
    # the last polled position instead is off by up to the 100 ms poll period's 3 degrees
    assert np.percentile(interp_deg, 95) < 0.5 and interp_deg.max() < 0.8
    assert np.median(held_deg) > 4 * np.median(interp_deg) and np.median(held_deg) > 1.0


def _truth_errors(path: Path, r: Replayed) -> tuple[np.ndarray, np.ndarray, np.ndarray, Counter]:
    world = parse_world(r.replay.metadata["world"])
    posts = {p.landmark_id: p.post for p in world.posts}
    views = {rec.log_time_ns: truth.detections_view(rec.decode())
             for rec in read_messages([path], topics=["/groundtruth/detections"])}
    dr, db, nis = [], [], []
    ids: Counter[int | None] = Counter()
    for m in r.topic("/perception/landmarks"):
        v = views[m.log_time_ns]
        c, s = math.cos(v["theta_rad"]), math.sin(v["theta_rad"])
        for o in m.message.observations:
            ids[o.true_id] += 1
            if o.true_id is None or o.true_id < 0:
                continue
            p = posts[o.true_id]
            dx, dy = p.x_m - v["x_m"], p.y_m - v["y_m"]
            x, y = c * dx + s * dy, -s * dx + c * dy
            e = np.array([o.range_m - math.hypot(x, y),
                          (o.bearing_rad - math.atan2(y, x) + math.pi) % (2 * math.pi) - math.pi])
            dr.append(e[0])
            db.append(e[1])
            nis.append(float(e @ np.linalg.solve(np.array(o.covariance).reshape(2, 2), e)))
    return np.array(dr), np.array(db), np.array(nis), ids


def test_observations_match_the_truth(room_log: FieldRun, room_replay: Replayed) -> None:
    dr, db, nis, ids = _truth_errors(room_log.path, room_replay)
    assert len(dr) >= 100 and set(ids) <= {1, 2, 3, 4, 5, 6, 7, 8, 100, -1}
    assert ids[-1] == 0  # no detection the truth does not show
    assert abs(dr.mean()) < 0.02 and dr.std() < 0.03 and abs(dr).max() < 0.1
    assert abs(np.degrees(db.mean())) < 0.2 and np.degrees(db.std()) < 0.5
    # the covariance is in the right range: most errors inside the 95 % chi-square(2) bound
    assert np.mean(nis < 5.99) > 0.85


def test_a_decoded_log_passes_through(tmp_path: Path, room_log: FieldRun,
                                      room_replay: Replayed) -> None:
    decoded = tmp_path / "decoded.mcap"
    perceive_to_mcap(room_log.path, decoded)
    again = replay(decoded)
    r = again.replay
    assert not (r.decode_odometry or r.decode_ptz or r.decode_camera)
    assert r.passthrough == {"/odometry/wheels", "/ptz/state", "/perception/landmarks"}
    for topic in ("/odometry/wheels", "/perception/landmarks", "/groundtruth/pose"):
        a = [(m.log_time_ns, m.message) for m in room_replay.topic(topic)]
        b = [(m.log_time_ns, m.message) for m in again.topic(topic)]
        assert a == b and a, topic


def test_hil_perceive_writes_the_decoded_topics(tmp_path: Path, room_log: FieldRun,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    out, out2 = tmp_path / "d.mcap", tmp_path / "d2.mcap"
    assert main(["perceive", str(room_log.path), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "odometry" in text and '"ptz_timeouts": 0' in text and f"wrote {out}" in text
    assert main(["perceive", str(room_log.path), "-o", str(out2)]) == 0
    assert out.read_bytes() == out2.read_bytes()  # the same log gives the same file
    with open(out, "rb") as f:
        reader = make_reader(f)
        topics = Counter(ch.topic for _, ch, _ in reader.iter_messages())
        meta = {m.name: m.metadata for m in reader.iter_metadata()}["hil.recorder"]
    assert meta["kind"] == "decoded" and meta["source"] == room_log.path.name
    assert {"/odometry/wheels", "/ptz/state", "/perception/landmarks", "/groundtruth/pose",
            "/groundtruth/landmarks", "/diagnostics"} <= set(topics)
    assert "/can/rx" not in topics and "/camera/image" not in topics
    last = list(read_messages([out], topics=["/diagnostics"]))[-1].decode()
    report = json.loads(last.message)
    assert report["faults"]["can_checksum_failures"] == 0
    assert report["stages"]["odometry"]["events"] == topics["/odometry/wheels"]
    assert main(["perceive", str(room_log.path), "-o", str(room_log.path), "--force"]) == 2
    assert "is the input file" in capsys.readouterr().err


def test_a_log_without_inputs_is_refused(tmp_path: Path) -> None:
    from logs import Recorder
    from logs.schemas import UltrasoundRange

    p = tmp_path / "r.mcap"
    with Recorder(p, mode="offline") as rec:
        rec.write("/ultrasound/range", UltrasoundRange(1, 1.0), log_time_ns=1)
    with pytest.raises(PipelineError, match="nothing to decode"):
        FieldReplay(p)
