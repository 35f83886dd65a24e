"""``hil run``: the pipeline live on the simulators (the yard in real time): a complete MCAP with
raw, decoded and SLAM topics (the official mcap reader), live perception = the replay's on the
same log, devices that disappear during the run, signals, bad configs."""

from __future__ import annotations

import json
import math
import re
import signal
import subprocess
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from hil.cli import main
from hil.commands.run import DEFAULT_CONFIG
from logs import read_messages

RUN_S = 6.0
SHIPPED = DEFAULT_CONFIG.read_text()
RAW = ("/can/rx", "/ptz/serial/rx", "/ptz/serial/tx", "/ultrasound/serial/rx", "/camera/image")
DECODED = ("/odometry/wheels", "/ptz/state", "/ultrasound/range", "/camera/calibration",
           "/perception/landmarks", "/ptz/commands", "/diagnostics")
SLAM = ("/slam/pose", "/slam/pose_covariance", "/slam/map", "/slam/associations", "/tf")
TRUTH = ("/groundtruth/pose", "/groundtruth/landmarks", "/groundtruth/detections")


@dataclass
class Run:
    path: Path
    stdout: str
    rc: int


def _run(tmp: Path, config: str, seconds: float, capsys: Any, name: str = "run") -> Run:
    cfg = tmp / f"{name}.toml"
    cfg.write_text(config)
    out = tmp / f"{name}.mcap"
    rc = main(["run", "--config", str(cfg), "-o", str(out), "--duration", str(seconds)])
    return Run(out, capsys.readouterr().out, rc)


def _diagnostics(path: Path) -> list[dict[str, Any]]:
    return [json.loads(r.decode().message) for r in read_messages([path],
                                                                  topics=["/diagnostics"])]


def _official(path: Path) -> tuple[Counter[str], dict[str, list[tuple[int, Any]]]]:
    """Counts per topic and the decoded SLAM poses and observations, by the mcap reader."""
    counts: Counter[str] = Counter()
    kept: dict[str, list[tuple[int, Any]]] = {"/slam/pose": [], "/groundtruth/pose": [],
                                              "/perception/landmarks": []}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_summary() is not None  # a complete, indexed file
        for _, channel, message, decoded in reader.iter_decoded_messages():
            counts[channel.topic] += 1
            if channel.topic in kept:
                kept[channel.topic].append((message.log_time, decoded))
    return counts, kept


