"""Read MCAP files written by anyone, complete, truncated or damaged, in log-time order.

Every read is a streaming read in two passes over a memory map, so the summary is never needed
(mcap 1.6's summary-based reader raises KeyError on files whose summary has chunk indexes but
no channels; a streaming read has no such case):

1. a framing scan hops from record to record (the record header of :mod:`logs.wire`) and notes,
   for every chunk and top-level message, its offset and earliest log time. It stops where the
   framing ends: a cut record or missing footer (truncated), or a length beyond the file
   (damaged; it then looks for the next intact chunk to carry on from). The summary section,
   when there is one, is checked against what the scan found (chunk indexes, message index
   offsets, summary offsets, footer, statistics): a summary that disagrees is reported, since
   indexed readers trust it;
2. records are decoded in file order, one chunk at a time and streamed within the chunk: a
   first walk over the decompressed chunk checks its framing and collects its message times,
   the second hands messages out one by one. A message is released once no later record can
   hold an earlier one (the minimum of the chunk's later messages and of the later chunks'
   start times), which gives exact log-time order with memory bounded by one chunk and how
   much the chunks overlap. Pages of the map already read are given back (``MADV_DONTNEED``),
   so the resident memory stays bounded for files of any size.

A chunk that does not decompress or fails its CRC, and any malformed record, is skipped and
listed in the file's :class:`ReadReport` (``dropped``); a chunk whose messages lie outside its
header's time range is listed in ``inconsistent`` and a message that could only be handed out
after a later one is counted in ``out_of_order``: nothing is dropped or misordered silently.
"""

from __future__ import annotations

import contextlib
import heapq
import importlib
import json
import logging
import mmap
import os
import re
import struct
import threading
import zlib
from collections import Counter, OrderedDict
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from io import BytesIO
from itertools import accumulate, chain
from pathlib import Path
from typing import Any

import zstandard
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import DecodeError
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.records import (
    Attachment,
    Channel,
    ChunkIndex,
    Metadata,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import get_chunk_data_stream

from logs.errors import (
    ChunkTimeError,
    CorruptLogError,
    EmptyLogError,
    LogError,
    LogFileNotFoundError,
    MessageDecodeError,
    NotAFileError,
    NotMcapError,
    RecordLengthError,
    SchemaDecodeError,
    SummaryMismatchError,
    TruncatedLogError,
)
from logs.schemas import CODEC
from logs.wire import (
    FOOTER,
    FOOTER_CRC_COVERED,
    MAGIC,
    MESSAGE_FIXED,
    MESSAGE_INDEX_FIXED,
    MESSAGE_LOG_TIME_OFFSET,
    MESSAGE_RECORD_HEAD,
    RECORD_HEADER,
    RECORD_HEADER_SIZE,
    U64,
    ChunkHeader,
    Opcode,
    read_chunk_header,
)

log = logging.getLogger(__name__)

_HS = RECORD_HEADER_SIZE
_MESSAGE_MIN = _HS + MESSAGE_FIXED.size  # smallest message record (empty data)
_NEVER = 2**64
_OP_MESSAGE = int(Opcode.MESSAGE)
_OP_CHUNK = int(Opcode.CHUNK)
_TOP_LEVEL_UNITS = (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.HEADER, Opcode.ATTACHMENT,
                    Opcode.METADATA)
_SUMMARY_KINDS = (Opcode.DATA_END, Opcode.SCHEMA, Opcode.CHANNEL, Opcode.STATISTICS,
                  Opcode.CHUNK_INDEX, Opcode.ATTACHMENT_INDEX, Opcode.METADATA_INDEX,
                  Opcode.SUMMARY_OFFSET, Opcode.HEADER, Opcode.ATTACHMENT, Opcode.METADATA)
# what malformed bytes raise while records are parsed: our own checks, struct, utf-8 and
# other ValueErrors, sizes beyond C integers (OverflowError), mcap's record readers
# (EndOfFile), zstd, lz4 (RuntimeError)
_MALFORMED = (LogError, struct.error, ValueError, ArithmeticError, McapError,
              zstandard.ZstdError, RuntimeError)
_RELEASE_BYTES = 4 << 20  # give mapped pages back after this many bytes were read
_PAGE = mmap.PAGESIZE
_MAX_PROBLEMS = 100  # index problems kept per file (the count goes on)


@dataclass(frozen=True, slots=True)
class Dropped:
    """A record the reader skipped: where, how long, why, and how many messages it held (None
    when unknown)."""

    offset: int
    length: int
    reason: str
    messages: int | None = None


@dataclass(frozen=True, slots=True)
class Inconsistency:
    """A chunk whose messages disagree with its header: where and how."""

    offset: int
    reason: str


@dataclass(slots=True)
class ReadReport:
    """What reading one file found. ``stop_offset``/``reason`` say where and why the framing
    ended early (None for a complete file); ``dropped`` lists skipped records;
    ``inconsistent`` the chunks whose messages lie outside their header's time range;
    ``out_of_order`` counts messages handed out after a later one (only possible in such a
    chunk); ``index_problems`` says where the summary disagrees with the data."""

    path: Path
    size_bytes: int
    has_footer: bool = False
    stop_offset: int | None = None
    reason: str | None = None
    dropped: list[Dropped] = field(default_factory=list)
    messages: int = 0  # messages decoded so far (all topics and times of the records read)
    chunks: int = 0
    compression: set[str] = field(default_factory=set)
    profile: str = ""
    library: str = ""
    inconsistent: list[Inconsistency] = field(default_factory=list)
    out_of_order: int = 0
    index_problems: list[str] = field(default_factory=list)
    index_problem_count: int = 0

    @property
    def truncated(self) -> bool:
        return self.stop_offset is not None or not self.has_footer

    @property
    def damaged(self) -> bool:
        return bool(self.dropped or self.inconsistent or self.out_of_order)

    @property
    def index_ok(self) -> bool:
        return self.index_problem_count == 0

    @property
    def status(self) -> str:
        """``complete``, ``truncated``, ``damaged`` (data skipped, or chunk times that
        disagree with the messages) or ``index-damaged`` (the data is whole but the summary
        disagrees with it)."""
        if self.damaged:
            return "damaged"
        if self.truncated:
            return "truncated"
        return "complete" if self.index_ok else "index-damaged"

    def add_index_problem(self, text: str) -> None:
        self.index_problem_count += 1
        if len(self.index_problems) < _MAX_PROBLEMS:
            self.index_problems.append(text)

    def describe(self, *, hint: bool = True) -> str:
        """One line: the status and, when not complete, where and why (and, with ``hint``,
        that ``hil log recover`` repairs what it can)."""
        if self.status == "complete":
            return f"{self.path}: complete"
        parts = [f"{self.path}: {self.status}"]
        if self.stop_offset is not None:
            parts.append(f"stopped at byte {self.stop_offset} of {self.size_bytes}: {self.reason}")
        elif not self.has_footer:
            parts.append("no footer")
        if self.dropped:
            lost = sum(d.messages or 0 for d in self.dropped)
            parts.append(f"{len(self.dropped)} record(s) dropped ({lost} message(s) known lost)")
        if self.inconsistent:
            first = self.inconsistent[0]
            more = len(self.inconsistent) - 1
            parts.append(f"chunk at byte {first.offset}: {first.reason}"
                         + (f" (and {more} more chunk(s))" if more else ""))
        if self.out_of_order:
            parts.append(f"{self.out_of_order} message(s) came out of log-time order")
        if self.index_problem_count:
            more = self.index_problem_count - 1
            parts.append(f"index disagrees with the data: {self.index_problems[0]}"
                         + (f" (and {more} more)" if more else ""))
        if hint and (self.inconsistent or self.out_of_order or self.index_problem_count) \
                and not self.truncated and not self.dropped:
            parts.append("`hil log recover` writes a repaired copy")
        return "; ".join(parts)

    def error(self) -> LogError:
        """The typed error for a file that is not complete."""
        text = self.describe()
        reasons = [self.reason or ""] + [d.reason for d in self.dropped]
        if any(r.startswith("record length") for r in reasons):
            return RecordLengthError(text)
        if self.dropped:
            return CorruptLogError(text)
        if self.inconsistent or self.out_of_order:
            return ChunkTimeError(text)
        if self.truncated:
            return TruncatedLogError(text)
        return SummaryMismatchError(text)


@dataclass(frozen=True, slots=True)
class SchemaInfo:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True, slots=True)
class ChannelInfo:
    id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]
    schema: SchemaInfo | None


