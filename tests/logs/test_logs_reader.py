"""Reader: every shared MCAP file, merge order and filters, truncation, damage, arbitrary bytes."""

from __future__ import annotations

import contextlib
import json
import os
import random
from pathlib import Path

import pytest
from foxglove_schemas_protobuf.Log_pb2 import Log
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

from logs import Recorder, read_messages, recover
from logs.errors import (
    CorruptLogError,
    EmptyLogError,
    LogError,
    LogFileNotFoundError,
    MessageDecodeError,
    NotAFileError,
    NotMcapError,
    RecordLengthError,
    TruncatedLogError,
)
from logs.reader import McapFile
from logs.schemas import CanFrame, PtzState, SerialChunk

T0 = 1_700_000_000_000_000_000
FIXTURE_OK = [HealthCheck.function_scoped_fixture]  # tmp_path is reused: each example rewrites
CONFORMANCE = "mcap/conformance"


def _conformance_cases(root: Path) -> list[Path]:
    return sorted((root / CONFORMANCE).glob("*/*.mcap"))


def test_conformance_suite_counts_and_payloads(third_party_data: Path) -> None:
    """All 171 conformance files: every message the JSON lists, with its fields."""
    cases = _conformance_cases(third_party_data)
    assert len(cases) == 171
    for mcap in cases:
        expected = json.loads(mcap.with_suffix(".json").read_text())["records"]
        msgs = [dict(r["fields"]) for r in expected if r["type"] == "Message"]
        stream = read_messages(mcap)
        got = list(stream)
        assert stream.reports[0].status == "complete", mcap.name
        assert len(got) == len(msgs), mcap.name
        msgs.sort(key=lambda f: int(f["log_time"]))
        for rec, f in zip(got, msgs):
            assert rec.log_time_ns == int(f["log_time"]), mcap.name
            assert rec.publish_time_ns == int(f["publish_time"]), mcap.name
            assert rec.sequence == int(f["sequence"]), mcap.name
            assert rec.data == bytes(int(b) for b in f["data"]), mcap.name


def test_official_summary_reader_keyerror_cases_are_read(third_party_data: Path) -> None:
    """The files on which mcap 1.6's summary-based reader raises KeyError are read anyway."""
    failing = []
    for mcap in _conformance_cases(third_party_data):
        with mcap.open("rb") as f:
            try:
                list(make_reader(f).iter_messages())
            except KeyError:
                failing.append(mcap)
    assert len(failing) == 48
    for mcap in failing:
        expected = json.loads(mcap.with_suffix(".json").read_text())["records"]
        n = sum(1 for r in expected if r["type"] == "Message")
        assert len(list(read_messages(mcap))) == n


def _stream_count(path: Path) -> int:
    with path.open("rb") as f:
        return sum(1 for r in StreamReader(f).records if type(r).__name__ == "Message")


def test_rosbag2_and_rerun_files(third_party_data: Path) -> None:
    files = sorted((third_party_data / "mcap/rosbag2").glob("*.mcap"))
    assert len(files) >= 17  # DATA.md says 17; the folder holds 18
    files.append(third_party_data / "mcap/rerun_foxglove_log.mcap")
    for path in files:
        stream = read_messages(path)
        got = list(stream)
        assert stream.reports[0].status == "complete", path.name
        assert len(got) == _stream_count(path) > 0, path.name
        assert all(a.log_time_ns <= b.log_time_ns for a, b in zip(got, got[1:]))
        for rec in got:
            value = rec.decode()  # never raises for cdr / unknown encodings
            if rec.message_encoding != "protobuf":
                assert value == rec.data
    rerun = [r.decode() for r in read_messages(third_party_data / "mcap/rerun_foxglove_log.mcap")]
    assert all(isinstance(m, Log) for m in rerun)
    assert rerun[1].message == "This message has log level DEBUG"
    wrong = (third_party_data / "mcap/rosbag2"
             / "rosbag2_tests_resources_mcap_wrong_rmw_test_wrong_rmw_test_0.mcap")
    assert {r.message_encoding for r in read_messages(wrong)} == {"wrong_format"}


def test_rosbag2_zstd_counts_match_statistics(third_party_data: Path) -> None:
    for path in sorted((third_party_data / "mcap/rosbag2").glob("*.mcap")):
        with path.open("rb") as f:
            summary = make_reader(f).get_summary()
        if summary is None or summary.statistics is None:
            continue
        got = list(read_messages(path))
        assert len(got) == summary.statistics.message_count, path.name


