"""The chunk cache the readers of one file share: readers that move together decompress each
chunk once, the least recently used chunk goes first, a rewritten file is read afresh, and a
damaged chunk is reported by every reader (never kept)."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from logs import Recorder, read_messages
from logs.reader import CHUNK_CACHE, ChunkCache, McapFile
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


TOPICS = ("/a", "/b", "/c")


def _mixed(path: Path, items: list[tuple[int, int, int]], compression: str) -> Path:
    with Recorder(path, chunk_size=600, compression=compression, overwrite=True) as rec:
        for i, (topic, dt, _) in enumerate(items):
            rec.write(TOPICS[topic], PtzState(i, 0.5 * i), log_time_ns=T0 + dt)
    return path


def _stamp(data: bytes) -> int:
    from logs.schemas import decode

    return int(decode("hil.PtzState", data).stamp_ns)


def _read(path: Path, topics: list[str] | None, window: tuple[int, int] | None,
          ) -> tuple[list[tuple[object, ...]], int]:
    start, end = (None, None) if window is None else (T0 + window[0], T0 + window[1])
    stream = read_messages(path, topics=topics, start_ns=start, end_ns=end)
    got = [(r.topic, r.log_time_ns, r.publish_time_ns, r.sequence, r.data) for r in stream]
    return got, stream.reports[0].messages


@settings(max_examples=30, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(items=st.lists(st.tuples(st.integers(0, 2), st.integers(0, 5_000), st.just(0)),
                      min_size=1, max_size=120),
       topics=st.none() | st.lists(st.sampled_from(TOPICS), unique=True),
       window=st.none() | st.tuples(st.integers(0, 2_500), st.integers(2_500, 6_000)),
       compression=st.sampled_from(["zstd", ""]))
def test_the_walk_of_the_wanted_channels_equals_the_walk_of_every_message(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, items: list[tuple[int, int, int]],
        topics: list[str] | None, window: tuple[int, int] | None, compression: str) -> None:
    """A chunk's table (cached: a second reader uses the first one's) visits only the wanted
    channels' messages: the same records in the same order, the same count of messages, as
    the message-by-message walk, for any topics and time window, out-of-order times."""
    CHUNK_CACHE.clear()
    path = _mixed(tmp_path / f"m{len(items)}{compression}.mcap", items, compression)
    cold = _read(path, topics, window)  # computes (and caches) the tables
    warm = _read(path, topics, window)  # uses them
    with monkeypatch.context() as m:
        m.setattr(McapFile, "_walk_chunk", McapFile._walk_all)
        slow = _read(path, topics, window)
    assert cold == warm == slow
    expected = sorted(((T0 + dt, i, TOPICS[t]) for i, (t, dt, _) in enumerate(items)
                       if (topics is None or TOPICS[t] in topics)
                       and (window is None or window[0] <= dt < window[1])))
    # log-time order, ties in file order (a message's stamp_ns is its index)
    assert [(lt, _stamp(data), topic)
            for topic, lt, _, _, data in cold[0]] == expected