class RawFallback:
    """Opt-in for :meth:`LogRecord.decode`: a message that does not decode comes back as its
    raw bytes instead of raising, and is counted here (``count``, ``by_schema``,
    ``last_error``)."""

    def __init__(self) -> None:
        self.count = 0
        self.by_schema: Counter[str] = Counter()
        self.last_error: MessageDecodeError | None = None

    def record(self, schema_name: str, error: MessageDecodeError) -> None:
        self.count += 1
        self.by_schema[schema_name] += 1
        self.last_error = error


@dataclass(frozen=True, slots=True)
class LogRecord:
    """One message. Times are integer ns since the Unix epoch (as written)."""

    topic: str
    schema_name: str
    message_encoding: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes
    channel: ChannelInfo
    path: Path

    @property
    def schema_encoding(self) -> str:
        return self.channel.schema.encoding if self.channel.schema else ""

    def decode(self, *, fallback: RawFallback | None = None) -> Any:
        """A dataclass for ``hil.*`` schemas, a protobuf message for other protobuf schemas
        (``foxglove.*`` from foxglove_schemas_protobuf, else built from the file's
        descriptors), a ``dict``/list for ``json``, and the raw bytes for encodings this reader
        does not decode (ros2 ``cdr``, unknown ones).

        Raises :class:`MessageDecodeError` when the bytes do not parse with the schema, and its
        subclass :class:`SchemaDecodeError` when the schema gives no decoder (bad descriptors,
        missing dependency or type, a protobuf channel without a protobuf schema). With
        ``fallback`` the raw bytes are returned instead and the failure counted in it."""
        try:
            return self._decode()
        except MessageDecodeError as exc:
            if fallback is None:
                raise
            fallback.record(self.schema_name, exc)
            return self.data

    def _decode(self) -> Any:
        enc = self.message_encoding
        if enc == "protobuf":
            schema = self.channel.schema
            if schema is None or schema.encoding != "protobuf":
                kind = "no schema" if schema is None else f"a {schema.encoding!r} schema"
                raise SchemaDecodeError(f"{self.topic}: protobuf message with {kind}")
            if CODEC.dataclass_for(schema.name) is not None:
                try:
                    return CODEC.decode(schema.name, self.data)
                except LogError as exc:
                    raise MessageDecodeError(f"{self.topic}: {exc}") from exc
            cls = protobuf_class(schema.name, schema.data, topic=self.topic)
            msg = cls()
            try:
                msg.ParseFromString(self.data)
            except DecodeError as exc:
                raise MessageDecodeError(f"{self.topic}: bad {schema.name}: {exc}") from exc
            return msg
        if enc == "json":
            try:
                return json.loads(self.data)
            except ValueError as exc:
                raise MessageDecodeError(f"{self.topic}: bad JSON: {exc}") from exc
        return self.data


# LogRecord is frozen; its generated __init__ sets each field through object.__setattr__,
# which costs more than the whole rest of the read path. The reader fills the slots directly.
_set_topic, _set_schema, _set_enc, _set_lt, _set_pt, _set_seq, _set_data, _set_ch, _set_path = (
    getattr(LogRecord, f).__set__ for f in (
        "topic", "schema_name", "message_encoding", "log_time_ns", "publish_time_ns",
        "sequence", "data", "channel", "path"))
_new = object.__new__


def _record(ch: ChannelInfo, schema_name: str, lt: int, pt: int, seq: int, data: bytes,
            path: Path) -> LogRecord:
    rec = _new(LogRecord)
    _set_topic(rec, ch.topic)
    _set_schema(rec, schema_name)
    _set_enc(rec, ch.message_encoding)
    _set_lt(rec, lt)
    _set_pt(rec, pt)
    _set_seq(rec, seq)
    _set_data(rec, data)
    _set_ch(rec, ch)
    _set_path(rec, path)
    return rec


