"""The MCAP recorder: thread-safe, zstd chunks, bounded crash loss, optional file splitting.

Two modes:

- ``live`` (default, for recording devices): crash-loss bound. A background thread closes the
  open chunk, writes it and fsyncs the file at the latest ``flush_interval_s / 2`` after the
  oldest not-yet-synced write, also when no new writes come. The other half of the interval is
  the budget for compressing, writing and fsyncing. After a SIGKILL or power cut, every message
  written more than ``flush_interval_s`` before it is on disk, in complete chunks that
  :func:`logs.recover.recover` turns into an indexed file. (``stats().max_sync_latency_s``
  shows how much of the budget a flush took; ``on_sync`` hears of every completed sync and
  ``wait_for_syncs`` waits for them.) Times are read from ``monotonic_ns`` (injectable).
- ``offline`` (for writers whose input is data, not devices: simulations, conversions): no
  timer thread and no fsync; chunks close by size (``chunk_size``) and by log time
  (``chunk_duration_s``), so the same messages in the same order give a byte-identical file.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

from google.protobuf.message import Message
from mcap_protobuf.schema import build_file_descriptor_set

from logs.errors import RecorderError, SchemaError
from logs.mcap_writer import McapFileWriter
from logs.schemas import CODEC
from logs.topics import MESSAGE_ENCODING, SCHEMA_ENCODING, TOPICS

log = logging.getLogger(__name__)
_MAX_U64 = 2**64 - 1
MODES = ("live", "offline")
#: offline chunks close after this much log time (and at chunk_size). Measured on `hil simulate`
#: (219 s of log time): 0.5 s gives 13.6 MB in 366 chunks, 1 s 12.0 MB / 220, 2 s 10.8 MB /
#: 110, 5 s 10.2 MB / 49, size only 10.1 MB / 36: 5 s is within 1 % of the smallest file and
#: still bounds each chunk's time span
OFFLINE_CHUNK_DURATION_S = 5.0


@dataclass(frozen=True, slots=True)
class RecorderStats:
    messages: int
    files: int
    chunks: int
    syncs: int
    max_sync_latency_s: float
    """longest time from the oldest unsynced write to the end of its fsync"""


@dataclass(frozen=True, slots=True)
class SyncInfo:
    """A completed flush of the live recorder (given to ``on_sync``): the first
    ``messages_durable`` messages written to the recorder (counted from its start, over all
    files) are on disk; ``latency_s`` is the time from the oldest of them not synced before
    to the end of the fsync, on the recorder's clock."""

    path: Path
    messages_durable: int
    syncs: int
    latency_s: float


def _check_times(topic: str, log_time_ns: int, publish_time_ns: int | None) -> int:
    """RecorderError unless both are ints in [0, 2**64); the publish time (default the log's)."""
    if publish_time_ns is None:
        publish_time_ns = log_time_ns
    for name, value in (("log_time_ns", log_time_ns), ("publish_time_ns", publish_time_ns)):
        if type(value) is not int or not 0 <= value <= _MAX_U64:
            raise RecorderError(f"{topic}: {name} must be an int in [0, 2**64), not {value!r}")
    return publish_time_ns


@dataclass(slots=True)
class _Encoded:
    schema_name: str
    schema_data: bytes
    protobuf: bool  # a protobuf message class (else a logs.schemas dataclass)


#: ``(topic, schema_name, schema_data, data, log_time_ns)`` (:meth:`Recorder.add_listener`)
MessageListener = Callable[[str, str, bytes, bytes, int], None]


