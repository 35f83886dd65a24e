"""A chunked, indexed MCAP writer whose open chunk can be closed at any moment.

Why not ``mcap.writer.Writer``: it closes a chunk only when the chunk is full or the file ends
and has no public way to close it earlier, which the recorder needs to bound crash loss. The
fixed record layouts (message, chunk, message index, footer) come from :mod:`logs.wire`; the
other records are serialized with ``mcap.records`` classes.

Not thread-safe: :class:`logs.recorder.Recorder` serializes access.
"""

from __future__ import annotations

import os
import struct
import zlib
from pathlib import Path

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from logs.errors import RecorderError
from logs.wire import (
    FOOTER,
    MAGIC,
    MAX_U64,
    MESSAGE_FIXED,
    MESSAGE_RECORD_HEAD,
    RECORD_HEADER,
    U32,
    chunk_record_head,
    message_index_head,
    message_index_size,
)

COMPRESSIONS = ("zstd", "")
#: the message opcode as a plain int (an ``IntEnum`` member costs more to pack, per message)
_OP_MESSAGE = int(Opcode.MESSAGE)
_MESSAGE_FIXED_SIZE = MESSAGE_FIXED.size
_pack_message_head = MESSAGE_RECORD_HEAD.pack


def _fsync_dir(path: Path) -> None:
    """fsync the directory holding ``path`` (its entry survives a power cut); best effort:
    some file systems refuse to open or sync directories."""
    try:
        fd = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