_FOXGLOVE_NAME = re.compile(r"foxglove\.([A-Za-z0-9]+)")


def protobuf_class(name: str, fds_bytes: bytes, *, topic: str = "") -> Any:
    """The message class for a protobuf schema: foxglove's own package when it has the type,
    else built from the file's FileDescriptorSet. Raises :class:`SchemaDecodeError` saying why
    neither works (the outcome is cached per schema)."""
    cls, reason = _protobuf_class(name, fds_bytes)
    if cls is None:
        where = f"{topic}: " if topic else ""
        raise SchemaDecodeError(f"{where}schema {name}: {reason}")
    return cls


@lru_cache(maxsize=256)
def _protobuf_class(name: str, fds_bytes: bytes) -> tuple[Any, str]:
    m = _FOXGLOVE_NAME.fullmatch(name)
    if m:
        try:
            module = importlib.import_module(f"foxglove_schemas_protobuf.{m.group(1)}_pb2")
            return getattr(module, m.group(1)), ""
        except (ImportError, AttributeError):
            pass  # not one of foxglove's types: the file's own descriptors may have it
    try:
        fds = descriptor_pb2.FileDescriptorSet.FromString(fds_bytes)
    except DecodeError as exc:
        return None, f"the FileDescriptorSet does not parse ({exc})"
    pool = descriptor_pool.DescriptorPool()
    pending = list(fds.file)
    errors: dict[str, str] = {}
    while pending:  # add files once their dependencies are in the pool
        progress = False
        for f in list(pending):
            try:
                pool.Add(f)
            except TypeError as exc:  # a dependency not (yet) in the pool, or a bad file
                errors[f.name] = str(exc)
                continue
            pending.remove(f)
            progress = True
        if not progress:
            break
    try:
        descriptor = pool.FindMessageTypeByName(name)
    except KeyError:
        why = "; ".join(f"{k}: {v}" for k, v in errors.items() if any(
            p.name == k for p in pending))
        return None, "type not in the FileDescriptorSet" + (f" ({why})" if why else "")
    return message_factory.GetMessageClass(descriptor), ""


# -- opening -----------------------------------------------------------------------------------
def open_checked(path: str | os.PathLike[str]) -> tuple[Path, int]:
    """Check that ``path`` is a non-empty regular file starting with the MCAP magic."""
    p = Path(path)
    if not p.exists():
        raise LogFileNotFoundError(f"{p}: no such file")
    if not p.is_file():
        raise NotAFileError(f"{p}: is a directory, not an MCAP file" if p.is_dir()
                            else f"{p}: not a regular file")
    size = p.stat().st_size
    if size == 0:
        raise EmptyLogError(f"{p}: empty file (0 bytes), not MCAP")
    with p.open("rb") as f:
        head = f.read(len(MAGIC))
    if head != MAGIC:
        if MAGIC.startswith(head):
            raise TruncatedLogError(f"{p}: cut inside the MCAP magic ({size} bytes)")
        raise NotMcapError(f"{p}: not an MCAP file (bad magic {head[:8]!r})")
    return p, size


@dataclass(slots=True)
class _Unit:
    offset: int
    opcode: int
    length: int  # content length (after the record header)
    start_ns: int  # earliest log time it may hold (_NEVER when it holds no message)
    end_ns: int
    chunk: ChunkHeader | None = None


@dataclass(frozen=True, slots=True)
class _Footer:
    offset: int
    summary_start: int
    summary_offset_start: int
    summary_crc: int


#: the most a zstd frame can expand (an RLE block: 4 bytes for 128 KiB), and room for headers
_ZSTD_MAX_RATIO = 32768
_ZSTD_SLACK = 1 << 20


def _decompress(compression: str, payload: Any, size: int, crc: int, chunk: Any) -> bytes:
    if compression == "zstd" and size > _ZSTD_MAX_RATIO * len(payload) + _ZSTD_SLACK:
        # a frame without its content size gets an output buffer of the header's size: a
        # claim of 1 TB was a MemoryError (an internal error of every reader)
        raise CorruptLogError(f"chunk header says {size} bytes uncompressed, more than "
                              f"{len(payload)} zstd bytes can hold")
    try:
        if compression == "":
            data = payload
        elif compression == "zstd":
            data = zstandard.ZstdDecompressor().decompress(payload, max_output_size=size)
        else:  # lz4 and whatever else mcap supports
            stream, _ = get_chunk_data_stream(chunk, validate_crc=False)
            data = stream.read(size) if size else b""
    except MemoryError:
        raise CorruptLogError(f"chunk header says {size} bytes uncompressed: more than this "
                              "machine can hold") from None
    if len(data) != size:
        raise CorruptLogError(f"chunk decompressed to {len(data)} bytes, header says {size}")
    if crc and zlib.crc32(data) != crc:
        raise CorruptLogError("chunk CRC mismatch")
    return data


def _parse(cls: Any, body: bytes) -> Any:
    return cls.read(ReadDataStream(BytesIO(body)))


