"""Read MCAP files written by anyone, complete, truncated or damaged, in log-time order.

Every read is a streaming read in two passes over a memory map, so the summary is never needed
(mcap 1.6's summary-based reader raises KeyError on files whose summary has chunk indexes but
no channels; a streaming read has no such case):

1. a framing scan hops from record to record (opcode u8, length u64; https://mcap.dev/spec)
   and notes, for every chunk and top-level message, its offset and earliest log time. It stops
   where the framing ends: a cut record or missing footer (truncated), or a length beyond the
   file (damaged; it then looks for the next intact chunk to carry on from);
2. records are decoded in file order; a message is released once no later record in the file
   can hold an earlier one (a suffix minimum of the chunks' start times), which gives exact
   log-time order with memory bounded by how much the chunks overlap.

A chunk that does not decompress or fails its CRC, and any malformed record, is skipped and
listed in the file's :class:`ReadReport` (``dropped``); nothing is dropped silently.
"""

from __future__ import annotations

import heapq
import importlib
import json
import logging
import mmap
import os
import re
import struct
import zlib
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from io import BytesIO
from pathlib import Path
from typing import Any

import zstandard
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.data_stream import ReadDataStream
from mcap.records import Attachment, Channel, Metadata, Schema
from mcap.stream_reader import get_chunk_data_stream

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
from logs.schemas import CODEC

log = logging.getLogger(__name__)

MAGIC = b"\x89MCAP0\r\n"
_REC = struct.Struct("<BQ")  # opcode u8, record length u64
_MSG = struct.Struct("<HIQQ")  # channel_id u16, sequence u32, log_time u64, publish_time u64
_CHUNK_FIXED = struct.Struct("<QQQII")  # start, end, uncompressed size, crc, compression len
_U64 = struct.Struct("<Q")
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 1, 2, 3, 4, 5, 6
OP_ATTACHMENT, OP_METADATA, OP_DATA_END = 9, 12, 15
_NEVER = 2**64


@dataclass(frozen=True, slots=True)
class Dropped:
    """A record the reader skipped: where, how long, why, and how many messages it held (None
    when unknown)."""

    offset: int
    length: int
    reason: str
    messages: int | None = None


@dataclass(slots=True)
class ReadReport:
    """What reading one file found. ``stop_offset``/``reason`` say where and why the framing
    ended early (None for a complete file); ``dropped`` lists skipped records."""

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

    @property
    def truncated(self) -> bool:
        return self.stop_offset is not None or not self.has_footer

    @property
    def damaged(self) -> bool:
        return bool(self.dropped)

    @property
    def status(self) -> str:
        """``complete``, ``truncated`` or ``damaged``."""
        if self.damaged:
            return "damaged"
        return "truncated" if self.truncated else "complete"

    def describe(self) -> str:
        """One line: the status and, when not complete, where and why."""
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
        return "; ".join(parts)

    def error(self) -> LogError:
        """The typed error for a file that is not complete."""
        text = self.describe()
        reasons = [self.reason or ""] + [d.reason for d in self.dropped]
        if any(r.startswith("record length") for r in reasons):
            return RecordLengthError(text)
        return CorruptLogError(text) if self.damaged else TruncatedLogError(text)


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

    def decode(self) -> Any:
        """A dataclass for ``hil.*`` schemas, a protobuf message for other protobuf schemas
        (``foxglove.*`` from foxglove_schemas_protobuf), a ``dict``/list for ``json``, and the
        raw bytes for any other encoding (ros2 ``cdr``, unknown ones). Raises
        :class:`MessageDecodeError` when the bytes do not parse with the schema."""
        enc = self.message_encoding
        if enc == "protobuf":
            schema = self.channel.schema
            if schema is None or schema.encoding != "protobuf":
                return self.data
            if CODEC.dataclass_for(schema.name) is not None:
                try:
                    return CODEC.decode(schema.name, self.data)
                except LogError as exc:
                    raise MessageDecodeError(f"{self.topic}: {exc}") from exc
            cls = _protobuf_class(schema.name, schema.data)
            if cls is None:
                return self.data
            msg = cls()
            try:
                msg.ParseFromString(self.data)
            except Exception as exc:  # google.protobuf.message.DecodeError
                raise MessageDecodeError(f"{self.topic}: bad {schema.name}: {exc}") from exc
            return msg
        if enc == "json":
            try:
                return json.loads(self.data)
            except ValueError as exc:
                raise MessageDecodeError(f"{self.topic}: bad JSON: {exc}") from exc
        return self.data


