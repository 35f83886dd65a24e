"""Recorder: threads, timer flush, splitting, misuse; taps with real python-can messages."""

from __future__ import annotations

import random
import threading
import time
from collections.abc import Callable
from pathlib import Path

import can
import pytest
from mcap.reader import make_reader

from logs import Recorder, read_messages
from logs.errors import RecorderError, SchemaError
from logs.mcap_writer import McapFileWriter
from logs.recorder import SyncInfo
from logs.schemas import CanFrame, PtzState, SerialChunk, UltrasoundRange
from logs.taps import RecorderTap

T0 = 1_700_000_000_000_000_000


class ManualClock:
    def __init__(self, start_ns: int) -> None:
        self.t = start_ns

    def now_ns(self) -> int:
        self.t += 1000
        return self.t


def _official_messages(path: Path) -> list[tuple[str, int, bytes]]:
    with path.open("rb") as f:
        return [(ch.topic, m.log_time, m.data) for _s, ch, m in make_reader(f).iter_messages()]


def test_threads_write_at_once(tmp_path: Path) -> None:
    path = tmp_path / "threads.mcap"
    n_threads, n_each = 6, 400
    barrier = threading.Barrier(n_threads)

    def worker(k: int, rec: Recorder) -> None:
        barrier.wait()
        for i in range(n_each):
            rec.write("/can/rx", CanFrame(k, bytes([i % 256]), dlc=1, channel=f"t{k}"),
                      log_time_ns=T0 + i * n_threads + k)

    with Recorder(path, chunk_size=2048) as rec:
        threads = [threading.Thread(target=worker, args=(k, rec)) for k in range(n_threads)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    got = list(read_messages(path))
    assert len(got) == n_threads * n_each
    assert [r.log_time_ns for r in got] == sorted(T0 + j for j in range(n_threads * n_each))
    frames = [r.decode() for r in got]
    for k in range(n_threads):
        mine = [f.data[0] for f in frames if f.arbitration_id == k]
        assert mine == [i % 256 for i in range(n_each)]
    assert sorted(r.sequence for r in got) == list(range(n_threads * n_each))
    assert len(_official_messages(path)) == n_threads * n_each


class SteppedClock:
    """A monotonic clock (ns) that moves only when the test says so."""

    def __init__(self, start_ns: int = 0) -> None:
        self.t = start_ns

    def __call__(self) -> int:
        return self.t

    def advance(self, seconds: float) -> None:
        self.t += round(seconds * 1e9)


def _snapshot_messages(path: Path, tmp_path: Path) -> list[object]:
    snapshot = tmp_path / "snap.mcap"
    snapshot.write_bytes(path.read_bytes())  # a copy of the open file, as a crash leaves it
    return [r.decode() for r in read_messages(snapshot)]


def test_timer_closes_the_chunk_without_new_writes(tmp_path: Path) -> None:
    """With no further writes and the recorder still open, the message reaches the file half a
    flush interval after it was written, on the recorder's clock: not before, and the sync is
    reported once it is done (no race with the wall clock: the clock is injected and the test
    waits for the sync event)."""
    path = tmp_path / "live.mcap"
    clock = SteppedClock()
    syncs: list[SyncInfo] = []
    with Recorder(path, flush_interval_s=0.4, monotonic_ns=clock, on_sync=syncs.append) as rec:
        rec.write("/ptz/state", PtzState(1, 0.5, 0.1, 2.0), log_time_ns=T0)
        clock.advance(0.199_999_999)
        # not due: no sync however long the flush thread runs (a 0.3 s real wait is longer
        # than a wall-clock timer's 0.2 s, so such a timer would be caught here)
        assert not rec.wait_for_syncs(1, timeout_s=0.3)
        assert _snapshot_messages(path, tmp_path) == []
        clock.advance(0.000_000_001)  # due now
        assert rec.wait_for_syncs(1, timeout_s=30.0)
        assert _snapshot_messages(path, tmp_path) == [PtzState(1, 0.5, 0.1, 2.0)]
        stats = rec.stats()
        assert stats.syncs == 1
        assert stats.max_sync_latency_s == 0.2  # the clock did not move during the fsync
        assert syncs == [SyncInfo(path, 1, 1, 0.2)]
        # the next write starts a new interval from its own time
        rec.write("/ptz/state", PtzState(2), log_time_ns=T0 + 1)
        clock.advance(0.2)
        assert rec.wait_for_syncs(2, timeout_s=30.0)
        assert syncs[-1].messages_durable == 2 and len(_snapshot_messages(path, tmp_path)) == 2


def test_a_sync_past_the_bound_is_warned(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                         caplog: pytest.LogCaptureFixture) -> None:
    clock = SteppedClock()
    real_sync = McapFileWriter.sync

    def slow_sync(self: McapFileWriter) -> None:
        real_sync(self)
        clock.advance(0.5)  # the disk took 0.5 s (on the recorder's clock)

    monkeypatch.setattr(McapFileWriter, "sync", slow_sync)
    with Recorder(tmp_path / "slow.mcap", flush_interval_s=0.4, monotonic_ns=clock) as rec:
        rec.write("/ptz/state", PtzState(1), log_time_ns=T0)
        clock.advance(0.2)
        assert rec.wait_for_syncs(1, timeout_s=30.0)
        assert rec.stats().max_sync_latency_s == pytest.approx(0.7, abs=1e-9)
    assert "flush took 0.700 s, over the 0.400 s crash-loss bound" in caplog.text


def test_offline_mode_has_no_timer_and_chunks_by_log_time(tmp_path: Path) -> None:
    """Offline: chunk boundaries follow the data (size, log time), not the clock, so a pause
    while writing changes nothing; live: the timer closes a chunk when its clock says so."""
    def write(path: Path, mode: str, pause: Callable[[Recorder], None]) -> int:
        before = {t.name for t in threading.enumerate()}
        clock = SteppedClock()
        with Recorder(path, mode=mode, flush_interval_s=0.2, monotonic_ns=clock,
                      chunk_duration_s=1.0 if mode == "offline" else None) as rec:
            if mode == "offline":
                assert {t.name for t in threading.enumerate()} == before
            for i in range(50):  # 10 Hz for 5 s of log time
                rec.write("/ultrasound/range", UltrasoundRange(i, 1.0 + i / 100),
                          log_time_ns=T0 + i * 100_000_000)
                if i == 7:
                    clock.advance(0.1)
                    pause(rec)
            chunks = rec.stats().chunks
        return chunks

    def no_pause(rec: Recorder) -> None:
        pass

    def pause(rec: Recorder) -> None:
        time.sleep(0.3)

    def live_flush(rec: Recorder) -> None:
        assert rec.wait_for_syncs(1, timeout_s=30.0)

    a, b, c = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "c.mcap"
    assert write(a, "offline", no_pause) == write(b, "offline", pause) == 5  # one a log second
    assert a.read_bytes() == b.read_bytes()
    with a.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    assert [(ci.message_start_time - T0) // 10**8 for ci in summary.chunk_indexes] == [
        0, 10, 20, 30, 40]
    assert write(c, "live", live_flush) == 2  # the timer closed the chunk after message 7
    with pytest.raises(RecorderError, match="mode"):
        Recorder(tmp_path / "m.mcap", mode="batch")
    with pytest.raises(RecorderError, match="chunk_duration_s"):
        Recorder(tmp_path / "m.mcap", mode="offline", chunk_duration_s=0)


def test_split_by_size_names_and_content(tmp_path: Path) -> None:
    base = tmp_path / "run.mcap"
    rng = random.Random(1)
    with Recorder(base, split_bytes=20_000, chunk_size=4096) as rec:
        for i in range(300):
            payload = rng.randbytes(100)  # incompressible, so file size ~ bytes written
            rec.write("/ultrasound/serial/rx", SerialChunk(payload, "rx", "/dev/ttyS1"),
                      log_time_ns=T0 + i)
    assert len(rec.paths) >= 2
    assert [p.name for p in rec.paths] == [f"run_{i:04d}.mcap" for i in range(len(rec.paths))]
    for p in rec.paths[:-1]:
        assert 20_000 <= p.stat().st_size < 30_000
    assert sum(len(_official_messages(p)) for p in rec.paths) == 300
    merged = list(read_messages(rec.paths))
    assert [r.log_time_ns for r in merged] == [T0 + i for i in range(300)]
    assert [r.sequence for r in merged] == list(range(300))


def test_split_by_duration(tmp_path: Path) -> None:
    base = tmp_path / "d.mcap"
    with Recorder(base, split_duration_s=1.0) as rec:
        for i in range(35):  # 0.0 .. 3.4 s at 10 Hz
            rec.write("/ultrasound/range", UltrasoundRange(i, 1.0), log_time_ns=T0 + i * 10**8)
    counts = [len(_official_messages(p)) for p in rec.paths]
    assert counts == [10, 10, 10, 5]


def test_misuse_raises_typed_errors(tmp_path: Path) -> None:
    path = tmp_path / "m.mcap"
    rec = Recorder(path)
    with pytest.raises(RecorderError, match="log_time_ns"):
        rec.write("/ptz/state", PtzState(0), log_time_ns=1.5)  # type: ignore[arg-type]
    with pytest.raises(RecorderError, match="log_time_ns"):
        rec.write("/ptz/state", PtzState(0), log_time_ns=-1)
    # the common case (no publish time) decided apart: the same bounds and types
    with pytest.raises(RecorderError, match="log_time_ns"):
        rec.write("/ptz/state", PtzState(0), log_time_ns=2**64)
    with pytest.raises(RecorderError, match="log_time_ns"):
        rec.write("/ptz/state", PtzState(0), log_time_ns=True)
    with pytest.raises(RecorderError, match="publish_time_ns"):
        rec.write("/ptz/state", PtzState(0), log_time_ns=1, publish_time_ns=2**64)
    with pytest.raises(SchemaError, match="hil.PtzState"):
        rec.write("/can/rx", PtzState(0), log_time_ns=1)
    with pytest.raises(SchemaError):
        rec.write("/x", object(), log_time_ns=1)
    rec.write("/custom", PtzState(0), log_time_ns=1)
    with pytest.raises(SchemaError, match="recorded as hil.PtzState"):
        rec.write("/custom", UltrasoundRange(0), log_time_ns=2)
    rec.close()
    rec.close()  # idempotent
    with pytest.raises(RecorderError, match="closed"):
        rec.write("/ptz/state", PtzState(0), log_time_ns=3)
    with pytest.raises(RecorderError, match="exists"):
        Recorder(path)
    with pytest.raises(RecorderError, match="flush_interval_s"):
        Recorder(tmp_path / "z.mcap", flush_interval_s=0)
    assert [r.topic for r in read_messages(path)] == ["/custom"]


def test_can_tap_with_python_can_messages(tmp_path: Path) -> None:
    path = tmp_path / "tap.mcap"
    sent = [
        can.Message(arbitration_id=0x1D0, data=bytes(range(8)), is_extended_id=False,
                    timestamp=1700000000.250001, channel="vcan0"),
        can.Message(arbitration_id=0x18FF50E5, data=b"\x01\x02", is_extended_id=True,
                    timestamp=0.0),
        can.Message(arbitration_id=0x123, is_fd=True, bitrate_switch=True,
                    error_state_indicator=True, data=bytes(64), is_extended_id=False),
        can.Message(arbitration_id=0x7FF, is_remote_frame=True, dlc=4, is_extended_id=False),
    ]
    clock = ManualClock(T0)
    with Recorder(path) as rec:
        tap = RecorderTap(rec, clock=clock)
        for i, m in enumerate(sent):
            stamp_ns = round(m.timestamp * 1_000_000) * 1000
            tap.on_can_frame(m, "rx" if i % 2 == 0 else "tx", "can0", stamp_ns)
        tap.on_can_frame(sent[0], "sideways", "can0")  # invalid: counted, not raised
    assert tap.frames == 4 and tap.errors == 1
    got = list(read_messages(path))
    assert [r.topic for r in got] == ["/can/rx", "/can/tx", "/can/rx", "/can/tx"]
    frames = [r.decode() for r in got]
    assert frames[0] == CanFrame(0x1D0, bytes(range(8)), dlc=8, channel="can0", direction="rx",
                                 stamp_ns=1_700_000_000_250_001_000)
    assert got[0].publish_time_ns == 1_700_000_000_250_001_000
    assert got[0].log_time_ns == T0 + 1000
    assert frames[1].is_extended_id and frames[1].stamp_ns == 0
    assert got[1].publish_time_ns == got[1].log_time_ns == T0 + 2000
    assert frames[2].is_fd and frames[2].bitrate_switch and frames[2].error_state_indicator
    assert frames[2].dlc == 64
    assert frames[3].is_remote_frame and frames[3].dlc == 4 and frames[3].data == b""


def test_can_tap_on_a_virtual_bus(tmp_path: Path) -> None:
    """Frames received on a real python-can virtual bus, recorded through the tap."""
    path = tmp_path / "vbus.mcap"
    with Recorder(path) as rec, \
            can.Bus(interface="virtual", channel="logs-test", receive_own_messages=False) as a, \
            can.Bus(interface="virtual", channel="logs-test") as b:
        tap = RecorderTap(rec)
        for i in range(5):
            a.send(can.Message(arbitration_id=0x100 + i, data=[i] * 3, is_extended_id=False))
            msg = b.recv(timeout=1.0)
            assert msg is not None
            tap.on_can_frame(msg, "rx", "logs-test", round(msg.timestamp * 1e6) * 1000)
    frames = [r.decode() for r in read_messages(path, topics=["/can/rx"])]
    assert [(f.arbitration_id, f.data) for f in frames] == [(0x100 + i, bytes([i] * 3))
                                                           for i in range(5)]
    assert all(f.stamp_ns > 0 for f in frames)


def test_serial_tap_topics_and_times(tmp_path: Path) -> None:
    path = tmp_path / "serial.mcap"
    with Recorder(path) as rec:
        tap = RecorderTap(rec, clock=ManualClock(T0))
        tap.on_serial_chunk(b"R1234\r", "rx", "/dev/ttyUSB1", T0 + 5, "/ultrasound")
        tap.on_serial_chunk(b"\xff\x01", "tx", "/dev/ttyUSB0", topic_prefix="/ptz")
        tap.on_serial_chunk(b"", "rx", "/dev/ttyUSB0", topic_prefix="/ptz")  # nothing to log
        tap.on_serial_chunk(b"\x90\x41\xff", "rx", "/dev/ttyUSB0", T0 + 7, "/ptz/serial")
        tap.serial_prefixes["/dev/ttyS3"] = "/ultrasound"
        tap.on_serial_chunk(b"R0500\r", "rx", "/dev/ttyS3", T0 + 8, None)
        tap.on_serial_chunk(b"?", "tx", "/dev/ttyS9", T0 + 9, None)
    got = list(read_messages(path))
    assert [(r.topic, r.log_time_ns) for r in got] == [
        ("/ultrasound/serial/rx", T0 + 5), ("/ptz/serial/rx", T0 + 7),
        ("/ultrasound/serial/rx", T0 + 8), ("/serial/tx", T0 + 9),
        ("/ptz/serial/tx", T0 + 1000)]
    assert got[0].decode() == SerialChunk(b"R1234\r", "rx", "/dev/ttyUSB1")
    assert tap.chunks == 5 and tap.errors == 0


def test_tap_after_close_counts_errors(tmp_path: Path) -> None:
    rec = Recorder(tmp_path / "c.mcap")
    rec.close()
    tap = RecorderTap(rec)
    tap.on_serial_chunk(b"x", "rx", "p", T0, "/ultrasound")
    assert tap.errors == 1 and isinstance(tap.last_error, RecorderError)


def test_many_channels_in_one_chunk(tmp_path: Path) -> None:
    """600 topics in one chunk: 600 message indexes written after it, all readable."""
    path = tmp_path / "many.mcap"
    with Recorder(path) as rec:
        for i in range(600):
            rec.write(f"/head/{i}", PtzState(i, pan_rad=i / 100), log_time_ns=T0 + i)
    assert [(ch, t) for ch, t, _d in _official_messages(path)] == [
        (f"/head/{i}", T0 + i) for i in range(600)]
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and len(summary.chunk_indexes) == 1
    assert len(summary.chunk_indexes[0].message_index_offsets) == 600


def test_write_encoded_copies_a_record_through_unchanged(tmp_path: Path) -> None:
    """A record read from one log and written with ``write_encoded`` has the same bytes,
    schema and times in the other, and the official reader decodes it; the topic's schema
    and the times are checked as by ``write``."""
    src, dst = tmp_path / "src.mcap", tmp_path / "dst.mcap"
    with Recorder(src, mode="offline") as rec:
        rec.write("/ptz/state", PtzState(stamp_ns=T0, pan_rad=0.25, tilt_rad=-0.1, zoom=2.0),
                  log_time_ns=T0, publish_time_ns=T0 - 5)
    (r,) = list(read_messages([src]))
    assert r.channel.schema is not None
    with Recorder(dst, mode="offline") as rec:
        rec.write_encoded(r.topic, r.schema_name, r.channel.schema.data, r.data,
                          log_time_ns=r.log_time_ns, publish_time_ns=r.publish_time_ns)
        with pytest.raises(SchemaError):
            rec.write_encoded("/ptz/state", "foxglove.Log", b"", b"", log_time_ns=T0)
        with pytest.raises(RecorderError):
            rec.write_encoded(r.topic, r.schema_name, r.channel.schema.data, r.data,
                              log_time_ns=-1)
    (c,) = list(read_messages([dst]))
    assert (c.topic, c.schema_name, c.data, c.log_time_ns, c.publish_time_ns) == (
        r.topic, r.schema_name, r.data, r.log_time_ns, T0 - 5)
    assert c.decode().pan_rad == 0.25
    with open(dst, "rb") as f:
        (_, channel, message), = list(make_reader(f).iter_messages())
    assert channel.topic == "/ptz/state" and message.data == r.data


def test_a_failing_flush_is_kept_once_and_logged_once(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    """A full disk fails every flush after the first: the recorder keeps the first OSError in
    ``failure`` (what the live loop checks to stop), counts each one and logs one line, not
    one per flush (a full-disk ``hil record`` printed an ERROR a second until its end)."""
    clock = SteppedClock()

    def full(self: McapFileWriter) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(McapFileWriter, "finish_chunk", full)
    rec = Recorder(tmp_path / "full.mcap", flush_interval_s=0.4, monotonic_ns=clock)
    try:
        assert rec.failure is None and rec.flush_errors == 0
        for k in range(3):
            rec.write("/ptz/state", PtzState(k), log_time_ns=T0 + k)
            clock.advance(0.2)
            assert rec.wait_for_syncs(k + 1, timeout_s=30.0)
        assert isinstance(rec.failure, OSError) and rec.failure.errno == 28
        assert rec.flush_errors == 3
        assert caplog.text.count("cannot write chunk") == 1
    finally:
        monkeypatch.undo()
        rec.close()