def _write_two_files(tmp_path: Path) -> tuple[Path, Path]:
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    with Recorder(a, chunk_size=500) as ra, Recorder(b, chunk_size=500) as rb:
        for i in range(200):
            ra.write("/ptz/state", PtzState(i, 0.01 * i), log_time_ns=T0 + 2 * i)
            rb.write("/can/rx", CanFrame(i, b"\x00"), log_time_ns=T0 + 2 * i + 1)
        # out of order within a file (threads racing): still merged in log-time order
        ra.write("/ptz/state", PtzState(999), log_time_ns=T0 + 7)
    return a, b


def test_merge_order_and_filters(tmp_path: Path) -> None:
    a, b = _write_two_files(tmp_path)
    got = list(read_messages([b, a]))
    times = [r.log_time_ns for r in got]
    assert times == sorted(times) and len(times) == 401
    assert [r.topic for r in got[:4]] == ["/ptz/state", "/can/rx", "/ptz/state", "/can/rx"]
    only_can = list(read_messages([a, b], topics=["/can/rx"]))
    assert len(only_can) == 200 and {r.topic for r in only_can} == {"/can/rx"}
    window = list(read_messages([a, b], start_ns=T0 + 10, end_ns=T0 + 20))
    assert [r.log_time_ns for r in window] == list(range(T0 + 10, T0 + 20))
    assert list(read_messages(a, start_ns=T0 + 10**9)) == []


def _truncation_fixture(tmp_path: Path) -> tuple[Path, list[tuple[str, int]]]:
    path = tmp_path / "full.mcap"
    rng = random.Random(7)
    written: list[tuple[str, int]] = []
    with Recorder(path, chunk_size=8_000) as rec:
        for i in range(600):
            t = T0 + i * 1000
            rec.write("/can/rx", CanFrame(i % 0x7FF, rng.randbytes(8), dlc=8), log_time_ns=t)
            written.append(("/can/rx", t))
            if i % 20 == 0:
                rec.write("/ultrasound/serial/rx",
                          SerialChunk(rng.randbytes(3000)),
                          log_time_ns=t + 1)
                written.append(("/ultrasound/serial/rx", t + 1))
    return path, written


def _complete_messages_before(path: Path, cut: int) -> int:
    """Messages whose chunk (and message index) ends before ``cut``, by the official reader."""
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    n = 0
    for ci in summary.chunk_indexes:
        if ci.chunk_start_offset + ci.chunk_length <= cut:
            with path.open("rb") as f:
                f.seek(ci.chunk_start_offset)
                for r in StreamReader(f, skip_magic=True).records:
                    if type(r).__name__ == "Message":
                        n += 1
                    if type(r).__name__ == "MessageIndex":
                        break
    return n


@pytest.mark.parametrize("tenth", range(1, 10))
def test_truncated_at_each_tenth_recovers_every_complete_message(
    tmp_path: Path, tenth: int
) -> None:
    full, written = _truncation_fixture(tmp_path)
    data = full.read_bytes()
    cut = len(data) * tenth // 10
    part = tmp_path / "part.mcap"
    part.write_bytes(data[:cut])
    before = part.read_bytes()
    expected = _complete_messages_before(full, cut)
    assert expected > 0
    stream = read_messages(part)
    got = list(stream)
    rep = stream.reports[0]
    assert len(got) == expected
    assert rep.status == "truncated" and rep.stop_offset is not None and rep.stop_offset <= cut
    assert [(r.topic, r.log_time_ns) for r in got] == written[: len(got)]
    out = tmp_path / "out.mcap"
    report = recover(part, out)
    assert report.messages == expected
    with out.open("rb") as f:
        official = [(ch.topic, m.log_time, m.sequence) for _s, ch, m in
                    make_reader(f).iter_messages()]
    assert sorted(official) == sorted((r.topic, r.log_time_ns, r.sequence) for r in got)
    assert part.read_bytes() == before  # input untouched
    assert list(read_messages(out)) and read_messages(out).reports[0].status == "complete"
    with pytest.raises(TruncatedLogError, match="stopped at byte"):
        list(read_messages(part, strict=True))


