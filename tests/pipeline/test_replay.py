"""``hil replay`` on a field log, end to end: the stages in memory feed the SLAM stage; the same
log gives the same OUT.mcap; a raw log and its decoded form give the same SLAM; the golden log
gives fixed results; faults in the raw log are counted on OUT's /diagnostics and in the
report; OUT opens in Rerun (Points3D, InstancePoses3D, Transform3D, EncodedImage, Pinhole)."""

from __future__ import annotations

import json
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hil.cli import main
from hil.commands.perceive import perceive_to_mcap
from hil.commands.replay import replay, replay_runs
from logs import read_messages
from tests.pipeline.conftest import FieldRun, simulate, world_with
from tests.pipeline.test_faults import FAULTS
from tests.pipeline.test_rerun import RERUN, _components

GOLDEN = Path(__file__).resolve().parents[1] / "data" / "golden" / "field_golden.mcap"


def _messages(path: Path, topic: str) -> list[Any]:
    return [r.decode() for r in read_messages([path], topics=[topic])]


def _records(path: Path) -> list[tuple[str, int, bytes]]:
    return [(r.topic, r.log_time_ns, bytes(r.data)) for r in read_messages([path])]


@pytest.fixture(scope="module")
def room_out(room_log: FieldRun, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("replay") / "room_slam.mcap"
    return out, replay(room_log.path, out, da="lsda")


def test_a_raw_log_goes_through_the_stages_into_the_slam(
        room_log: FieldRun, room_out: tuple[Path, dict]) -> None:
    out, res = room_out
    assert res["stages"] is True
    frames = sum(1 for _ in read_messages([room_log.path], topics=["/camera/image"]))
    counts = Counter(r.topic for r in read_messages([out]))
    decisions = res["score"]["decisions"]
    assert decisions == res["stream"]["observation_sets"] == res["decoded"][
        "/perception/landmarks"] > 20
    assert res["stream"]["odometry"] == res["decoded"]["/odometry/wheels"] > 500
    # the frames and calibration copied, every perceived frame drawn with its decisions
    assert counts["/camera/image"] == frames and counts["/camera/calibration"] >= 1
    assert counts["/slam/detections"] == res["detections_drawn"] == decisions
    for topic in ("/slam/pose", "/slam/associations", "/tf", "/groundtruth/pose"):
        assert counts[topic] == decisions, topic
    for topic in ("/slam/map", "/slam/landmark_points", "/slam/path"):
        assert 1 < counts[topic] <= decisions + 1, topic  # at most 5 Hz, and the final map
    # the annotations: one outline per observation, labelled by the decision's landmark
    ann = _messages(out, "/slam/detections")
    assoc = _messages(out, "/slam/associations")
    for a, s in zip(ann, assoc):
        assert len(a.points) == len(a.texts)
        paired = {p.observation_index: p.landmark_id for p in s.pairs}
        for i, pts in enumerate(a.points):
            meta = {kv.key: kv.value for kv in pts.metadata}
            if i in paired:
                assert meta["decision"] == "paired" and meta["landmark_id"] == str(paired[i])
                assert a.texts[i].text.startswith(f"L{paired[i]}")
            assert len(pts.points) == 4  # a marker's corners or a blob's box
    # the final landmark points are the run's map
    cloud = _messages(out, "/slam/landmark_points")[-1]
    xyz = np.frombuffer(cloud.data, dtype=np.dtype([("x", "<f4"), ("y", "<f4"),
                                                    ("z", "<f4"), ("id", "<u4")]))
    np.testing.assert_allclose(np.column_stack((xyz["x"], xyz["y"])), res["_log"].landmarks,
                               atol=1e-5)
    # the room's posts mapped close to the truth
    assert res["true_landmarks"] == 9 and res["score"]["association"]["fp"] == 0
    assert res["score"]["ate_aligned"]["rmse_m"] < 0.05


def test_the_raw_log_and_its_decoded_form_give_the_same_slam(
        room_log: FieldRun, room_out: tuple[Path, dict], tmp_path: Path) -> None:
    raw_out, raw = room_out
    decoded = tmp_path / "decoded.mcap"
    perceive_to_mcap(room_log.path, decoded)
    out = tmp_path / "slam.mcap"
    res = replay(decoded, out, da="lsda")
    assert res["stages"] is False and "faults" not in res
    for topic in ("/slam/pose", "/slam/associations", "/slam/pose_covariance",
                  "/perception/landmarks"):
        a = [(t, d) for tp, t, d in _records(raw_out) if tp == topic]
        b = [(t, d) for tp, t, d in _records(out) if tp == topic]
        assert a == b and a, topic
    assert res["score"] == raw["score"]


def test_the_same_raw_log_gives_the_same_output(room_log: FieldRun, tmp_path: Path) -> None:
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    for out in (a, b):
        assert main(["replay", str(room_log.path), "--da", "nn", "-o", str(out)]) == 0
    assert _records(a) == _records(b)
    assert a.read_bytes() == b.read_bytes()


def test_several_methods_in_one_pass_equal_separate_replays(
        room_log: FieldRun, room_out: tuple[Path, dict], tmp_path: Path) -> None:
    outs = [("lsda", tmp_path / "lsda.mcap"), ("nn", tmp_path / "nn.mcap")]
    res = replay_runs(room_log.path, outs)
    assert [r["method"] for r in res] == ["lsda", "nn"]
    assert _records(outs[0][1]) == _records(room_out[0])
    assert res[0]["score"] == room_out[1]["score"]
    # the stages ran once for both: the same decode and perception times
    assert res[0]["_measured"]["stages"]["perception"] == res[1]["_measured"]["stages"][
        "perception"]


# ------------------------------------------------------------------------------ golden
@pytest.fixture(scope="module")
def golden(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, dict]:
    d = tmp_path_factory.mktemp("golden")
    out, rep = d / "golden_slam.mcap", d / "report"
    assert main(["replay", str(GOLDEN), "--da", "lsda", "-o", str(out), "--report",
                 str(rep)]) == 0
    return out, rep, json.loads((rep / "results.json").read_text())


GOLDEN_FAULTS = {
    "can_checksum_failures": 14, "can_counter_gaps": 23, "can_decode_errors": 0,
    "ptz_timeouts": 0, "ptz_garbled": 0, "ptz_failed_commands": 0,
    "camera_undecodable": 2, "frames_without_pointing": 1, "log_truncated": 0}


def test_golden_log_through_replay(golden: tuple[Path, Path, dict]) -> None:
    _, _, res = golden
    s = res["score"]
    assert res["stages"] is True
    assert s["decisions"] == 38 and res["stream"]["odometry"] == 779
    assert res["stream"]["observations"] == 28 and res["stream"]["dropped"] == {}
    assert s["association"] == {"tp": 20, "fp": 0, "false_new": 0, "discarded": 4, "tn": 4}
    assert res["landmarks"] == 4 and s["duplicates"] == 0 and res["true_landmarks"] == 9
    assert s["ate_aligned"]["rmse_m"] == pytest.approx(0.002, abs=0.002)
    assert s["ate_unaligned"]["rmse_m"] < 0.01
    assert 0.0 < s["nis_joint"]["mean_per_dof"] < 0.2  # the observations' covariance is wide
    assert res["faults"] == GOLDEN_FAULTS


def test_faults_of_the_raw_log_on_diagnostics_and_in_the_report(
        golden: tuple[Path, Path, dict]) -> None:
    out, rep, res = golden
    diags = _messages(out, "/diagnostics")
    stages = [json.loads(d.message) for d in diags if d.name == "hil.perceive"]
    assert stages and stages[-1]["faults"] == GOLDEN_FAULTS
    assert diags[-1].name == "hil.slam"  # the stream's counts, last
    assert json.loads(diags[-1].message)["decisions"] == 38
    text = (rep / "report.md").read_text()
    for k, v in GOLDEN_FAULTS.items():
        assert f"| {k} | {v} |" in text
    for name in ("map.png", "consistency.png", "associations.png"):
        assert (rep / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"]({name})" in text
    assert "| decode |" in text and "| association |" in text and "| ekf |" in text
    layout = json.loads((rep / "replay.foxglove-layout.json").read_text())
    image = layout["configById"]["Image!camera"]["imageMode"]
    assert image["imageTopic"] == "/camera/image" and "/slam/detections" in image["annotations"]


@pytest.fixture(scope="module")
def faulty(tmp_path_factory: pytest.TempPathFactory) -> FieldRun:
    path = tmp_path_factory.mktemp("faults") / "faulty.mcap"
    return simulate(world_with(FAULTS), path, seconds=6.0, seed=2)


def test_every_kind_of_fault_is_counted_and_the_run_goes_on(faulty: FieldRun,
                                                            tmp_path: Path) -> None:
    out = tmp_path / "slam.mcap"
    res = replay(faulty.path, out, da="lsda")
    f = res["faults"]
    for k in ("can_checksum_failures", "can_counter_gaps", "ptz_timeouts", "ptz_garbled",
              "camera_undecodable"):
        assert f[k] > 0, k
    last = [json.loads(d.message) for d in _messages(out, "/diagnostics")
            if d.name == "hil.perceive"][-1]
    assert last["faults"] == f
    assert res["score"]["decisions"] > 10 and res["score"]["association"]["fp"] == 0
    assert res["score"]["ate_aligned"]["rmse_m"] < 0.1  # degraded gracefully


def test_a_truncated_raw_log(faulty: FieldRun, tmp_path: Path,
                             capsys: pytest.CaptureFixture[str]) -> None:
    data = faulty.path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 3 // 5])
    out, rep = tmp_path / "slam.mcap", tmp_path / "rep"
    assert main(["replay", str(cut), "-o", str(out), "--report", str(rep)]) == 0
    assert '"log_truncated": 1' in capsys.readouterr().out
    res = json.loads((rep / "results.json").read_text())
    assert res["faults"]["log_truncated"] == 1 and res["score"]["decisions"] > 5
    assert "| log_truncated | 1 |" in (rep / "report.md").read_text()
    assert cut.read_bytes() == data[: len(data) * 3 // 5]


def test_rate_paces_the_replay(tmp_path: Path) -> None:
    t0 = time.monotonic()
    assert main(["replay", str(GOLDEN), "--rate", "20", "-o", str(tmp_path / "o.mcap")]) == 0
    assert time.monotonic() - t0 >= 8.0 / 20  # 8.5 s of log at 20x


@pytest.mark.skipif(RERUN is None, reason="rerun-sdk not installed")
def test_rerun_converts_the_slam_output(room_out: tuple[Path, dict], tmp_path: Path) -> None:
    c = _components(room_out[0], tmp_path)
    for name in ("Points3D:positions", "InstancePoses3D:translations",
                 "Transform3D:translation", "EncodedImage:blob", "Pinhole:image_from_camera"):
        assert c.get(name, 0) >= 1, (name, sorted(c))


def test_the_layout_shows_topics_of_the_output(room_out: tuple[Path, dict]) -> None:
    from hil.replay_report import LAYOUT

    schemas = {r.topic: r.schema_name for r in read_messages([room_out[0]])}
    layout = json.loads(LAYOUT.read_text())
    used: set[str] = set()
    for key, cfg in layout["configById"].items():
        kind = key.split("!", 1)[0]
        if kind == "3D":
            used |= set(cfg["topics"])
        elif kind == "Image":
            m = cfg["imageMode"]
            used |= {m["imageTopic"], m["calibrationTopic"], *m["annotations"]}
            assert schemas[m["imageTopic"]] == "foxglove.CompressedImage"
            assert all(schemas[t] == "foxglove.ImageAnnotations" for t in m["annotations"])
        elif kind == "Plot":
            used |= {p["value"].split(".", 1)[0] for p in cfg["paths"]}
        elif kind == "RawMessages":
            used.add(cfg["topicPath"])
        elif kind == "RosOut":
            used.add(cfg["topicToRender"])
            assert schemas[cfg["topicToRender"]] == "foxglove.Log"
        else:
            pytest.fail(f"panel {key}: not checked by this test")
    assert used <= set(schemas), used - set(schemas)

    def leaves(node: object) -> set[str]:
        if isinstance(node, str):
            return {node}
        assert isinstance(node, dict)
        return leaves(node["first"]) | leaves(node["second"])

    assert leaves(layout["layout"]) == set(layout["configById"])


def test_frames_are_copied_as_recorded_and_left_out_with_no_frames(
        room_log: FieldRun, room_out: tuple[Path, dict], tmp_path: Path) -> None:
    """OUT's camera frames and calibration are the input's records, byte for byte, with their
    times; ``--no-frames`` leaves them out and changes nothing else."""
    out, _ = room_out
    topics = ["/camera/image", "/camera/calibration"]
    src = [(r.topic, r.log_time_ns, r.publish_time_ns, bytes(r.data), r.schema_name)
           for r in read_messages([room_log.path], topics=topics)]
    got = [(r.topic, r.log_time_ns, r.publish_time_ns, bytes(r.data), r.schema_name)
           for r in read_messages([out], topics=topics)]
    assert len(src) > 50 and sorted(got) == sorted(src)
    bare = tmp_path / "bare.mcap"
    assert main(["replay", str(room_log.path), "--da", "lsda", "--no-frames", "-o",
                 str(bare)]) == 0
    rest = [r for r in _records(out) if r[0] not in topics]
    assert not [r for r in _records(bare) if r[0] in topics]
    assert _records(bare) == rest


def test_the_replay_raises_the_collectors_threshold_and_puts_it_back() -> None:
    """replay_runs' loop runs with the first-generation threshold at least
    REPLAY_GC_THRESHOLD; the thresholds are put back after (an error included), and a higher
    one set by the caller is kept, and 0 (collection off) too."""
    import gc

    from hil.commands.replay import REPLAY_GC_THRESHOLD, _fewer_collections

    old = gc.get_threshold()
    try:
        gc.set_threshold(700, 11, 12)
        with _fewer_collections():
            assert gc.get_threshold() == (REPLAY_GC_THRESHOLD, 11, 12)
        assert gc.get_threshold() == (700, 11, 12)
        with pytest.raises(RuntimeError), _fewer_collections():
            raise RuntimeError("a failing replay")
        assert gc.get_threshold() == (700, 11, 12)
        gc.set_threshold(50_000, 10, 10)
        with _fewer_collections():
            assert gc.get_threshold() == (50_000, 10, 10)
        gc.set_threshold(0, 10, 10)  # automatic collection off: left off
        with _fewer_collections():
            assert gc.get_threshold() == (0, 10, 10)
    finally:
        gc.set_threshold(*old)