@pytest.fixture(scope="module")
def live_run(tmp_path_factory: pytest.TempPathFactory) -> Run:
    tmp = tmp_path_factory.mktemp("run")
    out = tmp / "run.mcap"
    proc = subprocess.run([sys.executable, "-m", "hil.cli", "run", "-o", str(out),
                           "--duration", str(RUN_S)], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    return Run(out, proc.stdout, proc.returncode)


def test_run_on_the_simulators_writes_raw_decoded_and_slam_topics(live_run: Run) -> None:
    counts, kept = _official(live_run.path)
    for topic in RAW + DECODED + SLAM + TRUTH:
        assert counts[topic] > 0, topic
    # the devices at their rates: encoder board 110 frames/s, camera 15/s, head polled 10/s
    assert 100 * RUN_S <= counts["/can/rx"] <= 115 * (RUN_S + 1)
    # the camera's 15 frames/s: logged, or skipped by a reader late for them and counted
    cam = _diagnostics(live_run.path)[-1]["camera"]
    assert cam["frames"] == counts["/camera/image"] >= 0.6 * 15 * RUN_S
    assert 15 * RUN_S - 3 <= cam["frames"] + cam["dropped"] <= 15 * (RUN_S + 1.5)
    assert counts["/ptz/state"] >= 4 * RUN_S
    # a map and a pose per decision, one decision per perceived frame (but for a frame late
    # for the step order, counted); most frames perceived; a predicted pose when none for
    # 0.2 s of odometry (frames without pointing)
    pc = _diagnostics(live_run.path)[-1]["pipeline"]["pipeline"]
    assert counts["/slam/map"] == counts["/slam/associations"] == pc["decisions"]
    assert counts["/slam/pose"] == pc["decisions"] + pc.get("dead_reckoned_poses", 0)
    assert pc["decisions"] == counts["/perception/landmarks"] - pc.get("late_sets", 0)
    assert pc.get("late_sets", 0) <= 0.05 * counts["/perception/landmarks"]
    assert counts["/perception/landmarks"] >= 0.8 * counts["/camera/image"]
    # the SLAM pose follows the true one (the yard's robot drives at 0.5 m/s)
    truth = kept["/groundtruth/pose"]
    t_true = np.array([m.timestamp.seconds * 10**9 + m.timestamp.nanos for _, m in truth])
    xy_true = np.array([[m.pose.position.x, m.pose.position.y] for _, m in truth])
    errors = []
    for _, m in kept["/slam/pose"]:
        t = m.timestamp.seconds * 10**9 + m.timestamp.nanos
        if not t_true[0] <= t <= t_true[-1]:  # a frame of the last instants, after the world
            continue
        x, y = (np.interp(t, t_true, xy_true[:, k]) for k in (0, 1))
        errors.append(math.hypot(m.pose.position.x - x, m.pose.position.y - y))
    assert len(errors) >= 0.9 * counts["/slam/pose"]
    # measured 0.06 m at a load average of 12, 0.44 m once in the full suite at 11 (the head's
    # replies read late: the pan stamped off, the bearings with it)
    assert max(errors) < 0.5, max(errors)
    # observations were labelled from the truth: most are real landmarks
    ids = [o.true_id for _, m in kept["/perception/landmarks"] for o in m.observations]
    assert len(ids) > 20 and sum(i >= 0 for i in ids) >= 0.9 * len(ids)
    # the summary: latency printed with its figures, nothing lost
    out = live_run.stdout
    assert "frame -> pose latency p50 " in out and " ms, p99 " in out
    assert "devices lost during the run: none" in out
    diag = _diagnostics(live_run.path)[-1]
    lat = diag["pipeline"]["latency"]["total"]
    assert lat["n"] == diag["pipeline"]["pipeline"]["decisions"] > 0
    assert 0 < lat["p50_ms"] <= lat["p99_ms"] <= lat["max_ms"] < 5000
    with open(live_run.path, "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert meta["hil.recorder"]["kind"] == "run" and meta["hil.recorder"]["world_name"] == "yard"


def test_live_perception_equals_the_replay_of_the_same_log(live_run: Run) -> None:
    """The frames the live pipeline perceived with the head's samples either side give the same
    observations when the stages replay the log (/ptz/state of a real-time log as recorded)."""
    from hil.pipeline.stages import FieldReplay

    live = {r.log_time_ns: r.decode() for r in read_messages(
        [live_run.path], topics=["/perception/landmarks"])}
    replay = FieldReplay(live_run.path)
    assert not replay.decode_ptz  # the live head's states, not a replayed driver
    replayed = {d.log_time_ns: d.message for d in replay.messages()
                if d.topic == "/perception/landmarks"}
    common = sorted(set(live) & set(replayed))
    assert len(common) >= 0.9 * len(live) > 10
    same = sum(live[t] == replayed[t] for t in common)
    # a frame differs only if the live pipeline perceived it before the head's samples after it
    # arrived (they came late on the loaded machine, or the run ended): it counts those
    pc = _diagnostics(live_run.path)[-1]["pipeline"]["pipeline"]
    assert len(common) - same <= pc.get("frames_not_covered", 0), (same, len(common), pc)
    assert same >= 0.5 * len(common)
    assert sum(len(live[t].observations) for t in common) > 20


def _max_pose_error(path: Path) -> float:
    """Largest distance of /slam/pose from the true position interpolated at its stamp."""
    def t(m: Any) -> int:
        return int(m.timestamp.seconds) * 10**9 + int(m.timestamp.nanos)

    truth = [r.decode() for r in read_messages([path], topics=["/groundtruth/pose"])]
    tt = np.array([t(m) for m in truth])
    xy = np.array([[m.pose.position.x, m.pose.position.y] for m in truth])
    errors = []
    for r in read_messages([path], topics=["/slam/pose"]):
        m = r.decode()
        s = t(m)
        assert math.isfinite(m.pose.position.x) and math.isfinite(m.pose.position.y)
        if tt[0] <= s <= tt[-1]:
            errors.append(math.hypot(m.pose.position.x - np.interp(s, tt, xy[:, 0]),
                                     m.pose.position.y - np.interp(s, tt, xy[:, 1])))
    assert len(errors) > 10
    return max(errors)


# ---------------------------------------------------------------- a device disappears
UNPLUG = SHIPPED.replace('can = "sim:virtual"', 'can = "sim:slcan"') + """
[ptz.faults]
unplug = [[1.5, 1.5]]
[encoders.faults]
unplug = [[4.0, 1.0]]
"""  # apart: frames during the encoders' outage have the head's position


def test_devices_that_disappear_and_come_back_are_counted_and_the_slam_goes_on(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = _run(tmp_path, UNPLUG, 8.0, capsys)
    assert run.rc == 0
    diag = _diagnostics(run.path)
    last = diag[-1]
    lost = last["devices_lost"]
    assert lost["ptz"]["lost"] >= 1 and lost["ptz"]["back"] >= 1 and lost["ptz"]["present"]
    assert lost["encoders"]["lost"] >= 1 and lost["encoders"]["back"] >= 1
    assert 0.5 < lost["ptz"]["lost_s"] < 4.0
    assert last["ptz"]["link_failures"] >= 1  # the driver saw its port hang up
    assert any(d["devices_lost"]["ptz"]["lost"] and not d["devices_lost"]["ptz"]["present"]
               for d in diag)  # seen while it was gone, on /diagnostics
    assert re.search(r"devices lost during the run: .*ptz [1-9]\d*x", run.stdout), run.stdout
    # frames during the head's outage had no pointing; SLAM decisions before and after it
    per = last["pipeline"]["perception"]
    assert per.get("frames_without_pointing", 0) >= 5
    start = min(r.log_time_ns for r in read_messages([run.path], topics=["/can/rx"]))
    poses = [r.log_time_ns - start for r in read_messages([run.path], topics=["/slam/pose"])]
    assert any(t < 1.5e9 for t in poses) and sum(t > 6.0e9 for t in poses) >= 5
    # the encoders' outage: the frames inside it are left out (the pose there is known only
    # once the bridged step arrives); applied from the pose before it, they put the SLAM 0.74 m
    # off the truth (measured), with them left out it stayed within 0.07 to 0.15 m (load
    # averages 12 to 17)
    assert last["pipeline"]["pipeline"]["sets_in_odometry_gap"] >= 3
    assert last["encoders"]["bridged_outages"] >= 1
    assert _max_pose_error(run.path) < 0.3


def test_a_head_gone_for_good_leaves_the_odometry_pose(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = _run(tmp_path, SHIPPED + "\n[ptz.faults]\nunplug = [[2.0, 100.0]]\n", 6.0, capsys)
    assert run.rc == 0
    last = _diagnostics(run.path)[-1]
    assert last["devices_lost"]["ptz"] == {**last["devices_lost"]["ptz"], "lost": 1,
                                           "present": False}
    assert "ptz 1x" in run.stdout and "still gone" in run.stdout
    # no pointing, no decisions: the predicted pose is written instead, and follows the truth
    pc = last["pipeline"]["pipeline"]
    assert pc["dead_reckoned_poses"] >= 5
    truth = {r.log_time_ns: r.decode() for r in read_messages([run.path],
                                                             topics=["/groundtruth/pose"])}
    t_true = np.array(sorted(truth))
    last_pose = [r for r in read_messages([run.path], topics=["/slam/pose"])][-1]
    i = int(np.argmin(np.abs(t_true - last_pose.log_time_ns)))
    p, q = last_pose.decode().pose.position, truth[int(t_true[i])].pose.position
    assert math.hypot(p.x - q.x, p.y - q.y) < 0.3


# ---------------------------------------------------------------- signals
@pytest.mark.parametrize(("sig", "rc", "name"), [(signal.SIGINT, 0, "Ctrl-C"),
                                                (signal.SIGTERM, 143, "SIGTERM"),
                                                (signal.SIGHUP, 129, "SIGHUP")])
def test_signals_close_the_log(tmp_path: Path, sig: int, rc: int, name: str) -> None:
    out = tmp_path / "sig.mcap"
    def default_sigint() -> None:
        # a shell starts background jobs with SIGINT ignored, and the child would inherit it
        # (Python then installs no Ctrl-C handler): the test runs as a terminal would
        signal.signal(signal.SIGINT, signal.SIG_DFL)

    proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "run", "-o", str(out),
                             "--duration", "120"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=default_sigint)
    try:
        assert proc.stderr is not None
        deadline = time.monotonic() + 60
        for line in proc.stderr:  # progress lines: wait for a few decisions
            if ("decisions" in line and " decisions 0 " not in line) or \
                    time.monotonic() > deadline:
                break
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == rc, stderr
    assert f"stopped by {name}, log complete" in stdout
    assert not (tmp_path / "sig.mcap.part").exists()
    counts, _ = _official(out)
    assert counts["/can/rx"] > 0 and counts["/slam/pose"] > 0 and counts["/diagnostics"] >= 1


# ---------------------------------------------------------------- bad configs
@pytest.mark.parametrize(("config", "needle"), [
    (SHIPPED.replace('port = "sim:pty"             # a simulated Sony',
                     'port = "/nonexistent/ttyPTZ9" # a'), "[ptz] "),
    (SHIPPED.replace('da = "lsda"', 'da = "magic"'), "[slam] da"),
    (SHIPPED.replace('source = "sim:render"', 'source = "pattern:640x480@30"').split(
        "[camera]")[0], "needs a [camera]"),
    (SHIPPED + "\n[bogus]\nx = 1\n", "unknown config tables"),
    (SHIPPED.replace("pan_min_deg = -75.0", "pan_min_deg = 80.0"), "[sweep] pan_min_deg"),
    (SHIPPED.replace("pointing_wait_s = 0.5", "pointing_wait_s = -1"), "[live] pointing_wait_s"),
    (SHIPPED.replace('world = "yard"', 'world = "nowhere.toml"'), "nowhere.toml"),
], ids=["missing-device", "da", "no-camera", "unknown-table", "sweep", "live", "world"])
def test_bad_config_is_one_line_exit_2(tmp_path: Path, config: str, needle: str,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text(config)
    out = tmp_path / "bad.mcap"
    rc = main(["run", "--config", str(cfg), "-o", str(out), "--duration", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and err[0].startswith("hil: error: ") and needle in err[0], err
    assert not out.exists() and not (tmp_path / "bad.mcap.part").exists()