def test_damaged_chunk_in_the_middle_is_dropped_and_reported(tmp_path: Path) -> None:
    full, _ = _truncation_fixture(tmp_path)
    with full.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    victim = summary.chunk_indexes[2]
    data = bytearray(full.read_bytes())
    data[victim.chunk_start_offset + victim.chunk_length - 10] ^= 0xFF  # inside the payload
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    stream = read_messages(bad)
    got = list(stream)
    rep = stream.reports[0]
    total = summary.statistics.message_count  # type: ignore[union-attr]
    assert rep.status == "damaged"
    assert [d.offset for d in rep.dropped] == [victim.chunk_start_offset]
    assert "bad chunk" in rep.dropped[0].reason
    lost = len(list(read_messages(full, start_ns=victim.message_start_time,
                                  end_ns=victim.message_end_time + 1)))
    assert total - lost <= len(got) < total
    with pytest.raises(CorruptLogError):
        list(read_messages(bad, strict=True))


def test_garbage_length_resyncs_at_next_chunk(tmp_path: Path) -> None:
    full, _ = _truncation_fixture(tmp_path)
    with full.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    victim = summary.chunk_indexes[1]
    data = bytearray(full.read_bytes())
    data[victim.chunk_start_offset + 1: victim.chunk_start_offset + 9] = b"\xff" * 8
    bad = tmp_path / "len.mcap"
    bad.write_bytes(bytes(data))
    stream = read_messages(bad)
    got = list(stream)
    rep = stream.reports[0]
    assert rep.status == "damaged" and "larger than the file" in rep.dropped[0].reason
    assert rep.dropped[0].offset == victim.chunk_start_offset
    # everything but that chunk is there
    lost = len(list(read_messages(full, start_ns=victim.message_start_time,
                                  end_ns=victim.message_end_time + 1)))
    assert len(got) == summary.statistics.message_count - lost  # type: ignore[union-attr]


def test_bad_inputs_raise_typed_errors(tmp_path: Path) -> None:
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    text = tmp_path / "notes.mcap"
    text.write_text("hello, not mcap\n")
    short = tmp_path / "short.mcap"
    short.write_bytes(b"\x89MC")
    huge = tmp_path / "huge.mcap"
    huge.write_bytes(b"\x89MCAP0\r\n" + b"\x01" + (10**12).to_bytes(8, "little") + b"abc")
    cut = tmp_path / "cut.mcap"
    with Recorder(tmp_path / "ok.mcap") as rec:
        rec.write("/ptz/state", PtzState(1), log_time_ns=T0)
    cut.write_bytes((tmp_path / "ok.mcap").read_bytes()[:40])
    with pytest.raises(LogFileNotFoundError):
        read_messages(tmp_path / "missing.mcap")
    with pytest.raises(NotAFileError):
        read_messages(tmp_path)
    with pytest.raises(EmptyLogError):
        read_messages(empty)
    with pytest.raises(NotMcapError, match="bad magic"):
        read_messages(text)
    with pytest.raises(TruncatedLogError):
        read_messages(short)
    with pytest.raises(RecordLengthError, match="larger than the file"):
        list(read_messages(huge, strict=True))
    with pytest.raises(TruncatedLogError, match="inside a record"):
        list(read_messages(cut, strict=True))


def test_decode_errors_are_typed(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    with Recorder(path) as rec:
        rec.write("/ptz/state", PtzState(1), log_time_ns=T0)
    data = bytearray(path.read_bytes())
    with McapFile(path) as f:
        (rec0,) = list(f.iter_messages())
    broken = type(rec0)(rec0.topic, rec0.schema_name, rec0.message_encoding, rec0.log_time_ns,
                        rec0.publish_time_ns, rec0.sequence, b"\xff\xff", rec0.channel,
                        rec0.path)
    with pytest.raises(MessageDecodeError):
        broken.decode()
    assert bytes(data) == path.read_bytes()


@settings(max_examples=300, deadline=None, suppress_health_check=FIXTURE_OK)
@given(body=st.binary(max_size=400), with_magic=st.booleans())
def test_reader_on_arbitrary_bytes_raises_only_log_errors(
    tmp_path: Path, body: bytes, with_magic: bool
) -> None:
    path = tmp_path / "fuzz.mcap"
    path.write_bytes((b"\x89MCAP0\r\n" if with_magic else b"") + body)
    try:
        stream = read_messages(path)
        for rec in stream:
            with contextlib.suppress(MessageDecodeError):
                rec.decode()
        assert stream.reports[0].status in ("complete", "truncated", "damaged")
        list(read_messages(path, strict=True))
    except LogError:
        pass


@settings(max_examples=150, deadline=None, suppress_health_check=FIXTURE_OK)
@given(data=st.data())
def test_reader_on_mutated_real_file_raises_only_log_errors(tmp_path: Path,
                                                           data: st.DataObject) -> None:
    src = tmp_path / "src.mcap"
    if not src.exists():
        with Recorder(src, chunk_size=300) as rec:
            for i in range(40):
                rec.write("/can/rx", CanFrame(i, bytes([i]) * 8, dlc=8), log_time_ns=T0 + i)
    raw = bytearray(src.read_bytes())
    for _ in range(data.draw(st.integers(1, 8))):
        pos = data.draw(st.integers(0, len(raw) - 1))
        raw[pos] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(raw)))
    path = tmp_path / "mut.mcap"
    path.write_bytes(bytes(raw[:cut]))
    try:
        for record in read_messages(path):
            with contextlib.suppress(MessageDecodeError):
                record.decode()
    except LogError:
        pass
    finally:
        os.unlink(path)