class ChunkCache:
    """Decompressed, CRC-checked chunks shared by the readers of one file in this process.

    A replay reads its log with several readers at once (the event stream, the CAN bus, the
    PTZ port, the camera, the truth): without sharing, each decompressed and checked every
    chunk again (6 passes over the demo's 40 chunks). Keys are the file's identity (device,
    inode, size, modification time in ns) and the chunk's offset; an entry holds the chunk
    record's bytes as they were read and is used only when the file still holds exactly those
    bytes there (one memory compare), so a file edited in place, even within its clock's
    granularity and at the same size, is read afresh. Least recently used chunks go first
    beyond ``max_bytes`` (records and contents counted); 0 turns the cache off. A chunk that
    fails its checks is not kept: each reader reports it. An entry also keeps the chunk's
    :class:`_ChunkTable` once a reader has checked its records (:meth:`table`,
    :meth:`set_table`): the next readers skip that pass and the messages of other topics."""

    def __init__(self, max_bytes: int = 16 * 1024 * 1024) -> None:
        self.max_bytes = max_bytes
        #: key -> [record, contents, table or None]
        self._items: OrderedDict[tuple[int, ...], list[Any]] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()
        self.hits = self.misses = 0

    def get(self, key: tuple[int, ...], record: bytes) -> bytes | None:
        """The contents kept for ``key`` if they were read from the same ``record`` bytes."""
        with self._lock:
            item = self._items.get(key)
            if item is None or item[0] != record:
                self.misses += 1
                return None
            self._items.move_to_end(key)
            self.hits += 1
            return item[1]  # type: ignore[no-any-return]

    def table(self, key: tuple[int, ...], data: bytes) -> _ChunkTable | None:
        """The table kept with the entry of ``key`` whose contents are ``data`` (that
        object), or None."""
        with self._lock:
            item = self._items.get(key)
            return item[2] if item is not None and item[1] is data else None

    def set_table(self, key: tuple[int, ...], data: bytes, table: _ChunkTable) -> None:
        """Keep ``table`` with the entry of ``key`` if its contents are ``data`` (counted in
        the budget: 64 bytes a message)."""
        with self._lock:
            item = self._items.get(key)
            if item is None or item[1] is not data or item[2] is not None:
                return
            item[2] = table
            self._bytes += 64 * len(table.times)
            self._trim()

    def put(self, key: tuple[int, ...], record: bytes, data: bytes) -> None:
        size = len(record) + len(data)
        if size > self.max_bytes:
            return
        with self._lock:
            old = self._items.pop(key, None)
            if old is not None:
                self._bytes -= _entry_size(old)
            self._items[key] = [record, data, None]
            self._bytes += size
            self._trim()

    def _trim(self) -> None:
        while self._bytes > self.max_bytes:
            _, dropped = self._items.popitem(last=False)
            self._bytes -= _entry_size(dropped)

    def clear(self) -> None:
        with self._lock:
            self._items.clear()
            self._bytes = 0


def _entry_size(item: list[Any]) -> int:
    return len(item[0]) + len(item[1]) + (64 * len(item[2].times) if item[2] is not None else 0)


@dataclass(slots=True)
class _ChunkTable:
    """What the check of a decompressed chunk's records found, for walking its messages:
    the schema and channel records (opcode, body) in file order, and per message (file
    order) its log time, its record's offset and the earliest log time of the messages after
    it (``later``; 2**64 for the last); ``by_channel``: channel id -> its messages' indices."""

    defs: list[tuple[int, bytes]]
    times: list[int]
    starts: list[int]
    later: list[int]
    by_channel: dict[int, list[int]]


#: the process's shared cache (:class:`ChunkCache`): 16 MB, about 16 chunks of the recorder's
#: size, enough for readers that move through a log together
CHUNK_CACHE = ChunkCache()


