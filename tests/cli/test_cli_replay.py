"""`hil replay`: SLAM over the odometry and landmark topics of a log (hil/stream.py), checked
against the log's own truth; byte-reproducible output; the log's faults counted, not fatal.

The log is synthetic, in the stream's topic contract: a differential-drive robot on a loop
among landmarks, wheel-odometry increments with noise and their covariance at 20 Hz,
range-bearing observations of the landmarks within 8 m and 60 deg either side with true ids at
5 Hz (logged 30 ms after their stamp, as a perception pipeline would), the true pose at 20 Hz.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.timestamp_pb2 import Timestamp
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from hil.cli import main
from hil.commands.replay import Pacer, replay
from hil.stream import (
    MAX_PLAUSIBLE_M,
    StreamCounts,
    _stamp,
    observation_set,
    odometry_step,
    read_steps,
)
from logs import Recorder, read_messages
from logs.schemas import CanFrame, LandmarkObservation, LandmarkObservations, WheelOdometry
from slam.runner import MotionStep, ObservationSet

T0_NS = 1_767_225_600_000_000_000
ODOM_DT_NS = 50_000_000
OBS_EVERY = 4
R = np.diag([0.05**2, math.radians(1.0) ** 2])
#: per-increment noise: 2 % of the 5 cm step along, 1 cm across, 0.2 deg of heading
Q = np.diag([0.002**2, 0.001**2, math.radians(0.2) ** 2])


def landmarks() -> np.ndarray:
    rng = np.random.default_rng(7)
    ang = np.linspace(0, 2 * math.pi, 24, endpoint=False)
    rad = np.where(np.arange(24) % 2 == 0, 6.0, 14.0) + rng.uniform(-1, 1, 24)
    return np.column_stack((rad * np.cos(ang), rad * np.sin(ang)))


def _pose_msg(t_ns: int, pose: np.ndarray) -> PoseInFrame:
    th = float(pose[2])
    return PoseInFrame(
        timestamp=Timestamp(seconds=t_ns // 1_000_000_000, nanos=t_ns % 1_000_000_000),
        frame_id="map",
        pose=Pose(position=Vector3(x=float(pose[0]), y=float(pose[1]), z=0.0),
                  orientation=Quaternion(x=0.0, y=0.0, z=math.sin(th / 2), w=math.cos(th / 2))),
    )


def write_log(path: Path, *, seed: int = 0, seconds: float = 40.0, truth: bool = True,
              ids: bool = True, bad_observation: bool = False, late: bool = False) -> None:
    """Write the log to ``path``. ``bad_observation``: one observation with a NaN range and
    one with a zero covariance (to be left out and counted); ``late``: one observation set
    logged 2.5 s after its stamp (beyond the reorder window: dropped and counted)."""
    rng = np.random.default_rng(seed)
    lms = landmarks()
    pose = np.array([10.0, 0.0, math.pi / 2])
    v, w = 1.0, 0.1  # a circle of 10 m radius about the origin
    dt = ODOM_DT_NS / 1e9
    steps = int(seconds / dt)
    lq = np.linalg.cholesky(Q)
    lr = np.linalg.cholesky(R)
    with Recorder(path, mode="offline", overwrite=True) as rec:
        if truth:
            rec.write("/groundtruth/pose", _pose_msg(T0_NS, pose), log_time_ns=T0_NS)
        for k in range(1, steps + 1):
            t_ns = T0_NS + k * ODOM_DT_NS
            a = w * dt
            fwd, left = v * dt * math.sin(a) / a, v * dt * (1 - math.cos(a)) / a
            inc = np.array([fwd, left, a])
            c, s = math.cos(pose[2]), math.sin(pose[2])
            pose = np.array([pose[0] + c * fwd - s * left, pose[1] + s * fwd + c * left,
                             math.atan2(math.sin(pose[2] + a), math.cos(pose[2] + a))])
            noisy = inc + lq @ rng.standard_normal(3)
            rec.write("/odometry/wheels", WheelOdometry(
                stamp_ns=t_ns, v_mps=v, omega_radps=w, dx_m=float(noisy[0]),
                dy_m=float(noisy[1]), dtheta_rad=float(noisy[2]),
                covariance=tuple(float(x) for x in Q.ravel())), log_time_ns=t_ns)
            if truth:
                rec.write("/groundtruth/pose", _pose_msg(t_ns, pose), log_time_ns=t_ns)
            if k % OBS_EVERY:
                continue
            d = lms - pose[:2]
            rng_m = np.hypot(d[:, 0], d[:, 1])
            bearing = np.arctan2(d[:, 1], d[:, 0]) - pose[2]
            bearing = np.arctan2(np.sin(bearing), np.cos(bearing))
            seen = np.flatnonzero((rng_m < 8.0) & (np.abs(bearing) < math.radians(60)))
            obs = []
            for j in seen:
                z = np.array([rng_m[j], bearing[j]]) + lr @ rng.standard_normal(2)
                obs.append(LandmarkObservation(
                    range_m=float(z[0]), bearing_rad=float(z[1]),
                    covariance=tuple(float(x) for x in R.ravel()),
                    true_id=int(j) if ids else None))
            if bad_observation and k == 8 * OBS_EVERY:
                obs.append(LandmarkObservation(range_m=float("nan"), bearing_rad=0.1,
                                               covariance=tuple(float(x) for x in R.ravel())))
                obs.append(LandmarkObservation(range_m=3.0, bearing_rad=0.1))
            # the perception's latency: observations are logged 30 ms after their stamp
            delay_ns = 2_500_000_000 if late and k == 12 * OBS_EVERY else 30_000_000
            rec.write("/perception/landmarks", LandmarkObservations(stamp_ns=t_ns,
                                                                    observations=tuple(obs)),
                      log_time_ns=t_ns + delay_ns)


@pytest.fixture(scope="module")
def log_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("replay") / "loop.mcap"
    write_log(path, bad_observation=True)
    return path


def _topics(path: Path) -> list[str]:
    with path.open("rb") as f:
        return [ch.topic for _, ch, _ in make_reader(f).iter_messages()]


def test_replay_known_is_exact_and_close_to_the_truth(log_path: Path, tmp_path: Path) -> None:
    out = tmp_path / "out.mcap"
    # the standard filter, where the 0.5 m below was measured (FEJ: 0.755 m on this log, its
    # map inside its covariance too: tests/cli/test_cli_replay_filter.py)
    res = replay(log_path, out, da="known", max_range_m=8.0, fov_deg=120.0, management=True,
                 jacobians="standard")
    score, log = res["_score"], res["_log"]
    n_sets = 40 * 20 // OBS_EVERY
    assert score.decisions == n_sets == res["stream"]["observation_sets"]
    assert res["stream"]["odometry"] == 800 and log.motion_steps == 800
    # two observations left out, by reason; the rest all associated right
    assert res["stream"]["dropped"] == {"observation: covariance not positive definite": 1,
                                        "observation: non-finite range or bearing": 1}
    assert score.association["fp"] == 0 and score.association["false_new"] == 0
    assert score.association["tp"] + score.association["tn"] == res["stream"]["observations"]
    assert score.duplicates == 0
    # the landmarks seen: each one once in the map, within its own covariance of the truth
    # (the map is in the truth's frame: the first pose is the true one, anchored)
    truth_lms = landmarks()
    assert sorted(log.landmark_owner.tolist()) == sorted(set(log.landmark_owner.tolist()))
    e = log.landmarks - truth_lms[log.landmark_owner]
    nees = np.einsum("ni,nij,nj->n", e, np.linalg.inv(log.landmark_covs), e)
    assert float(nees.max()) < 13.8155  # chi2(2, 0.999)
    assert float(np.hypot(*e.T).max()) < 0.5
    assert score.ate_aligned.rmse_m < 0.2 and score.ate_aligned.aligned
    assert not score.ate_unaligned.aligned and score.ate_unaligned.rmse_m < 0.5
    assert score.ate_aligned.n == n_sets and score.ate_aligned.unmatched == 0
    # consistent: the NIS is chi-square (mean NIS / dof about 1)
    assert 0.7 < score.nis_joint.mean_per_dof < 1.3 and score.nis_joint.inside > 0.9
    assert 0.7 < score.nis_pairs.mean_per_dof < 1.3
    topics = _topics(out)
    for topic in ("/slam/pose", "/slam/associations", "/tf",
                  "/slam/pose_covariance", "/perception/landmarks", "/groundtruth/pose"):
        assert topics.count(topic) == n_sets, topic
    # the map, its points and the path: at every decision here (5 Hz, the map's rate), and
    # the final map once more at the end
    for topic in ("/slam/map", "/slam/landmark_points", "/slam/path"):
        assert topics.count(topic) == n_sets + 1, topic
    assert topics.count("/diagnostics") == 1  # the stream's counts (hil.slam) at the end
    cloud = [r.decode() for r in read_messages([out], topics=["/slam/landmark_points"])][-1]
    xyz = np.frombuffer(cloud.data, dtype=np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                                                    ("id", "<u4")]))
    np.testing.assert_allclose(np.column_stack((xyz["x"], xyz["y"])), log.landmarks, atol=1e-5)
    assert xyz["id"].tolist() == log.landmark_ids.tolist()
    assoc = [r.decode() for r in read_messages([out], topics=["/slam/associations"])]
    assert sum(len(a.pairs) for a in assoc) == score.association["tp"]
    assert {p.landmark_id for a in assoc for p in a.pairs} <= set(log.landmark_ids.tolist())
    poses = [r.decode() for r in read_messages([out], topics=["/slam/pose"])]
    got = np.array([[p.pose.position.x, p.pose.position.y] for p in poses])
    np.testing.assert_allclose(got, log.poses()[:, :2], rtol=0, atol=1e-9)


@pytest.mark.parametrize("da", ["nn", "jcbb", "lsda"])
def test_replay_methods_without_true_ids_in_the_decisions(
    log_path: Path, tmp_path: Path, da: str
) -> None:
    res = replay(log_path, tmp_path / "out.mcap", da=da, max_range_m=8.0, fov_deg=120.0,
                 management=True)
    score = res["_score"]
    assert score.association["fp"] == 0 and score.duplicates == 0
    assert score.association["tp"] >= 0.99 * (res["stream"]["observations"] - 17)
    assert score.ate_aligned.rmse_m < 0.2


def test_two_replays_write_identical_files(log_path: Path, tmp_path: Path) -> None:
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    for out in (a, b):
        assert main(["replay", str(log_path), "--da", "lsda", "-o", str(out), "--manage",
                     "--max-range-m", "8", "--fov-deg", "120"]) == 0
    assert a.read_bytes() == b.read_bytes()


def test_replay_cli_report_and_the_output_rule(
    log_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, rep = tmp_path / "out.mcap", tmp_path / "rep"
    assert main(["replay", str(log_path), "--da", "nn", "-o", str(out), "--report", str(rep)]) == 0
    stdout = capsys.readouterr().out
    assert "200 decisions (nn)" in stdout and "ATE" in stdout
    results = json.loads((rep / "results.json").read_text())
    assert results["method"] == "nn" and results["field_of_view"] is None
    assert results["management"] is None  # off unless --manage
    assert results["score"]["association"]["fp"] == 0
    assert results["stream"]["observation_sets"] == 200
    assert "ATE" in (rep / "report.md").read_text()
    before = out.read_bytes()
    assert main(["replay", str(log_path), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "exists" in err[0] and "--force" in err[0]
    assert out.read_bytes() == before
    assert main(["replay", str(log_path), "-o", str(log_path), "--force"]) == 2
    assert "is the input file" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["replay", str(log_path), "--fast", "--rate", "2", "-o", str(out)])
    assert exc.value.code == 2


def test_a_log_with_raw_topics_only_is_refused_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    raw = tmp_path / "raw.mcap"
    with Recorder(raw, mode="offline") as rec:
        rec.write("/can/rx", CanFrame(0x123, b"\x01\x02", dlc=2), log_time_ns=T0_NS)
    out = tmp_path / "out.mcap"
    assert main(["replay", str(raw), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1  # odometry could be decoded (/can/rx), there is nothing to perceive
    assert "no /perception/landmarks (or /camera/image to perceive) topic" in err[0]
    assert "/odometry/wheels" not in err[0] and "topics: /can/rx" in err[0]
    assert not out.exists()
    only_odom = tmp_path / "odom.mcap"
    with Recorder(only_odom, mode="offline") as rec:
        rec.write("/odometry/wheels", WheelOdometry(T0_NS), log_time_ns=T0_NS)
    assert main(["replay", str(only_odom), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "no /perception/landmarks (or /camera/image to perceive) topic" in err
    assert "no /odometry/wheels" not in err


@pytest.mark.parametrize("command", ["replay", "perceive"])
def test_an_input_that_is_no_log_is_named_in_one_line(
    command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "empty.mcap").write_bytes(b"")
    (tmp_path / "text.mcap").write_text("hello\n")
    cases = {"missing.mcap": "no such file", ".": "is a directory, not an MCAP file",
             "empty.mcap": "empty file (0 bytes), not MCAP", "text.mcap": "not an MCAP file"}
    for name, why in cases.items():
        out = tmp_path / "out.mcap"
        assert main([command, str(tmp_path / name), "-o", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and why in err[0], (name, err)
        assert not out.exists()


def test_a_log_without_truth_or_ids_is_scored_by_nis_only(tmp_path: Path) -> None:
    log = tmp_path / "bare.mcap"
    write_log(log, seconds=10.0, truth=False, ids=False)
    res = replay(log, tmp_path / "out.mcap", da="jcbb")
    score = res["_score"]
    assert score.association is None and score.duplicates is None
    assert score.nees is None and score.ate_aligned is None
    assert score.nis_joint.n > 30 and res["initial_pose"]["from"] == "origin"
    assert "/groundtruth/pose" not in _topics(tmp_path / "out.mcap")


def test_steps_come_in_stamp_order_and_a_late_message_is_counted(tmp_path: Path) -> None:
    log = tmp_path / "late.mcap"
    write_log(log, seconds=15.0, late=True)
    counts = StreamCounts()
    steps = list(read_steps(log, counts))
    stamps = [s.stamp_ns for s in steps]
    assert stamps == sorted(stamps)
    assert counts.dropped == {"/perception/landmarks: later than the reorder window": 1}
    assert counts.observation_sets == 15 * 20 // OBS_EVERY  # read (then one dropped as late)
    sets = [s for s in steps if isinstance(s, ObservationSet)]
    assert len(sets) == 15 * 20 // OBS_EVERY - 1
    # an observation set stamped with an odometry message comes after it
    i = next(k for k, s in enumerate(steps) if isinstance(s, ObservationSet))
    assert isinstance(steps[i - 1], MotionStep) and steps[i - 1].stamp_ns == steps[i].stamp_ns
    wide = StreamCounts()
    assert len(list(read_steps(log, wide, reorder_window_ns=3_000_000_000))) == len(steps) + 1
    assert not wide.dropped


def test_pacer_sleeps_at_the_rate() -> None:
    now = [0]
    slept: list[float] = []
    pacer = Pacer(2.0, monotonic_ns=lambda: now[0], sleep=slept.append)
    pacer.wait(1_000_000_000)
    now[0] = 100_000_000
    pacer.wait(2_000_000_000)  # 1 s of log at 2x: due 0.5 s after the first
    assert slept == [pytest.approx(0.4)]
    fast = Pacer(None, monotonic_ns=lambda: 0, sleep=slept.append)
    fast.wait(0)
    fast.wait(10**12)
    assert len(slept) == 1


def test_odometry_steps_made_without_a_second_check_are_what_the_constructor_makes() -> None:
    counts = StreamCounts()
    rank2 = (1e-4, 2e-5, 0.0, 2e-5, 4e-6, 0.0, 0.0, 0.0, 0.0)  # singular, as a real increment's
    cases = [WheelOdometry(T0_NS + 1, dx_m=0.01, dy_m=1e-4, dtheta_rad=0.002, covariance=rank2),
             WheelOdometry(T0_NS + 2, dx_m=0.02, covariance=(1e-4, 0, 0, 0, 1e-4, 0, 0, 0, 1e-5)),
             WheelOdometry(0, dx_m=0.0)]  # no stamp: the log time; zero covariance
    for k, msg in enumerate(cases):
        s = odometry_step(msg, T0_NS + 100 + k, counts)
        assert s is not None
        checked = MotionStep(s.stamp_ns, s.control, s.control_cov)  # the constructor agrees
        assert type(s.stamp_ns) is int and s.stamp_ns == checked.stamp_ns
        assert s.control.dtype == float and np.array_equal(s.control, checked.control)
        assert s.control_cov is not None and checked.control_cov is not None
        assert np.array_equal(s.control_cov, checked.control_cov) and s.dt_s is None
    assert cases[2].stamp_ns == 0 and counts.stamps_from_log_time == 1
    assert counts.zero_odometry_cov == 1 and counts.odometry == 3
    bad = WheelOdometry(T0_NS, covariance=(1.0, 0, 0, 0, -1.0, 0, 0, 0, 1.0))
    assert odometry_step(bad, T0_NS, counts) is None
    assert counts.dropped["odometry: covariance not positive semi-definite"] == 1


def _observation_set_as_before(msg: LandmarkObservations, log_ns: int,
                               counts: StreamCounts) -> ObservationSet:
    """observation_set as it was written with numpy and the checked constructor (the
    reference of the float version)."""
    zs, covs, ids, moving, labelled = [], [], [], [], False
    for o in msg.observations:
        z = (float(o.range_m), float(o.bearing_rad))
        c = np.asarray(o.covariance, dtype=float).reshape(2, 2)
        if not (math.isfinite(z[0]) and math.isfinite(z[1])):
            counts.dropped["observation: non-finite range or bearing"] += 1
            continue
        if not 0.0 < z[0] <= MAX_PLAUSIBLE_M or abs(z[1]) > MAX_PLAUSIBLE_M:
            counts.dropped["observation: range not in (0, 1e6] m or bearing beyond 1e6 rad"] \
                += 1
            continue
        if not (np.isfinite(c).all() and abs(c[0, 1] - c[1, 0]) <= 1e-9 * np.max(np.abs(c))
                and c[0, 0] > 0.0 and c[0, 0] * c[1, 1] - c[0, 1] * c[1, 0] > 0.0):
            counts.dropped["observation: covariance not positive definite"] += 1
            continue
        zs.append(z)
        with np.errstate(over="ignore"):  # 1e308 + 1e308: inf, refused by the set's check
            covs.append(0.5 * (c + c.T))
        ids.append(-1 if o.true_id is None else int(o.true_id))
        labelled |= o.true_id is not None
        moving.append(bool(o.moving))
    counts.observation_sets += 1
    counts.observations += len(zs)
    return ObservationSet(_stamp(msg.stamp_ns, log_ns, counts),
                          np.array(zs, dtype=float).reshape(-1, 2),
                          np.array(covs, dtype=float).reshape(-1, 2, 2),
                          true_ids=tuple(ids) if labelled else None,
                          moving=tuple(moving) if any(moving) else None)


_VALUE = st.one_of(st.floats(-10.0, 10.0), st.sampled_from([0.0, 1e-300, 1e308, math.nan,
                                                            math.inf, -math.inf]))


@st.composite
def _observation(draw: st.DrawFn) -> LandmarkObservation:
    a, d = draw(st.floats(1e-6, 1.0)), draw(st.floats(1e-6, 1.0))
    b = draw(st.floats(-1.0, 1.0)) * math.sqrt(a * d)  # positive definite, or on its edge
    cov = [a, b, b * (1 + draw(st.sampled_from([0.0, 1e-12, 1e-6]))), d]
    if draw(st.booleans()):
        cov[draw(st.integers(0, 3))] = draw(_VALUE)
    rng = draw(st.one_of(st.floats(0.1, 30.0), st.sampled_from([math.nan, 0.0, -1.0, 2e6])))
    return LandmarkObservation(range_m=rng, bearing_rad=draw(st.floats(-3.0, 3.0)),
                               covariance=tuple(cov),
                               true_id=draw(st.one_of(st.none(), st.integers(0, 50))),
                               moving=draw(st.booleans()))


@settings(max_examples=300, deadline=None)
@given(st.lists(_observation(), max_size=6), st.sampled_from([0, T0_NS]))
def test_observation_sets_made_without_a_second_check_are_what_the_constructor_makes(
        observations: list[LandmarkObservation], stamp_ns: int) -> None:
    msg = LandmarkObservations(stamp_ns=stamp_ns, observations=tuple(observations))
    want_counts, got_counts = StreamCounts(), StreamCounts()
    try:
        want = _observation_set_as_before(msg, T0_NS + 5, want_counts)
    except Exception as exc:  # the set's own check refused it: so must the new code
        with pytest.raises(type(exc)):
            observation_set(msg, T0_NS + 5, got_counts)
        return
    got = observation_set(msg, T0_NS + 5, got_counts)
    assert got is not None and type(got.stamp_ns) is int and got.stamp_ns == want.stamp_ns
    assert got.z.dtype == float and got.z.tobytes() == want.z.tobytes()
    assert got.noise_cov is not None and want.noise_cov is not None
    assert got.noise_cov.tobytes() == want.noise_cov.tobytes()
    assert got.z.shape == want.z.shape and got.noise_cov.shape == want.noise_cov.shape
    assert (got.true_ids, got.moving, got.sensor_pose, got.true_pose) == (
        want.true_ids, want.moving, None, None)
    assert got_counts.as_dict() == want_counts.as_dict()


def test_implausible_increments_and_ranges_are_left_out_and_counted(tmp_path: Path) -> None:
    """An odometry increment of 1e20 m ended the replay (the EKF's landmarks then 'coincide
    with the sensor' in float64), a range of 1e308 m crashed the map's float32 point cloud
    (internal error), negative and zero ranges were used: each is left out and counted, the
    run goes on."""
    from hil.stream import observation_set

    counts = StreamCounts()
    cov9 = (1e-6, 0, 0, 0, 1e-6, 0, 0, 0, 1e-6)
    for dx, dtheta, kept in [(0.01, 0.0, True), (1e20, 0.0, False), (0.01, -2e6, False),
                             (1e6, 0.0, True)]:
        step = odometry_step(WheelOdometry(T0_NS, dx_m=dx, dtheta_rad=dtheta, covariance=cov9),
                             T0_NS, counts)
        assert (step is not None) == kept
    assert counts.dropped["odometry: increment beyond 1e6 m or rad"] == 2
    cov4 = (0.01, 0.0, 0.0, 0.001)
    obs = [LandmarkObservation(r, b, cov4) for r, b in
           [(3.0, 0.2), (-5.0, 0.1), (0.0, 0.1), (1e308, 0.0), (2.0, 1e10), (1e6, -3.0)]]
    oset = observation_set(LandmarkObservations(T0_NS, tuple(obs)), T0_NS, counts)
    assert oset is not None and oset.z.tolist() == [[3.0, 0.2], [1e6, -3.0]]
    assert counts.dropped["observation: range not in (0, 1e6] m or bearing beyond 1e6 rad"] \
        == 4
    log = tmp_path / "odd.mcap"
    with Recorder(log, mode="offline") as rec:
        for i in range(200):
            t = T0_NS + i * 50_000_000
            rec.write("/odometry/wheels", WheelOdometry(t, dx_m=1e20 if i == 50 else 0.01,
                                                        covariance=cov9), log_time_ns=t)
            r = 1e308 if i == 60 else 3.0
            rec.write("/perception/landmarks", LandmarkObservations(
                t, (LandmarkObservation(r, 0.2, cov4),)), log_time_ns=t + 1)
    res = replay(log, tmp_path / "out.mcap")
    assert res["stream"]["dropped"] == {
        "observation: range not in (0, 1e6] m or bearing beyond 1e6 rad": 1,
        "odometry: increment beyond 1e6 m or rad": 1}
    assert res["stream"]["observation_sets"] == 200 and res["stream"]["odometry"] == 199


def _with_foreign_channel(src: Path, dst: Path, topic: str, *, keep: list[str]) -> int:
    """``src``'s ``keep`` topics plus ``topic`` in JSON (another tool's message under one of
    our names), one message beside each kept one; returns how many foreign ones."""
    from mcap.writer import Writer

    n = 0
    with src.open("rb") as fin, dst.open("wb") as fout:
        w = Writer(fout)
        w.start()
        foreign = w.register_channel(topic, "json", w.register_schema("Blob", "jsonschema",
                                                                      b"{}"))
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, msg in make_reader(fin).iter_messages(topics=keep):
            if schema is not None and schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding,
                                                       schema.data)
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(
                    channel.topic, channel.message_encoding,
                    schemas[schema.id] if schema is not None else 0)
            w.add_message(channels[channel.id], log_time=msg.log_time,
                          publish_time=msg.publish_time, data=msg.data, sequence=msg.sequence)
            w.add_message(foreign, log_time=msg.log_time, publish_time=msg.publish_time,
                          data=b'{"range": 1}', sequence=n)
            n += 1
        w.finish()
    return n


def test_slam_inputs_of_another_schema_are_refused_or_counted(
        tmp_path: Path, sim_can_log: Any, capsys: pytest.CaptureFixture[str]) -> None:
    """/perception/landmarks in JSON (another tool's log): decoded input, one line, exit 2,
    no output; beside raw /can/rx (the stages' path), each one counted as left out. Both were
    an internal error (AttributeError), exit 1."""
    can_mcap = tmp_path / "can.mcap"
    assert main(["can", "convert", str(sim_can_log.path), str(can_mcap)]) == 0
    decoded = tmp_path / "decoded.mcap"
    assert main(["perceive", str(can_mcap), "-o", str(decoded)]) == 0
    bad = tmp_path / "bad.mcap"
    _with_foreign_channel(decoded, bad, "/perception/landmarks", keep=["/odometry/wheels"])
    capsys.readouterr()
    out = tmp_path / "out.mcap"
    assert main(["replay", str(bad), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"hil: error: {bad}: /perception/landmarks carries Blob, not "
                   "hil.LandmarkObservations"]
    assert not out.exists()
    raw = tmp_path / "raw.mcap"
    n = _with_foreign_channel(can_mcap, raw, "/perception/landmarks", keep=["/can/rx"])
    assert main(["replay", str(raw), "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert f"left out {{'/perception/landmarks: AttributeError': {n}}}" in err
