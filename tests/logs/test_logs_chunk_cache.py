"""The chunk cache the readers of one file share: readers that move together decompress each
chunk once, the least recently used chunk goes first, a rewritten file is read afresh, and a
damaged chunk is reported by every reader (never kept)."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest
from mcap.reader import make_reader

from logs import Recorder, read_messages
from logs.reader import CHUNK_CACHE, ChunkCache
from logs.schemas import PtzState

T0 = 1_700_000_000_000_000_000


@pytest.fixture(autouse=True)
def fresh_cache() -> Iterator[None]:
    CHUNK_CACHE.clear()
    hits, misses = CHUNK_CACHE.hits, CHUNK_CACHE.misses
    CHUNK_CACHE.hits = CHUNK_CACHE.misses = 0  # this test's own counts
    yield
    CHUNK_CACHE.clear()
    CHUNK_CACHE.hits, CHUNK_CACHE.misses = hits, misses


def _write(path: Path, n: int = 400, pan: float = 0.01) -> Path:
    with Recorder(path, chunk_size=2_000) as rec:
        for i in range(n):
            rec.write("/ptz/state", PtzState(i, pan * i), log_time_ns=T0 + 1_000 * i)
            rec.write("/ptz/other", PtzState(i, -pan * i), log_time_ns=T0 + 1_000 * i + 1)
    return path


def _chunks(path: Path) -> int:
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return len(summary.chunk_indexes)


def test_the_lru_keeps_the_recent_chunks_within_its_budget() -> None:
    cache = ChunkCache(max_bytes=20)  # records and contents both count
    cache.put((1,), b"r1", b"aaaa")
    cache.put((2,), b"r2", b"bbbb")
    assert cache.get((1,), b"r1") == b"aaaa"  # 1 is now the most recent
    cache.put((3,), b"r3", b"cccccccc")  # 22 bytes: 2 goes
    assert cache.get((2,), b"r2") is None and cache.get((1,), b"r1") == b"aaaa"
    assert cache.get((3,), b"r3") == b"cccccccc"
    assert cache.get((3,), b"rX") is None  # other record bytes at that key: not used
    cache.put((4,), b"r4", b"x" * 19)  # larger than the whole budget: not kept
    assert cache.get((4,), b"r4") is None
    assert (cache.hits, cache.misses) == (3, 3)
    off = ChunkCache(max_bytes=0)
    off.put((1,), b"r", b"a")
    assert off.get((1,), b"r") is None


def test_readers_moving_together_decompress_each_chunk_once(tmp_path: Path) -> None:
    path = _write(tmp_path / "a.mcap")
    n_chunks = _chunks(path)
    assert n_chunks >= 10
    with read_messages(path, topics=["/ptz/state"]) as a, \
            read_messages(path, topics=["/ptz/other"]) as b:
        got_a, got_b = [], []
        for ra, rb in zip(a, b, strict=True):  # in step, as a replay's readers are
            got_a.append(ra.decode().pan_rad)
            got_b.append(rb.decode().pan_rad)
    assert got_a == [0.01 * i for i in range(400)]
    assert got_b == [-0.01 * i for i in range(400)]
    assert CHUNK_CACHE.misses == n_chunks and CHUNK_CACHE.hits == n_chunks


def test_a_rewritten_file_is_read_afresh(tmp_path: Path) -> None:
    path = _write(tmp_path / "a.mcap")
    first = [r.decode().pan_rad for r in read_messages(path, topics=["/ptz/state"])]
    st = path.stat()
    _write(tmp_path / "b.mcap", pan=0.02).replace(path)  # same size, new content
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 1))
    second = [r.decode().pan_rad for r in read_messages(path, topics=["/ptz/state"])]
    assert first == [0.01 * i for i in range(400)]
    assert second == [0.02 * i for i in range(400)]


def test_a_file_edited_in_place_at_the_same_size_and_time_is_read_afresh(tmp_path: Path) -> None:
    path = _write(tmp_path / "a.mcap")
    good = [r.decode().pan_rad for r in read_messages(path, topics=["/ptz/state"])]
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    victim = summary.chunk_indexes[3]
    st = path.stat()
    with path.open("r+b") as f:  # the same inode, the same size
        f.seek(victim.chunk_start_offset + victim.chunk_length - 10)
        byte = f.read(1)
        f.seek(-1, os.SEEK_CUR)
        f.write(bytes([byte[0] ^ 0xFF]))
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))  # and the same modification time
    assert path.stat().st_mtime_ns == st.st_mtime_ns and path.stat().st_size == st.st_size
    stream = read_messages(path)
    got = list(stream)
    assert [d.offset for d in stream.reports[0].dropped] == [victim.chunk_start_offset]
    assert len(good) == 400 and len(got) < 800


def test_a_damaged_chunk_is_reported_by_every_reader(tmp_path: Path) -> None:
    path = _write(tmp_path / "a.mcap")
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    victim = summary.chunk_indexes[3]
    data = bytearray(path.read_bytes())
    data[victim.chunk_start_offset + victim.chunk_length - 10] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    counts = []
    for _ in range(2):
        stream = read_messages(bad)
        counts.append(len(list(stream)))
        rep = stream.reports[0]
        assert [d.offset for d in rep.dropped] == [victim.chunk_start_offset]
        assert rep.status == "damaged"
    assert counts[0] == counts[1] < 800