class McapFile:
    """One MCAP file opened for reading (a context manager). ``report`` is filled by the framing
    scan at open and completed as records are decoded."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path, size = open_checked(path)
        self._file = self.path.open("rb")
        try:
            self._mm = mmap.mmap(self._file.fileno(), 0, access=mmap.ACCESS_READ)
        except (OSError, ValueError) as exc:
            self._file.close()
            raise NotMcapError(f"{self.path}: cannot map file: {exc}") from exc
        self.size = len(self._mm)
        st = os.fstat(self._file.fileno())
        self._identity = (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)
        self.report = ReadReport(self.path, self.size)
        self.schemas: dict[int, SchemaInfo] = {}
        self.channels: dict[int, ChannelInfo] = {}
        self._units: list[_Unit] = []
        # summary checking: top-level records other than chunks, messages and message
        # indexes (offset -> (opcode, content length)); message indexes (offset -> channel)
        self._others: dict[int, tuple[int, int]] = {}
        self._message_indexes: dict[int, int] = {}
        self._footer: _Footer | None = None
        self._statistics: Statistics | None = None
        self._released = 0
        self._scan()
        self._release_all()
        if self.report.has_footer and self.report.stop_offset is None:
            self._check_summary()
        self._scan_dropped = list(self.report.dropped)

    def _restart(self) -> None:
        rep = self.report
        rep.dropped = list(self._scan_dropped)
        rep.messages = rep.chunks = rep.out_of_order = 0
        rep.inconsistent = []
        rep.compression = set()
        self._released = 0

    def close(self) -> None:
        if not self._mm.closed:
            self._mm.close()
        self._file.close()

    def __enter__(self) -> McapFile:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- memory ----------------------------------------------------------------------------
    def _release(self, upto: int) -> None:
        """Give back the mapped pages before ``upto`` (they are re-read from the file if
        needed), so reading a large file keeps the resident set small."""
        if upto - self._released < _RELEASE_BYTES:
            return
        start = self._released // _PAGE * _PAGE
        end = upto // _PAGE * _PAGE
        if end > start and not self._mm.closed:
            with contextlib.suppress(OSError, ValueError, AttributeError):
                self._mm.madvise(mmap.MADV_DONTNEED, start, end - start)
        self._released = end

    def _release_all(self) -> None:
        self._released = 0
        self._release(self.size)
        self._released = 0

    # -- pass 1: framing -------------------------------------------------------------------
    def _scan(self) -> None:
        mm, size, rep = self._mm, self.size, self.report
        pos = len(MAGIC)
        while pos < size:
            if pos + _HS > size:
                self._stop(pos, f"file ends inside a record header ({size - pos} bytes left)")
                return
            opcode, length = RECORD_HEADER.unpack_from(mm, pos)
            end = pos + _HS + length
            if opcode == 0 and self._zero_tail(pos):
                self._stop(pos, "zero-filled tail (unwritten blocks after a crash)")
                return
            if end > size:
                if length > size:
                    reason = f"record length {length} larger than the file ({size} bytes)"
                    # may also be damage in the middle: carry on at the next intact chunk
                    nxt = self._resync(pos + 1)
                    if nxt is not None:
                        rep.dropped.append(Dropped(pos, nxt - pos, reason))
                        pos = nxt
                        continue
                    self._stop(pos, reason)
                else:
                    self._stop(pos, f"file ends inside a record (opcode {opcode:#04x}, "
                                    f"{end - size} bytes missing)")
                return
            if opcode == _OP_CHUNK:
                header = read_chunk_header(mm, pos, length)
                if header is None:
                    rep.dropped.append(Dropped(pos, _HS + length, "malformed chunk header"))
                else:
                    self._units.append(_Unit(pos, opcode, length, header.message_start_time,
                                             header.message_end_time, header))
            elif opcode == _OP_MESSAGE:
                if length < MESSAGE_FIXED.size:
                    rep.dropped.append(Dropped(pos, _HS + length, "message record too short", 1))
                else:
                    t = U64.unpack_from(mm, pos + _HS + MESSAGE_LOG_TIME_OFFSET)[0]
                    self._units.append(_Unit(pos, opcode, length, t, t))
            elif opcode == Opcode.MESSAGE_INDEX:
                if length >= MESSAGE_INDEX_FIXED.size:
                    self._message_indexes[pos] = MESSAGE_INDEX_FIXED.unpack_from(
                        mm, pos + _HS)[0]
            elif opcode == Opcode.FOOTER:
                if length >= FOOTER.size:
                    self._footer = _Footer(pos, *FOOTER.unpack_from(mm, pos + _HS))
                if mm[end:] == MAGIC:
                    rep.has_footer = True
                    return
                self._stop(end, "bytes after the footer are not the closing magic")
                return
            else:
                if opcode in _TOP_LEVEL_UNITS:
                    self._units.append(_Unit(pos, opcode, length, _NEVER, 0))
                if opcode in _SUMMARY_KINDS:
                    self._others[pos] = (opcode, length)
            pos = end
            self._release(pos)  # each header read faults in ~64 kB of the map around it
        if not rep.has_footer:
            self._stop(pos, "no footer (the writer did not finish the file)")

    def _zero_tail(self, pos: int) -> bool:
        """Whether every byte from ``pos`` to the end is zero (read in 1 MiB steps)."""
        step = 1 << 20
        zeros = bytes(step)
        for a in range(pos, self.size, step):
            b = min(a + step, self.size)
            if self._mm[a:b] != zeros[:b - a]:
                return False
        return True

    def _stop(self, offset: int, reason: str) -> None:
        self.report.stop_offset = offset
        self.report.reason = reason

    def _resync(self, start: int) -> int | None:
        """Offset of the next chunk record after ``start`` that frames, decompresses and
        passes its CRC, or None."""
        mm = self._mm
        needle = bytes([_OP_CHUNK])
        pos = mm.find(needle, start)
        while pos != -1 and pos + _HS <= self.size:
            length = RECORD_HEADER.unpack_from(mm, pos)[1]
            if pos + _HS + length <= self.size:
                header = read_chunk_header(mm, pos, length)
                if header is not None:
                    unit = _Unit(pos, _OP_CHUNK, length, header.message_start_time,
                                 header.message_end_time, header)
                    try:
                        self._chunk_bytes(unit)
                        return pos
                    except _MALFORMED:
                        pass
            pos = mm.find(needle, pos + 1)
        return None

    # -- the summary against the data ------------------------------------------------------
    def _check_summary(self) -> None:
        """Compare the summary section with what the scan found; problems go to the report
        (the data is still read in full: this reader never uses the summary)."""
        rep, mm, footer = self.report, self._mm, self._footer
        if footer is None:
            rep.add_index_problem("footer record too short")
            return
        others = self._others
        chunks = {u.offset: u for u in self._units if u.opcode == _OP_CHUNK}
        data_end = [p for p, (op, _n) in others.items() if op == Opcode.DATA_END]
        if footer.summary_start:
            expected = None
            if data_end:
                p = data_end[-1]
                expected = p + _HS + others[p][1]
            if (expected is not None and footer.summary_start != expected) or (
                    expected is None and footer.summary_start not in others):
                rep.add_index_problem(f"footer: summary_start {footer.summary_start} is not "
                                      "where the summary section starts")
        if footer.summary_offset_start and \
                others.get(footer.summary_offset_start, (0, 0))[0] != Opcode.SUMMARY_OFFSET:
            rep.add_index_problem(f"footer: summary_offset_start {footer.summary_offset_start} "
                                  "is not a SummaryOffset record")
        indexed: set[int] = set()
        n_chunk_indexes = 0
        for pos, (op, length) in others.items():
            body = bytes(mm[pos + _HS:pos + _HS + length])
            try:
                if op == Opcode.SUMMARY_OFFSET:
                    so = _parse(SummaryOffset, body)
                    if so.group_length and \
                            others.get(so.group_start, (0, 0))[0] != so.group_opcode:
                        rep.add_index_problem(
                            f"SummaryOffset at byte {pos}: group {so.group_opcode:#04x} does "
                            f"not start at byte {so.group_start}")
                elif op == Opcode.CHUNK_INDEX:
                    n_chunk_indexes += 1
                    ci = _parse(ChunkIndex, body)
                    self._check_chunk_index(pos, ci, chunks)
                    indexed.add(ci.chunk_start_offset)
                elif op == Opcode.STATISTICS:
                    stats = _parse(Statistics, body)
                    self._statistics = stats
                    if stats.chunk_count != len(chunks):
                        rep.add_index_problem(f"Statistics: chunk_count {stats.chunk_count}, "
                                              f"the file has {len(chunks)} chunks")
            except _MALFORMED as exc:
                rep.add_index_problem(f"summary record {op:#04x} at byte {pos} does not parse "
                                      f"({exc or type(exc).__name__})")
        if n_chunk_indexes:
            missing = [off for off in chunks if off not in indexed]
            if missing:
                rep.add_index_problem(f"{len(missing)} chunk(s) without a ChunkIndex (first at "
                                      f"byte {missing[0]})")
        if footer.summary_start and footer.summary_crc:  # last: the least specific
            stop = footer.offset + FOOTER_CRC_COVERED  # through summary_offset_start
            if zlib.crc32(mm[footer.summary_start:stop]) != footer.summary_crc:
                rep.add_index_problem("footer: summary CRC mismatch")

    def _check_chunk_index(self, pos: int, ci: ChunkIndex, chunks: dict[int, _Unit]) -> None:
        rep = self.report
        unit = chunks.get(ci.chunk_start_offset)
        if unit is None or unit.chunk is None:
            rep.add_index_problem(f"ChunkIndex at byte {pos} points at byte "
                                  f"{ci.chunk_start_offset}, where no chunk starts")
            return
        h = unit.chunk
        wrong = [name for name, indexed, actual in (
            ("chunk_length", ci.chunk_length, _HS + unit.length),
            ("message_start_time", ci.message_start_time, h.message_start_time),
            ("message_end_time", ci.message_end_time, h.message_end_time),
            ("compression", ci.compression, h.compression),
            ("compressed_size", ci.compressed_size, h.records_length),
            ("uncompressed_size", ci.uncompressed_size, h.uncompressed_size),
        ) if indexed != actual]
        if wrong:
            rep.add_index_problem(f"ChunkIndex at byte {pos} disagrees with the chunk at byte "
                                  f"{ci.chunk_start_offset} ({', '.join(wrong)})")
        for cid, off in ci.message_index_offsets.items():
            if self._message_indexes.get(off) != cid:
                rep.add_index_problem(f"ChunkIndex at byte {pos}: no MessageIndex of channel "
                                      f"{cid} at byte {off}")
                break

    # -- pass 2: records -------------------------------------------------------------------
    def _chunk_bytes(self, unit: _Unit) -> bytes:
        return self._chunk_data(unit)[0]

    def _chunk_data(self, unit: _Unit) -> tuple[bytes, tuple[int, ...] | None]:
        """The chunk's decompressed records, and its key in :data:`CHUNK_CACHE` (None: not
        cached, an uncompressed chunk)."""
        h = unit.chunk
        assert h is not None
        self.report.compression.add(h.compression or "none")
        if h.compression == "":
            return self._read_chunk(h), None
        key = (*self._identity, unit.offset)
        # a copy of the record (0.05 ms a MB; comparing a memoryview is 15 times slower)
        record = self._mm[unit.offset:unit.offset + _HS + unit.length]
        data = CHUNK_CACHE.get(key, record)
        if data is None:
            data = self._read_chunk(h)
            CHUNK_CACHE.put(key, record, data)
        return data, key

    def _read_chunk(self, h: ChunkHeader) -> bytes:
        mm = self._mm
        stop = h.records_offset + h.records_length
        if h.compression != "zstd":
            payload = mm[h.records_offset:stop]
            lazy = _LazyChunk(h.compression, payload, h.message_start_time,
                              h.message_end_time, h.uncompressed_crc, h.uncompressed_size)
            return _decompress(h.compression, payload, h.uncompressed_size, h.uncompressed_crc,
                               lazy)
        # zstd reads straight from the map (no copy of the compressed bytes); the views are
        # released before returning so that the map can be closed
        with memoryview(mm) as whole, whole[h.records_offset:stop] as view:
            return _decompress(h.compression, view, h.uncompressed_size, h.uncompressed_crc,
                               None)

    def _chunk_contents(self, unit: _Unit) -> tuple[bytes, _ChunkTable]:
        """The chunk's records and its :class:`_ChunkTable`. Checks the framing of every
        record and reads the schemas and channels, so that handing the messages out
        afterwards cannot fail half-way. The table of a chunk another reader has checked
        comes from the cache (its schemas and channels are taken in again, in order)."""
        buf, key = self._chunk_data(unit)
        table = CHUNK_CACHE.table(key, buf) if key is not None else None
        if table is None:
            table = self._check_chunk(buf)
            if key is not None:
                CHUNK_CACHE.set_table(key, buf, table)
        else:
            for opcode, body in table.defs:
                if opcode == Opcode.SCHEMA:
                    self._add_schema(body)
                else:
                    self._add_channel(body)
        self.report.chunks += 1
        self._check_chunk_times(unit, table.times)
        return buf, table

    def _check_chunk(self, buf: bytes) -> _ChunkTable:
        """One pass over a chunk's records (:meth:`_chunk_contents`)."""
        times: list[int] = []
        starts: list[int] = []
        defs: list[tuple[int, bytes]] = []
        by_channel: dict[int, list[int]] = {}
        append, start = times.append, starts.append
        head = MESSAGE_RECORD_HEAD.unpack_from
        rec_head = RECORD_HEADER.unpack_from
        pos, stop = 0, len(buf)
        while pos < stop:
            if buf[pos] == _OP_MESSAGE:
                if pos + _MESSAGE_MIN > stop:
                    raise CorruptLogError("chunk ends inside a message record")
                _op, length, cid, _seq, t, _pt = head(buf, pos)
                if length < MESSAGE_FIXED.size:
                    raise CorruptLogError("message record too short")
                ids = by_channel.get(cid)
                if ids is None:
                    ids = by_channel[cid] = []
                ids.append(len(times))
                append(t)
                start(pos)
            else:
                if pos + _HS > stop:
                    raise CorruptLogError("chunk ends inside a record header")
                opcode, length = rec_head(buf, pos)
                if pos + _HS + length > stop:
                    raise CorruptLogError("record runs past the end of its chunk")
                if opcode == Opcode.SCHEMA:
                    body = bytes(buf[pos + _HS:pos + _HS + length])
                    self._add_schema(body)
                    defs.append((opcode, body))
                elif opcode == Opcode.CHANNEL:
                    body = bytes(buf[pos + _HS:pos + _HS + length])
                    self._add_channel(body)
                    defs.append((opcode, body))
            pos += _HS + length
            if pos > stop:
                raise CorruptLogError("record runs past the end of its chunk")
        later = list(accumulate(reversed(times), min, initial=_NEVER))[-2::-1]
        return _ChunkTable(defs, times, starts, later, by_channel)

    def _check_chunk_times(self, unit: _Unit, times: list[int]) -> None:
        if not times:
            return
        lo, hi = min(times), max(times)
        if lo < unit.start_ns or hi > unit.end_ns:
            self.report.inconsistent.append(Inconsistency(
                unit.offset, f"messages at log times [{lo}, {hi}] ns outside the chunk "
                             f"header's [{unit.start_ns}, {unit.end_ns}]"))

    def _walk_chunk(self, buf: bytes, table: _ChunkTable, unit: _Unit,
                    keep: _Keep | None) -> Iterator[tuple[LogRecord, int]]:
        """The chunk's messages in file order (those ``keep`` accepts), each with the earliest
        log time of the chunk's later messages. Only the messages of the channels ``keep``
        wants are visited (all of the chunk's count in the report at once); a chunk with a
        message on a channel not known (yet) is walked message by message, each reported."""
        channels, path = self.channels, self.path
        by_channel = table.by_channel
        if not all(cid in channels for cid in by_channel):
            yield from self._walk_all(buf, table, unit, keep)
            return
        if keep is None:
            order: Iterable[int] = range(len(table.times))
            lo, hi = 0, _NEVER
        else:
            wanted = [by_channel[cid] for cid in by_channel if keep.wants(channels[cid])]
            order = wanted[0] if len(wanted) == 1 else sorted(chain.from_iterable(wanted))
            lo, hi = keep.window
        self.report.messages += len(table.times)
        head = MESSAGE_RECORD_HEAD.unpack_from
        data_at = _HS + MESSAGE_FIXED.size
        starts, later = table.starts, table.later
        for i in order:
            pos = starts[i]
            _op, length, cid, seq, lt, pt = head(buf, pos)
            if lo <= lt < hi:
                ch = channels[cid]
                schema = ch.schema
                yield _record(ch, schema.name if schema else "", lt, pt, seq,
                              buf[pos + data_at:pos + _HS + length], path), later[i]

    def _walk_all(self, buf: bytes, table: _ChunkTable, unit: _Unit,
                  keep: _Keep | None) -> Iterator[tuple[LogRecord, int]]:
        """:meth:`_walk_chunk` message by message (messages on unknown channels reported)."""
        later = table.later
        k = 0
        channels, path, unknown = self.channels, self.path, self._unknown_channel
        head = MESSAGE_RECORD_HEAD.unpack_from
        rec_head = RECORD_HEADER.unpack_from
        rep = self.report
        pos, stop = 0, len(buf)
        data_at = _HS + MESSAGE_FIXED.size
        while pos < stop:
            if buf[pos] == _OP_MESSAGE:
                _op, length, cid, seq, lt, pt = head(buf, pos)
                end = pos + _HS + length
                later_min = later[k]
                k += 1
                ch = channels.get(cid)
                if ch is None:
                    unknown(unit, cid)
                else:
                    rep.messages += 1
                    if keep is None or keep(ch, lt):
                        schema = ch.schema
                        yield _record(ch, schema.name if schema else "", lt, pt, seq,
                                      buf[pos + data_at:end], path), later_min
                pos = end
            else:
                pos += _HS + rec_head(buf, pos)[1]

    def _top_level(self, unit: _Unit, emit_other: bool,
                   keep: _Keep | None) -> list[tuple[Any, int]]:
        """The item of a record outside chunks (a message, metadata or attachment), if any;
        schemas, channels and the header are taken in."""
        mm = self._mm
        body_at = unit.offset + _HS
        end = body_at + unit.length
        op = unit.opcode
        if op == _OP_MESSAGE:
            cid, seq, lt, pt = MESSAGE_FIXED.unpack_from(mm, body_at)
            ch = self.channels.get(cid)
            if ch is None:
                self._unknown_channel(unit, cid)
                return []
            self.report.messages += 1
            if keep is not None and not keep(ch, lt):
                return []
            schema = ch.schema
            rec = _record(ch, schema.name if schema else "", lt, pt, seq,
                          mm[body_at + MESSAGE_FIXED.size:end], self.path)
            return [(rec, _NEVER)]
        body = bytes(mm[body_at:end])
        if op == Opcode.SCHEMA:
            self._add_schema(body)
        elif op == Opcode.CHANNEL:
            self._add_channel(body)
        elif op == Opcode.HEADER:
            self._read_header(body)
        elif emit_other and op == Opcode.METADATA:
            return [(_parse(Metadata, body), _NEVER)]
        elif emit_other and op == Opcode.ATTACHMENT:
            return [(_parse(Attachment, body), _NEVER)]
        return []

    def _open_unit(self, unit: _Unit, emit_other: bool,
                   keep: _Keep | None) -> Iterable[tuple[Any, int]]:
        """The unit's items with, for each, the earliest log time of the unit's later
        messages. A malformed unit is listed in the report's ``dropped`` and gives nothing.
        Everything that can fail is done here, before the first item is handed out."""
        try:
            if unit.opcode == _OP_CHUNK:
                buf, table = self._chunk_contents(unit)
                return self._walk_chunk(buf, table, unit, keep)
            return self._top_level(unit, emit_other, keep)
        except _MALFORMED as exc:
            reason = str(exc) or exc.__class__.__name__
            if unit.opcode == _OP_CHUNK:
                reason = f"bad chunk: {reason}"
            self.report.dropped.append(Dropped(unit.offset, _HS + unit.length, reason))
            return ()

    def _add_schema(self, body: bytes) -> None:
        s = _parse(Schema, body)
        self.schemas[s.id] = SchemaInfo(s.id, s.name, s.encoding, bytes(s.data))

    def _add_channel(self, body: bytes) -> None:
        c = _parse(Channel, body)
        schema = self.schemas.get(c.schema_id)
        if c.schema_id != 0 and schema is None:
            raise CorruptLogError(f"channel {c.id} names unknown schema {c.schema_id}")
        self.channels[c.id] = ChannelInfo(c.id, c.topic, c.message_encoding, dict(c.metadata),
                                          schema)

    def _read_header(self, body: bytes) -> None:
        stream = ReadDataStream(BytesIO(body))
        self.report.profile = stream.read_prefixed_string()
        self.report.library = stream.read_prefixed_string()

    def _unknown_channel(self, unit: _Unit, cid: int) -> None:
        self.report.dropped.append(
            Dropped(unit.offset, _HS + unit.length, f"message on unknown channel {cid}", 1))

    def iter_file_order(self) -> Iterator[LogRecord | Metadata | Attachment]:
        """Every decodable record in file order: messages as :class:`LogRecord`, and the
        ``mcap.records`` :class:`~mcap.records.Metadata` and
        :class:`~mcap.records.Attachment` records (for recovery)."""
        self._restart()
        for unit in self._units:
            for item, _later in self._open_unit(unit, True, None):
                yield item
            self._release(unit.offset + _HS + unit.length)
        self._finish(read_all=True)

    def iter_messages(
        self,
        *,
        topics: Iterable[str] | None = None,
        start_ns: int | None = None,
        end_ns: int | None = None,
    ) -> Iterator[LogRecord]:
        """Messages in log-time order (ties in file order), ``start_ns <= log_time < end_ns``."""
        self._restart()
        lo = 0 if start_ns is None else start_ns
        hi = _NEVER if end_ns is None else end_ns
        keep = _Keep(None if topics is None else set(topics), lo, hi)
        units = self._units
        suffix_min = [_NEVER] * (len(units) + 1)
        for i in range(len(units) - 1, -1, -1):
            suffix_min[i] = min(suffix_min[i + 1], units[i].start_ns)
        rep = self.report
        heap: list[tuple[int, int, LogRecord]] = []
        push, pop = heapq.heappush, heapq.heappop
        ordinal = 0
        last = 0  # log time of the last message handed out
        for i, unit in enumerate(units):
            # a chunk outside the window is still read: it may define channels used later
            if unit.opcode == _OP_MESSAGE and not lo <= unit.start_ns < hi:
                continue
            horizon = suffix_min[i + 1]
            for rec, later_min in self._open_unit(unit, False, keep):
                t = rec.log_time_ns
                bound = later_min if later_min < horizon else horizon
                if not heap and t <= bound:
                    if t < last:
                        rep.out_of_order += 1
                    else:
                        last = t
                    yield rec
                    continue
                push(heap, (t, ordinal, rec))
                ordinal += 1
                while heap and heap[0][0] <= bound:
                    t, _o, rec = pop(heap)
                    if t < last:
                        rep.out_of_order += 1
                    else:
                        last = t
                    yield rec
            while heap and heap[0][0] <= horizon:
                t, _o, rec = pop(heap)
                if t < last:
                    rep.out_of_order += 1
                else:
                    last = t
                yield rec
            self._release(unit.offset + _HS + unit.length)
        while heap:
            t, _o, rec = pop(heap)
            if t < last:
                rep.out_of_order += 1
            else:
                last = t
            yield rec
        self._finish(read_all=start_ns is None and end_ns is None)

    def _finish(self, *, read_all: bool) -> None:
        rep = self.report
        stats = self._statistics
        if read_all and stats is not None and not rep.damaged and not rep.truncated and \
                stats.message_count != rep.messages:
            text = (f"Statistics: message_count {stats.message_count}, the file holds "
                    f"{rep.messages} messages")
            if text not in rep.index_problems:
                rep.add_index_problem(text)
        if rep.status != "complete":
            log.warning("%s", rep.describe())