def test_lz4_chunks_and_json_messages_from_the_official_writer(tmp_path: Path) -> None:
    from mcap.writer import CompressionType, Writer

    path = tmp_path / "lz4.mcap"
    with path.open("wb") as f:
        w = Writer(f, compression=CompressionType.LZ4, chunk_size=256)
        w.start()
        sid = w.register_schema("Count", "jsonschema", b'{"type": "object"}')
        cid = w.register_channel("/count", "json", sid)
        for i in range(100):
            w.add_message(cid, T0 + i, json.dumps({"i": i}).encode(), T0 + i)
        w.finish()
    stream = read_messages(path)
    assert [r.decode() for r in stream] == [{"i": i} for i in range(100)]
    rep = stream.reports[0]
    assert rep.status == "complete" and rep.compression == {"lz4"} and rep.chunks > 1


def _chunk_claiming(path: Path, claimed: int) -> int:
    """A zstd MCAP (100 messages, one chunk) whose chunk is recompressed without the frame's
    content size and whose header claims ``claimed`` uncompressed bytes; returns the real
    size."""
    import io
    import struct

    import zstandard
    from mcap.writer import CompressionType, Writer

    buf = io.BytesIO()
    w = Writer(buf, compression=CompressionType.ZSTD)
    w.start()
    cid = w.register_channel("/t", "json", w.register_schema("s", "jsonschema", b"{}"))
    for i in range(100):
        w.add_message(cid, log_time=i, publish_time=i, data=b'{"a": 1}')
    w.finish()
    data = buf.getvalue()
    pos = 8
    while data[pos] != 0x06:  # the chunk
        pos += 9 + struct.unpack_from("<Q", data, pos + 1)[0]
    length = struct.unpack_from("<Q", data, pos + 1)[0]
    body = data[pos + 9:pos + 9 + length]
    start, end = struct.unpack_from("<QQ", body, 0)
    n = struct.unpack_from("<I", body, 28)[0]
    records_len = struct.unpack_from("<Q", body, 32 + n)[0]
    raw = zstandard.ZstdDecompressor().decompress(body[40 + n:40 + n + records_len])
    packed = zstandard.ZstdCompressor(write_content_size=False).compress(raw)
    chunk = (struct.pack("<QQQI", start, end, claimed, 0) + struct.pack("<I", 4) + b"zstd"
             + struct.pack("<Q", len(packed)) + packed)
    path.write_bytes(data[:pos] + bytes([0x06]) + struct.pack("<Q", len(chunk)) + chunk
                     + data[pos + 9 + length:])
    return len(raw)


def test_a_chunk_that_claims_a_terabyte_is_dropped_not_allocated(tmp_path: Path) -> None:
    """zstd gives a frame without a content size an output buffer of the chunk header's size:
    a claim of 1 TB was a MemoryError out of every reader (an internal error of hil log
    info). More than a zstd frame of that length can hold: the chunk is dropped, named."""
    bomb = tmp_path / "bomb.mcap"
    _chunk_claiming(bomb, 1 << 40)
    with read_messages([bomb]) as stream:
        assert list(stream) == []
        report = stream.reports[0]
    assert report.status == "damaged" and len(report.dropped) == 1
    assert "says 1099511627776 bytes uncompressed, more than" in report.dropped[0].reason
    with pytest.raises(CorruptLogError, match="1 record"):
        list(read_messages([bomb], strict=True))
    honest = tmp_path / "honest.mcap"
    size = _chunk_claiming(honest, 0)
    _chunk_claiming(honest, size)  # the true size, no content size in the frame: readable
    assert len(list(read_messages([honest]))) == 100