class McapFileWriter:
    """Write one MCAP file: zstd chunks with message indexes, a full summary on close."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        chunk_size: int = 1 << 20,
        compression: str = "zstd",
        compression_level: int = 3,
        profile: str = "",
        library: str = "hil-slam-stack logs",
        overwrite: bool = False,
        chunk_duration_ns: int | None = None,
        sync_on_close: bool = True,
    ) -> None:
        if compression not in COMPRESSIONS:
            raise RecorderError(f"compression must be one of {COMPRESSIONS}, not {compression!r}")
        if chunk_size <= 0:
            raise RecorderError(f"chunk_size must be positive, got {chunk_size}")
        if chunk_duration_ns is not None and chunk_duration_ns <= 0:
            raise RecorderError(f"chunk_duration_ns must be positive, got {chunk_duration_ns}")
        self.path = Path(path)
        flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
        self._fd = os.open(self.path, flags, 0o644)
        self._closed = False
        self._chunk_size = chunk_size
        self._chunk_duration_ns = chunk_duration_ns
        self._sync_on_close = sync_on_close
        self._compression = compression
        self._zstd = zstandard.ZstdCompressor(level=compression_level)
        self._offset = 0
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._channel_counts: dict[int, int] = {}
        self._message_count = 0
        self._start_ns: int | None = None
        self._end_ns: int | None = None
        self._new_chunk()
        builder = RecordBuilder()
        Header(profile=profile, library=library).write(builder)
        self._write(MAGIC + builder.end())
        self._dir_synced = False  # the directory entry is made durable by the first sync()

    # -- state -----------------------------------------------------------------------------
    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def size_bytes(self) -> int:
        """Bytes in the file plus those waiting in the open chunk (uncompressed)."""
        return self._offset + len(self._chunk)

    @property
    def chunk_empty(self) -> bool:
        return not self._chunk

    @property
    def chunk_count(self) -> int:
        return len(self._chunk_indexes)

    @property
    def message_count(self) -> int:
        return self._message_count

    @property
    def fileno(self) -> int:
        return self._fd

    def _new_chunk(self) -> None:
        self._chunk = bytearray()
        self._chunk_start_ns = MAX_U64
        self._chunk_end_ns = 0
        self._chunk_index: dict[int, list[int]] = {}

    def _write(self, data: bytes | bytearray | memoryview) -> None:
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
            self._offset += n

    def _write_parts(self, parts: list[bytes | bytearray]) -> None:
        """Write the parts in order without joining them (the payload may be megabytes)."""
        if len(parts) > 256:  # stay far below IOV_MAX (1024 on Linux)
            parts = [parts[0], parts[1], b"".join(parts[2:])]
        total = sum(len(p) for p in parts)
        n = os.writev(self._fd, parts)
        self._offset += n
        if n < total:  # a short write (rare on regular files): write the remainder
            self._write(b"".join(parts)[n:])

    def _check_open(self) -> None:
        if self._closed:
            raise RecorderError(f"{self.path}: writer is closed")

    # -- records ---------------------------------------------------------------------------
    def add_schema(self, schema_id: int, name: str, encoding: str, data: bytes) -> None:
        self._check_open()
        schema = Schema(id=schema_id, name=name, encoding=encoding, data=data)
        self._schemas[schema_id] = schema
        builder = RecordBuilder()
        schema.write(builder)
        self._chunk += builder.end()

    def add_channel(
        self,
        channel_id: int,
        topic: str,
        message_encoding: str,
        schema_id: int,
        metadata: dict[str, str] | None = None,
    ) -> None:
        self._check_open()
        channel = Channel(
            id=channel_id,
            topic=topic,
            message_encoding=message_encoding,
            schema_id=schema_id,
            metadata=dict(metadata or {}),
        )
        self._channels[channel_id] = channel
        self._channel_counts.setdefault(channel_id, 0)
        builder = RecordBuilder()
        channel.write(builder)
        self._chunk += builder.end()

    def add_message(
        self, channel_id: int, sequence: int, log_time_ns: int, publish_time_ns: int, data: bytes
    ) -> None:
        """Append a message to the open chunk; close the chunk when it reaches chunk_size, and
        before the message when its log time is chunk_duration_ns past the chunk's earliest."""
        if self._closed:
            raise RecorderError(f"{self.path}: writer is closed")
        duration = self._chunk_duration_ns
        if duration is not None and self._chunk_index and \
                log_time_ns - self._chunk_start_ns >= duration:
            self.finish_chunk()
        chunk = self._chunk
        index = self._chunk_index.get(channel_id)
        if index is None:
            index = self._chunk_index[channel_id] = []
        index += (log_time_ns, len(chunk))
        chunk += _pack_message_head(_OP_MESSAGE, _MESSAGE_FIXED_SIZE + len(data), channel_id,
                                    sequence & 0xFFFFFFFF, log_time_ns, publish_time_ns)
        chunk += data
        if log_time_ns < self._chunk_start_ns:
            self._chunk_start_ns = log_time_ns
        if log_time_ns > self._chunk_end_ns:
            self._chunk_end_ns = log_time_ns
        self._channel_counts[channel_id] += 1
        self._message_count += 1
        if len(chunk) >= self._chunk_size:
            self.finish_chunk()

    def finish_chunk(self) -> None:
        """Compress and write the open chunk and its message indexes (no-op when empty)."""
        if not self._chunk:
            return
        raw = self._chunk  # compressed and checksummed in place, no copy
        payload = self._zstd.compress(raw) if self._compression == "zstd" else raw
        comp = self._compression.encode()
        has_messages = bool(self._chunk_index)
        start_ns = self._chunk_start_ns if has_messages else 0
        end_ns = self._chunk_end_ns if has_messages else 0
        head = chunk_record_head(start_ns=start_ns, end_ns=end_ns, uncompressed_size=len(raw),
                                 uncompressed_crc=zlib.crc32(raw), compression=comp,
                                 records_length=len(payload))
        chunk_start = self._offset
        parts: list[bytes | bytearray] = [head, payload]
        chunk_length = len(head) + len(payload)
        index_offsets: dict[int, int] = {}
        pos = chunk_start + chunk_length
        for channel_id, flat in self._chunk_index.items():
            entries = len(flat) // 2
            parts.append(message_index_head(channel_id, entries))
            parts.append(struct.pack(f"<{len(flat)}Q", *flat))
            index_offsets[channel_id] = pos
            pos += message_index_size(entries)
        self._write_parts(parts)
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=start_ns,
                message_end_time=end_ns,
                chunk_start_offset=chunk_start,
                chunk_length=chunk_length,
                message_index_offsets=index_offsets,
                message_index_length=pos - chunk_start - chunk_length,
                compression=self._compression,
                compressed_size=len(payload),
                uncompressed_size=len(raw),
            )
        )
        if has_messages:
            if self._start_ns is None or start_ns < self._start_ns:
                self._start_ns = start_ns
            if self._end_ns is None or end_ns > self._end_ns:
                self._end_ns = end_ns
        self._new_chunk()

    def add_metadata(self, name: str, metadata: dict[str, str]) -> None:
        self._check_open()
        builder = RecordBuilder()
        Metadata(name=name, metadata=dict(metadata)).write(builder)
        record = builder.end()
        self._metadata_indexes.append(MetadataIndex(offset=self._offset, length=len(record),
                                                    name=name))
        self._write(record)

    def add_attachment(
        self, name: str, media_type: str, data: bytes, *, log_time_ns: int, create_time_ns: int
    ) -> None:
        self._check_open()
        builder = RecordBuilder()
        Attachment(create_time=create_time_ns, log_time=log_time_ns, name=name,
                   media_type=media_type, data=data).write(builder)
        record = builder.end()
        self._attachment_indexes.append(
            AttachmentIndex(offset=self._offset, length=len(record), log_time=log_time_ns,
                            create_time=create_time_ns, data_size=len(data), name=name,
                            media_type=media_type)
        )
        self._write(record)

    # -- end -------------------------------------------------------------------------------
    def sync(self) -> None:
        """fsync the file (the data already written reaches the disk), and once its directory
        entry, so that the file itself survives a power cut."""
        if not self._closed:
            os.fsync(self._fd)
            if not self._dir_synced:
                _fsync_dir(self.path)
                self._dir_synced = True

    def close(self) -> None:
        """Write the last chunk, DataEnd, the summary and the footer; fsync (unless
        ``sync_on_close=False``); close. Idempotent."""
        if self._closed:
            return
        try:
            self.finish_chunk()
            builder = RecordBuilder()
            DataEnd(data_section_crc=0).write(builder)  # 0 = not computed (spec)
            self._write(builder.end())
            self._write(self._summary())
            if self._sync_on_close:
                os.fsync(self._fd)
                if not self._dir_synced:
                    _fsync_dir(self.path)
        finally:
            self._closed = True
            os.close(self._fd)

    def _summary(self) -> bytes:
        summary_start = self._offset
        groups: list[tuple[int, list[object]]] = [
            (Opcode.SCHEMA, list(self._schemas.values())),
            (Opcode.CHANNEL, list(self._channels.values())),
            (
                Opcode.STATISTICS,
                [
                    Statistics(
                        message_count=self._message_count,
                        schema_count=len(self._schemas),
                        channel_count=len(self._channels),
                        attachment_count=len(self._attachment_indexes),
                        metadata_count=len(self._metadata_indexes),
                        chunk_count=len(self._chunk_indexes),
                        message_start_time=self._start_ns or 0,
                        message_end_time=self._end_ns or 0,
                        channel_message_counts=dict(self._channel_counts),
                    )
                ],
            ),
            (Opcode.CHUNK_INDEX, list(self._chunk_indexes)),
            (Opcode.ATTACHMENT_INDEX, list(self._attachment_indexes)),
            (Opcode.METADATA_INDEX, list(self._metadata_indexes)),
        ]
        out = bytearray()
        offsets: list[SummaryOffset] = []
        for opcode, records in groups:
            if not records:
                continue
            builder = RecordBuilder()
            for record in records:
                record.write(builder)  # type: ignore[attr-defined]
            data = builder.end()
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start +
                                         len(out), group_length=len(data)))
            out += data
        summary_offset_start = summary_start + len(out)
        builder = RecordBuilder()
        for so in offsets:
            so.write(builder)
        out += builder.end()
        # Footer: summary_start u64, summary_offset_start u64, summary_crc u32; the CRC covers
        # the summary section up to and including summary_offset_start (spec "Footer").
        footer = RECORD_HEADER.pack(Opcode.FOOTER, FOOTER.size) + FOOTER.pack(
            summary_start, summary_offset_start, 0)[:-U32.size]
        crc = zlib.crc32(footer, zlib.crc32(out))
        out += footer + U32.pack(crc) + MAGIC
        return bytes(out)
