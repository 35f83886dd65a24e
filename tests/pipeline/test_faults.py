"""Faults end to end, for the stages from the field to the decoded topics: dropped and corrupt
CAN frames, PTZ commands without a reply (timeouts) and garbled replies, camera frames that do
not decode, a truncated log. The stages keep running, count each fault as the live drivers
did, and put the counts on /diagnostics of the decoded output and in the command's summary."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hil.cli import main
from logs import read_messages
from tests.pipeline.conftest import FieldRun, Replayed, replay, simulate, world_with

FAULTS = """
[faults.encoders]
drop_rate = 0.03
bad_checksum_rate = 0.03
[faults.ptz]
no_reply_rate = 0.03
garble_rate = 0.05
[faults.camera]
corrupt_rate = 0.1
"""


@pytest.fixture(scope="module")
def faulty(tmp_path_factory: pytest.TempPathFactory) -> FieldRun:
    path = tmp_path_factory.mktemp("faults") / "faulty.mcap"
    return simulate(world_with(FAULTS), path, seconds=8.0, seed=2)


@pytest.fixture(scope="module")
def faulty_replay(faulty: FieldRun) -> Replayed:
    return replay(faulty.path)


def _live_health(path: Path) -> dict:
    last = list(read_messages([path], topics=["/diagnostics"]))[-1].decode()
    return json.loads(last.message)


def test_corrupt_and_dropped_can_frames(faulty: FieldRun, faulty_replay: Replayed) -> None:
    injected = faulty.summary.injected["encoder_board"]
    odo = faulty_replay.replay.faults["odometry"]
    assert injected["bad_checksum"] > 3 and injected["dropped"] > 3
    assert odo["checksum_failures"] == injected["bad_checksum"]
    # the board's 4-bit counter runs on under both faults: one gap per missing tick frame
    assert odo["counter_gaps"] == injected["bad_checksum"] + injected["dropped"]
    live = _live_health(faulty.path)["encoders"]
    for key in ("frames", "checksum_failures", "counter_gaps", "events"):
        assert odo[key] == live[key], key  # the replay counts what the live driver counted
    live_odo = [(r.log_time_ns, r.decode()) for r in read_messages(
        [faulty.path], topics=["/odometry/wheels"])]
    assert [(m.log_time_ns, m.message) for m in faulty_replay.topic("/odometry/wheels")] == \
        live_odo


def test_ptz_timeouts_and_garbled_replies(faulty: FieldRun, faulty_replay: Replayed) -> None:
    injected = faulty.summary.injected["ptz"]
    ptz = faulty_replay.replay.faults["ptz"]
    assert injected["no_reply"] > 0 and injected["garbled"] > 0
    garbled = ptz["junk_bytes"] + ptz["bad_frames"] + ptz["unrecognized"]
    assert ptz["timeouts"] > 0 and garbled > 0
    live = _live_health(faulty.path)["ptz"]
    for key in ("timeouts", "junk_bytes", "bad_frames", "unrecognized", "positions",
                "position_failures", "stale_replies", "link_resets"):
        assert ptz[key] == live[key], key
    assert ptz["tx_mismatches"] == 0
    live_states = [(r.log_time_ns, r.decode()) for r in read_messages(
        [faulty.path], topics=["/ptz/state"])]
    assert [(m.log_time_ns, m.message) for m in faulty_replay.topic("/ptz/state")] == \
        live_states
    counts = faulty_replay.replay.fault_counts()
    assert counts["ptz_timeouts"] == ptz["timeouts"]
    assert counts["ptz_garbled"] == garbled


def test_frames_that_do_not_decode(faulty: FieldRun, faulty_replay: Replayed) -> None:
    corrupted = faulty.summary.injected["camera"]["corrupted"]
    r = faulty_replay.replay
    per = r.faults["perception"]
    assert corrupted >= 5
    assert per["frames_undecodable"] == corrupted == r.fault_counts()["camera_undecodable"]
    frames = sum(1 for _ in read_messages([faulty.path], topics=["/camera/image"]))
    assert per["frames"] == frames - corrupted - per["frames_without_pointing"]
    assert len(faulty_replay.topic("/perception/landmarks")) == per["frames"]


def test_the_counts_reach_diagnostics_and_the_summary(
        tmp_path: Path, faulty: FieldRun, faulty_replay: Replayed,
        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "decoded.mcap"
    assert main(["perceive", str(faulty.path), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    counts = faulty_replay.replay.fault_counts()
    assert f'"can_checksum_failures": {counts["can_checksum_failures"]}' in text
    assert f'"camera_undecodable": {counts["camera_undecodable"]}' in text
    diags = [r.decode() for r in read_messages([out], topics=["/diagnostics"])]
    last = json.loads(diags[-1].message)
    assert last["faults"] == counts and diags[-1].level == diags[-1].Level.WARNING
    assert len(diags) >= 8  # once a second, and at the end


def test_a_truncated_log(tmp_path: Path, faulty: FieldRun,
                         capsys: pytest.CaptureFixture[str]) -> None:
    data = faulty.path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 3 // 5])
    r = replay(cut)
    per = r.replay.faults
    assert per["log"]["status"] == "truncated" and r.replay.fault_counts()["log_truncated"] == 1
    odo = len(r.topic("/odometry/wheels"))
    full = sum(1 for _ in read_messages([faulty.path], topics=["/odometry/wheels"]))
    assert 0.4 * full < odo < 0.8 * full  # what was there is decoded
    assert len(r.topic("/perception/landmarks")) > 10
    out = tmp_path / "cut-decoded.mcap"
    assert main(["perceive", str(cut), "-o", str(out)]) == 0
    captured = capsys.readouterr()
    assert '"log_truncated": 1' in captured.out and "the log is truncated" in captured.err
    assert cut.read_bytes() == data[: len(data) * 3 // 5]  # the input is never modified


def _flip_chunks(data: bytes, which: slice) -> bytes:
    """``data`` with one byte flipped in the middle of each chunk ``which`` selects (its
    compressed records: the chunk fails to decompress or its CRC and is dropped)."""
    import io

    from mcap.reader import make_reader

    summary = make_reader(io.BytesIO(data)).get_summary()
    assert summary is not None
    out = bytearray(data)
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    for c in chunks[which]:
        out[c.chunk_start_offset + c.chunk_length // 2] ^= 0x55
    return bytes(out)


def test_a_log_whose_every_chunk_is_damaged_is_refused_in_one_line(
        tmp_path: Path, faulty: FieldRun, capsys: pytest.CaptureFixture[str]) -> None:
    """Every chunk dropped: no message to decode. Before, perceive wrote an empty output and
    exited 0 with no word on the log's state."""
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(_flip_chunks(faulty.path.read_bytes(), slice(None)))
    before = bad.read_bytes()
    out = tmp_path / "out.mcap"
    assert main(["perceive", str(bad), "-o", str(out)]) == 2
    err = [ln for ln in capsys.readouterr().err.strip().splitlines()
           if not ln.startswith("WARNING")]
    assert len(err) == 1 and err[0].startswith("hil: error: ")
    assert "no message could be read" in err[0]
    assert "damaged" in err[0] and "record(s) dropped" in err[0]
    assert not out.exists() and bad.read_bytes() == before


def test_a_damaged_log_names_what_was_dropped(
        tmp_path: Path, faulty: FieldRun, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(_flip_chunks(faulty.path.read_bytes(), slice(1, 2)))
    out = tmp_path / "out.mcap"
    assert main(["perceive", str(bad), "-o", str(out)]) == 0
    captured = capsys.readouterr()
    assert '"log_truncated": 1' in captured.out
    line = [ln for ln in captured.err.splitlines() if ln.startswith("hil perceive: the log")]
    assert line == [line[0]] and "damaged" in line[0] and "1 record(s) dropped" in line[0]