class _Keep:
    """Which messages the caller wants: topics (None: all) and the log-time window."""

    __slots__ = ("_lo", "_hi", "_topics", "_by_channel")

    def __init__(self, topics: set[str] | None, lo: int, hi: int) -> None:
        self._topics, self._lo, self._hi = topics, lo, hi
        self._by_channel: dict[int, bool] = {}

    @property
    def window(self) -> tuple[int, int]:
        """``lo <= log_time < hi``."""
        return self._lo, self._hi

    def wants(self, ch: ChannelInfo) -> bool:
        """The channel's topic is wanted (whatever the time)."""
        if self._topics is None:
            return True
        wanted = self._by_channel.get(ch.id)
        if wanted is None:
            wanted = self._by_channel[ch.id] = ch.topic in self._topics
        return wanted

    def __call__(self, ch: ChannelInfo, log_time_ns: int) -> bool:
        return self._lo <= log_time_ns < self._hi and self.wants(ch)


@dataclass(slots=True)
class _LazyChunk:
    """The attributes ``mcap.stream_reader.get_chunk_data_stream`` reads from a Chunk."""

    compression: str
    data: Any
    message_start_time: int
    message_end_time: int
    uncompressed_crc: int
    uncompressed_size: int


class MessageStream(Iterator[LogRecord]):
    """The iterator :func:`read_messages` returns; ``reports`` has one :class:`ReadReport` per
    file (complete once iteration ends)."""

    def __init__(self, files: list[McapFile], it: Iterator[LogRecord]) -> None:
        self._files = files
        self._it = it
        self._closed = False
        self.reports = [f.report for f in files]

    def __next__(self) -> LogRecord:
        if self._closed:
            raise StopIteration
        try:
            return next(self._it)
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Release the files (idempotent); iteration ends."""
        self._closed = True
        for f in self._files:
            f.close()

    def __enter__(self) -> MessageStream:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _as_paths(paths: str | os.PathLike[str] | Sequence[str | os.PathLike[str]]) -> list[Path]:
    if isinstance(paths, (str, os.PathLike)):
        return [Path(paths)]
    return [Path(p) for p in paths]


def read_messages(
    paths: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
    *,
    topics: Iterable[str] | None = None,
    start_ns: int | None = None,
    end_ns: int | None = None,
    strict: bool = False,
) -> MessageStream:
    """Messages of one or several MCAP files merged in log-time order.

    ``topics``: keep only these; ``start_ns`` (inclusive) / ``end_ns`` (exclusive): log-time
    window in ns since the Unix epoch. Files are opened and checked at once (typed errors:
    missing, directory, empty, not MCAP). A truncated or damaged file yields every complete
    message and its report says where it stopped (and a warning is logged); with
    ``strict=True`` its typed error is raised after its last good message (a summary that
    disagrees with the data, which this reader does not use, is only reported).
    """
    topic_list = None if topics is None else list(topics)
    files: list[McapFile] = []
    try:
        for p in _as_paths(paths):
            files.append(McapFile(p))
    except BaseException:
        for f in files:
            f.close()
        raise

    def one(f: McapFile) -> Iterator[LogRecord]:
        yield from f.iter_messages(topics=topic_list, start_ns=start_ns, end_ns=end_ns)
        if strict and f.report.status not in ("complete", "index-damaged"):
            raise f.report.error()

    key: Callable[[LogRecord], int] = _log_time
    merged = heapq.merge(*(one(f) for f in files), key=key) if len(files) > 1 else (
        one(files[0]) if files else iter(()))
    return MessageStream(files, merged)


def _log_time(rec: LogRecord) -> int:
    return rec.log_time_ns