class Recorder:
    """Record messages to MCAP. A context manager; ``close()`` is idempotent.

    ``path`` is the file, or with splitting the pattern: ``run.mcap`` gives ``run_0000.mcap``,
    ``run_0001.mcap``, ... (``paths`` lists them). A file starts at ``split_bytes`` bytes or when
    a message's log time is ``split_duration_s`` past the file's first message.

    ``mode``: ``"live"`` or ``"offline"`` (module docstring). ``chunk_duration_s``: close a
    chunk before a message whose log time is this far past the chunk's earliest one (default:
    none when live, :data:`OFFLINE_CHUNK_DURATION_S` offline). ``monotonic_ns`` (live): the
    clock of the flush schedule, default :func:`time.monotonic_ns`. ``on_sync`` (live): called
    from the flush thread after each completed sync with a :class:`SyncInfo` (exceptions are
    logged, never raised).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        flush_interval_s: float = 1.0,
        chunk_size: int = 1 << 20,
        compression: str = "zstd",
        compression_level: int = 3,
        split_bytes: int | None = None,
        split_duration_s: float | None = None,
        overwrite: bool = False,
        metadata: Mapping[str, str] | None = None,
        mode: str = "live",
        chunk_duration_s: float | None = None,
        monotonic_ns: Callable[[], int] = time.monotonic_ns,
        on_sync: Callable[[SyncInfo], None] | None = None,
    ) -> None:
        if mode not in MODES:
            raise RecorderError(f"mode must be one of {MODES}, not {mode!r}")
        if mode == "offline" and chunk_duration_s is None:
            chunk_duration_s = OFFLINE_CHUNK_DURATION_S
        if chunk_duration_s is not None and not chunk_duration_s > 0:
            raise RecorderError(f"chunk_duration_s must be > 0, got {chunk_duration_s}")
        if not flush_interval_s > 0:
            raise RecorderError(f"flush_interval_s must be > 0, got {flush_interval_s}")
        if split_bytes is not None and split_bytes <= 0:
            raise RecorderError(f"split_bytes must be > 0, got {split_bytes}")
        if split_duration_s is not None and not split_duration_s > 0:
            raise RecorderError(f"split_duration_s must be > 0, got {split_duration_s}")
        self._base = Path(path)
        self.mode = mode
        self._live = mode == "live"
        self._clock = monotonic_ns
        self._on_sync = on_sync
        self.flush_interval_s = float(flush_interval_s)
        self._sync_after_s = self.flush_interval_s / 2
        self._writer_kw: dict[str, Any] = dict(
            chunk_size=chunk_size,
            compression=compression,
            compression_level=compression_level,
            overwrite=overwrite,
            chunk_duration_ns=None if chunk_duration_s is None else round(chunk_duration_s * 1e9),
            sync_on_close=self._live,
        )
        self._split = split_bytes is not None or split_duration_s is not None
        self._split_bytes = split_bytes
        self._split_duration_ns = (
            None if split_duration_s is None else int(split_duration_s * 1e9)
        )
        self._metadata = dict(metadata or {})
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        self._io_lock = threading.Lock()  # held while fsync runs or a file is closed
        self._encodings: dict[type, _Encoded] = {}
        self._listeners: list[MessageListener] = []
        #: exceptions raised by listeners (counted, never raised into ``write``)
        self.listener_errors = 0
        #: the first failed chunk write or fsync of the flush thread (a full disk, a removed
        #: drive), None while all went well: what the owner checks to stop recording
        self.failure: OSError | None = None
        #: failed chunk writes and fsyncs of the flush thread (the first is logged)
        self.flush_errors = 0
        self._topic_schema: dict[str, str] = {}
        self._sequence: dict[str, int] = {}
        self.paths: list[Path] = []
        self._closed = False
        self._messages = 0
        self._chunks_done = 0
        self._syncs = 0
        self._synced = threading.Condition()  # notified after each sync (wait_for_syncs)
        self._max_sync_latency_s = 0.0
        self._unsynced_since: int | None = None  # clock time (ns) of oldest unsynced write
        self._writer = self._open_next()
        self._flusher: threading.Thread | None = None
        if self._live:
            self._flusher = threading.Thread(target=self._flush_loop,
                                             name="logs-recorder-flush", daemon=True)
            self._flusher.start()

    # -- files -----------------------------------------------------------------------------
    def _open_next(self) -> McapFileWriter:
        if self._split:
            index = len(self.paths)
            path = self._base.with_name(f"{self._base.stem}_{index:04d}{self._base.suffix}")
        else:
            path = self._base
        try:
            writer = McapFileWriter(path, **self._writer_kw)
        except FileExistsError as exc:
            raise RecorderError(f"{path}: exists (pass overwrite=True to replace it)") from exc
        if self._metadata:
            writer.add_metadata("hil.recorder", self._metadata)
        self.paths.append(path)
        self._channel_ids: dict[str, int] = {}
        self._schema_ids: dict[str, int] = {}
        self._file_first_ns: int | None = None
        return writer

    def _roll_over(self) -> None:
        old = self._writer
        self._chunks_done += old.chunk_count + (0 if old.chunk_empty else 1)
        with self._io_lock:
            old.close()
        self._writer = self._open_next()

    # -- writing ---------------------------------------------------------------------------
    def _encode(self, message: Any) -> tuple[str, bytes, bytes]:
        cls = type(message)
        enc = self._encodings.get(cls)
        if enc is not None:  # a class seen before: its kind is known
            data = message.SerializeToString() if enc.protobuf else CODEC.encode(message)
            return enc.schema_name, enc.schema_data, data
        if isinstance(message, Message):
            data = message.SerializeToString()
            fds = build_file_descriptor_set(cls).SerializeToString()
            enc = self._encodings[cls] = _Encoded(message.DESCRIPTOR.full_name, fds, True)
            return enc.schema_name, enc.schema_data, data
        data = CODEC.encode(message)  # SchemaError for anything else
        enc = self._encodings[cls] = _Encoded(
            CODEC.schema_name(cls), CODEC.file_descriptor_set, False
        )
        return enc.schema_name, enc.schema_data, data

    def write(
        self,
        topic: str,
        message: Any,
        *,
        log_time_ns: int,
        publish_time_ns: int | None = None,
    ) -> None:
        """Record ``message`` (a :mod:`logs.schemas` dataclass or a protobuf message).

        ``log_time_ns``: host receive time, integer ns since the Unix epoch. ``publish_time_ns``:
        the device's stamp where it has one (defaults to ``log_time_ns``). The channel and its
        schema are registered on the topic's first message. Thread-safe.
        """
        if publish_time_ns is None and type(log_time_ns) is int and 0 <= log_time_ns <= _MAX_U64:
            publish_time_ns = log_time_ns  # the common case of _check_times, decided as it does
        else:
            publish_time_ns = _check_times(topic, log_time_ns, publish_time_ns)
        schema_name, schema_data, data = self._encode(message)
        self._write_data(topic, schema_name, schema_data, data, log_time_ns, publish_time_ns)

    def write_encoded(
        self,
        topic: str,
        schema_name: str,
        schema_data: bytes,
        data: bytes,
        *,
        log_time_ns: int,
        publish_time_ns: int | None = None,
    ) -> None:
        """Record a message already serialized (protobuf ``data`` of schema ``schema_name``,
        ``schema_data`` its FileDescriptorSet): the bytes of a record read from a log written
        through unchanged, no decode and encode. The same checks as :meth:`write` on the
        times and the topic's schema; the bytes themselves are not parsed."""
        publish_time_ns = _check_times(topic, log_time_ns, publish_time_ns)
        self._write_data(topic, schema_name, schema_data, data, log_time_ns, publish_time_ns)

    def _write_data(self, topic: str, schema_name: str, schema_data: bytes, data: bytes,
                    log_time_ns: int, publish_time_ns: int) -> None:
        spec = TOPICS.get(topic)
        if spec is not None and spec.schema_name != schema_name:
            raise SchemaError(f"{topic} carries {spec.schema_name}, not {schema_name}")
        with self._lock:
            if self._closed:
                raise RecorderError(f"{self._base}: recorder is closed")
            known = self._topic_schema.setdefault(topic, schema_name)
            if known != schema_name:
                raise SchemaError(f"{topic} was recorded as {known}, not {schema_name}")
            self._maybe_split(log_time_ns)
            writer = self._writer
            channel_id = self._channel_ids.get(topic)
            if channel_id is None:
                channel_id = self._register(topic, schema_name, schema_data)
            sequence = self._sequence.get(topic, 0)
            self._sequence[topic] = sequence + 1
            if self._file_first_ns is None:
                self._file_first_ns = log_time_ns
            try:
                writer.add_message(channel_id, sequence, log_time_ns, publish_time_ns, data)
            except OSError as exc:
                raise RecorderError(f"{writer.path}: write failed: {exc}") from exc
            self._messages += 1
            if self._live and self._unsynced_since is None:
                self._unsynced_since = self._clock()
                self._wake.notify()
        for listener in self._listeners:
            try:
                listener(topic, schema_name, schema_data, data, log_time_ns)
            except Exception:
                self.listener_errors += 1

    def add_listener(self, listener: MessageListener) -> None:
        """Call ``listener(topic, schema_name, schema_data, data, log_time_ns)`` after each
        message written (``data``: the bytes written, ``schema_data``: its protobuf file
        descriptor set), from the writing thread; an exception it raises is counted in
        :attr:`listener_errors`, never raised into :meth:`write`."""
        self._listeners.append(listener)

    def _register(self, topic: str, schema_name: str, schema_data: bytes) -> int:
        writer = self._writer
        schema_id = self._schema_ids.get(schema_name)
        if schema_id is None:
            schema_id = self._schema_ids[schema_name] = len(self._schema_ids) + 1
            writer.add_schema(schema_id, schema_name, SCHEMA_ENCODING, schema_data)
        channel_id = self._channel_ids[topic] = len(self._channel_ids) + 1
        writer.add_channel(channel_id, topic, MESSAGE_ENCODING, schema_id)
        return channel_id

    def _maybe_split(self, log_time_ns: int) -> None:
        if not self._split or self._writer.message_count == 0:
            return
        too_big = self._split_bytes is not None and self._writer.size_bytes >= self._split_bytes
        first = self._file_first_ns
        too_long = (
            self._split_duration_ns is not None
            and first is not None
            and log_time_ns - first >= self._split_duration_ns
        )
        if too_big or too_long:
            self._roll_over()

    # -- durability ------------------------------------------------------------------------
    def _flush_loop(self) -> None:
        sync_after_ns = round(self._sync_after_s * 1e9)
        while True:
            with self._lock:
                since: int | None = None
                while not self._closed:
                    since = self._unsynced_since
                    if since is None:
                        self._wake.wait()
                        continue
                    remaining_ns = since + sync_after_ns - self._clock()
                    if remaining_ns <= 0:
                        break
                    self._wake.wait(remaining_ns / 1e9)
                if self._closed or since is None:
                    return
                writer = self._writer
                try:
                    writer.finish_chunk()
                except OSError as exc:
                    self._flush_failed(writer.path, "cannot write chunk", exc)
                self._unsynced_since = None
                durable = self._messages
            with self._io_lock:
                try:
                    writer.sync()
                except OSError as exc:
                    self._flush_failed(writer.path, "fsync failed", exc)
            latency_s = (self._clock() - since) / 1e9
            with self._synced:
                self._syncs += 1
                self._max_sync_latency_s = max(self._max_sync_latency_s, latency_s)
                syncs = self._syncs
                self._synced.notify_all()
            if latency_s > self.flush_interval_s:
                log.warning("%s: flush took %.3f s, over the %.3f s crash-loss bound",
                            writer.path, latency_s, self.flush_interval_s)
            if self._on_sync is not None:
                try:
                    self._on_sync(SyncInfo(writer.path, durable, syncs, latency_s))
                except Exception:  # a hook must not stop the flushing
                    log.exception("%s: on_sync hook failed", writer.path)

    def _flush_failed(self, path: Path, what: str, exc: OSError) -> None:
        """Count a failed write of the flush thread; the first is kept in :attr:`failure`
        and logged (a full disk fails every flush after it: one line, not one a second)."""
        self.flush_errors += 1
        if self.failure is None:
            self.failure = exc
            log.error("%s: %s: %s", path, what, exc)

    def wait_for_syncs(self, count: int, timeout_s: float) -> bool:
        """Wait until ``count`` syncs have completed (live mode); False after ``timeout_s``."""
        with self._synced:
            return self._synced.wait_for(lambda: self._syncs >= count, timeout_s)

    def flush(self) -> None:
        """Close the open chunk and fsync now."""
        with self._lock:
            if self._closed:
                return
            writer = self._writer
            writer.finish_chunk()
            self._unsynced_since = None
        with self._io_lock:
            writer.sync()

    def stats(self) -> RecorderStats:
        with self._lock:
            w = self._writer
            chunks = self._chunks_done + w.chunk_count + (0 if w.chunk_empty else 1)
            return RecorderStats(
                messages=self._messages,
                files=len(self.paths),
                chunks=chunks if not self._closed else self._chunks_done,
                syncs=self._syncs,
                max_sync_latency_s=self._max_sync_latency_s,
            )

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Write the last chunk and the summary, fsync and close. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._wake.notify_all()
        if self._flusher is not None:
            self._flusher.join()
        w = self._writer
        self._chunks_done += w.chunk_count + (0 if w.chunk_empty else 1)
        with self._io_lock:
            w.close()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