_FOXGLOVE_NAME = re.compile(r"foxglove\.([A-Za-z0-9]+)")


@lru_cache(maxsize=256)
def _protobuf_class(name: str, fds_bytes: bytes) -> Any:
    """The message class for a protobuf schema: foxglove's own package when it has the type,
    else built from the file's FileDescriptorSet. None when neither works."""
    m = _FOXGLOVE_NAME.fullmatch(name)
    if m:
        try:
            module = importlib.import_module(f"foxglove_schemas_protobuf.{m.group(1)}_pb2")
            return getattr(module, m.group(1))
        except (ImportError, AttributeError):
            pass
    try:
        fds = descriptor_pb2.FileDescriptorSet.FromString(fds_bytes)
        pool = descriptor_pool.DescriptorPool()
        pending = list(fds.file)
        while pending:  # add files once their dependencies are in the pool
            progress = False
            for f in list(pending):
                try:
                    pool.Add(f)
                except Exception:
                    continue
                pending.remove(f)
                progress = True
            if not progress:
                break
        return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))
    except Exception:
        return None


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
    length: int  # content length (after the 9-byte record header)
    start_ns: int  # earliest log time it may hold (_NEVER when it holds no message)
    end_ns: int


def _decompress(compression: str, payload: Any, size: int, crc: int, chunk: Any) -> bytes:
    if compression == "":
        data = payload
    elif compression == "zstd":
        data = zstandard.ZstdDecompressor().decompress(payload, max_output_size=size)
    else:  # lz4 and whatever else mcap supports
        stream, _ = get_chunk_data_stream(chunk, validate_crc=False)
        data = stream.read(size) if size else b""
    if len(data) != size:
        raise CorruptLogError(f"chunk decompressed to {len(data)} bytes, header says {size}")
    if crc and zlib.crc32(data) != crc:
        raise CorruptLogError("chunk CRC mismatch")
    return data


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
        self.report = ReadReport(self.path, self.size)
        self.schemas: dict[int, SchemaInfo] = {}
        self.channels: dict[int, ChannelInfo] = {}
        self._units: list[_Unit] = []
        self._scan()
        self._scan_dropped = list(self.report.dropped)

    def _restart(self) -> None:
        rep = self.report
        rep.dropped = list(self._scan_dropped)
        rep.messages = rep.chunks = 0
        rep.compression = set()

    def close(self) -> None:
        if not self._mm.closed:
            self._mm.close()
        self._file.close()

    def __enter__(self) -> McapFile:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- pass 1: framing -------------------------------------------------------------------
    def _scan(self) -> None:
        mm, size, rep = self._mm, self.size, self.report
        pos = len(MAGIC)
        while pos < size:
            if pos + 9 > size:
                self._stop(pos, f"file ends inside a record header ({size - pos} bytes left)")
                return
            opcode, length = _REC.unpack_from(mm, pos)
            end = pos + 9 + length
            if opcode == 0 and not mm[pos:].strip(b"\0"):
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
            if opcode == OP_CHUNK:
                unit = self._chunk_unit(pos, length)
                if unit is None:
                    rep.dropped.append(Dropped(pos, 9 + length, "malformed chunk header"))
                else:
                    self._units.append(unit)
            elif opcode == OP_MESSAGE:
                if length < _MSG.size:
                    rep.dropped.append(Dropped(pos, 9 + length, "message record too short", 1))
                else:
                    t = _U64.unpack_from(mm, pos + 9 + 6)[0]
                    self._units.append(_Unit(pos, opcode, length, t, t))
            elif opcode in (OP_SCHEMA, OP_CHANNEL, OP_HEADER, OP_ATTACHMENT, OP_METADATA):
                self._units.append(_Unit(pos, opcode, length, _NEVER, 0))
            elif opcode == OP_FOOTER:
                tail = mm[end:]
                if tail == MAGIC:
                    rep.has_footer = True
                    return
                self._stop(end, "bytes after the footer are not the closing magic")
                return
            pos = end
        if not rep.has_footer:
            self._stop(pos, "no footer (the writer did not finish the file)")

    def _stop(self, offset: int, reason: str) -> None:
        self.report.stop_offset = offset
        self.report.reason = reason

    def _chunk_unit(self, pos: int, length: int) -> _Unit | None:
        body = pos + 9
        if length < _CHUNK_FIXED.size + 8:
            return None
        start, end, _size, _crc, clen = _CHUNK_FIXED.unpack_from(self._mm, body)
        rec_len_at = body + _CHUNK_FIXED.size + clen
        if rec_len_at + 8 > body + length:
            return None
        data_len = _U64.unpack_from(self._mm, rec_len_at)[0]
        if rec_len_at + 8 + data_len != body + length:
            return None
        return _Unit(pos, OP_CHUNK, length, start, end)

    def _resync(self, start: int) -> int | None:
        """Offset of the next chunk record after ``start`` that frames, decompresses and
        passes its CRC, or None."""
        mm = self._mm
        pos = mm.find(b"\x06", start)
        while pos != -1 and pos + 9 <= self.size:
            length = _REC.unpack_from(mm, pos)[1]
            if pos + 9 + length <= self.size:
                unit = self._chunk_unit(pos, length)
                if unit is not None:
                    try:
                        self._chunk_bytes(unit)
                        return pos
                    except Exception:
                        pass
            pos = mm.find(b"\x06", pos + 1)
        return None

    # -- pass 2: records -------------------------------------------------------------------
    def _chunk_bytes(self, unit: _Unit) -> bytes:
        mm = self._mm
        body = unit.offset + 9
        start, end, size, crc, clen = _CHUNK_FIXED.unpack_from(mm, body)
        comp_at = body + _CHUNK_FIXED.size
        compression = bytes(mm[comp_at:comp_at + clen]).decode("utf-8")
        data_at = comp_at + clen + 8
        self.report.compression.add(compression or "none")
        if compression != "zstd":
            payload = mm[data_at:unit.offset + 9 + unit.length]
            lazy = _LazyChunk(compression, payload, start, end, crc, size)
            return _decompress(compression, payload, size, crc, lazy)
        # zstd reads straight from the map (no copy of the compressed bytes); the views are
        # released before returning so that the map can be closed
        with memoryview(mm) as whole, whole[data_at:unit.offset + 9 + unit.length] as view:
            return _decompress(compression, view, size, crc, None)

    def _add_schema(self, body: bytes) -> None:
        s = Schema.read(ReadDataStream(BytesIO(body)))
        self.schemas[s.id] = SchemaInfo(s.id, s.name, s.encoding, bytes(s.data))

    def _add_channel(self, body: bytes) -> None:
        c = Channel.read(ReadDataStream(BytesIO(body)))
        schema = self.schemas.get(c.schema_id)
        if c.schema_id != 0 and schema is None:
            raise CorruptLogError(f"channel {c.id} names unknown schema {c.schema_id}")
        self.channels[c.id] = ChannelInfo(c.id, c.topic, c.message_encoding, dict(c.metadata),
                                          schema)

    def _records(self, unit: _Unit, emit_other: bool) -> Iterator[tuple[int, Any]]:
        """(opcode, payload) for the records in one unit, in file order; messages as tuples
        (channel, sequence, log_time, publish_time, data)."""
        mm = self._mm
        if unit.opcode == OP_CHUNK:
            buf: bytes | mmap.mmap = self._chunk_bytes(unit)
            pos, stop = 0, len(buf)
            self.report.chunks += 1
        else:
            buf, pos, stop = mm, unit.offset, unit.offset + 9 + unit.length
        while pos < stop:
            if pos + 9 > stop:
                raise CorruptLogError("chunk ends inside a record header")
            opcode, length = _REC.unpack_from(buf, pos)
            body, end = pos + 9, pos + 9 + length
            if end > stop:
                raise CorruptLogError("record runs past the end of its chunk")
            if opcode == OP_MESSAGE:
                if length < _MSG.size:
                    raise CorruptLogError("message record too short")
                cid, seq, lt, pt = _MSG.unpack_from(buf, body)
                yield OP_MESSAGE, (cid, seq, lt, pt, bytes(buf[body + _MSG.size:end]))
            elif opcode == OP_SCHEMA:
                self._add_schema(bytes(buf[body:end]))
            elif opcode == OP_CHANNEL:
                self._add_channel(bytes(buf[body:end]))
            elif opcode == OP_HEADER:
                self._read_header(bytes(buf[body:end]))
            elif emit_other and opcode == OP_METADATA:
                yield opcode, Metadata.read(ReadDataStream(BytesIO(bytes(buf[body:end]))))
            elif emit_other and opcode == OP_ATTACHMENT:
                yield opcode, Attachment.read(ReadDataStream(BytesIO(bytes(buf[body:end]))))
            pos = end

    def _read_header(self, body: bytes) -> None:
        stream = ReadDataStream(BytesIO(body))
        self.report.profile = stream.read_prefixed_string()
        self.report.library = stream.read_prefixed_string()

    def _unit_records(self, unit: _Unit, emit_other: bool) -> list[tuple[int, Any]]:
        """All records of a unit, or [] and a Dropped entry when it is malformed."""
        try:
            return list(self._records(unit, emit_other))
        except Exception as exc:  # any malformed content: struct, utf-8, zstd, lz4, CRC
            reason = str(exc) or exc.__class__.__name__
            if unit.opcode == OP_CHUNK:
                reason = f"bad chunk: {reason}"
            self.report.dropped.append(Dropped(unit.offset, 9 + unit.length, reason))
            return []

    def _record(self, cid: int, seq: int, lt: int, pt: int, data: bytes) -> LogRecord | None:
        ch = self.channels.get(cid)
        if ch is None:
            return None
        return LogRecord(ch.topic, ch.schema.name if ch.schema else "", ch.message_encoding, lt,
                         pt, seq, data, ch, self.path)

    def iter_file_order(self) -> Iterator[tuple[int, Any]]:
        """Every decodable record in file order: ``(OP_MESSAGE, LogRecord)``,
        ``(OP_METADATA, Metadata)``, ``(OP_ATTACHMENT, Attachment)`` (for recovery)."""
        for unit in self._units:
            for opcode, payload in self._unit_records(unit, emit_other=True):
                if opcode != OP_MESSAGE:
                    yield opcode, payload
                    continue
                rec = self._record(*payload)
                if rec is None:
                    self._unknown_channel(unit, payload[0])
                    continue
                self.report.messages += 1
                yield OP_MESSAGE, rec
        self._finish()

    def _unknown_channel(self, unit: _Unit, cid: int) -> None:
        self.report.dropped.append(
            Dropped(unit.offset, 9 + unit.length, f"message on unknown channel {cid}", 1))

    def iter_messages(
        self,
        *,
        topics: Iterable[str] | None = None,
        start_ns: int | None = None,
        end_ns: int | None = None,
    ) -> Iterator[LogRecord]:
        """Messages in log-time order (ties in file order), ``start_ns <= log_time < end_ns``."""
        self._restart()
        wanted = None if topics is None else set(topics)
        lo = 0 if start_ns is None else start_ns
        hi = _NEVER if end_ns is None else end_ns
        units = self._units
        suffix_min = [_NEVER] * (len(units) + 1)
        for i in range(len(units) - 1, -1, -1):
            suffix_min[i] = min(suffix_min[i + 1], units[i].start_ns)
        heap: list[tuple[int, int, LogRecord]] = []
        ordinal = 0
        for i, unit in enumerate(units):
            # a chunk outside the window is still read: it may define channels used later
            if unit.opcode == OP_MESSAGE and not lo <= unit.start_ns < hi:
                continue
            for opcode, payload in self._unit_records(unit, emit_other=False):
                if opcode != OP_MESSAGE:
                    continue
                rec = self._record(*payload)
                if rec is None:
                    self._unknown_channel(unit, payload[0])
                    continue
                self.report.messages += 1
                if not lo <= rec.log_time_ns < hi:
                    continue
                if wanted is not None and rec.topic not in wanted:
                    continue
                heapq.heappush(heap, (rec.log_time_ns, ordinal, rec))
                ordinal += 1
            horizon = suffix_min[i + 1]
            while heap and heap[0][0] < horizon:
                yield heapq.heappop(heap)[2]
        while heap:
            yield heapq.heappop(heap)[2]
        self._finish()

    def _finish(self) -> None:
        rep = self.report
        if rep.status != "complete":
            log.warning("%s", rep.describe())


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
    ``strict=True`` its typed error is raised after its last good message.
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
        if strict and f.report.status != "complete":
            raise f.report.error()

    key: Callable[[LogRecord], int] = _log_time
    merged = heapq.merge(*(one(f) for f in files), key=key) if len(files) > 1 else (
        one(files[0]) if files else iter(()))
    return MessageStream(files, merged)


def _log_time(rec: LogRecord) -> int:
    return rec.log_time_ns
