"""Recovery: a complete, indexed MCAP file from a truncated or damaged one.

Every message the reader can decode (see :mod:`logs.reader`) is copied in file order with its
channel, schema, times and sequence, plus metadata and attachment records; what was skipped is
reported. The output is written to a temporary file next to it and renamed into place once it
is complete, so a failed recovery never leaves a half-written OUT.
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Attachment, Metadata

from logs.errors import RecoveryError
from logs.mcap_writer import McapFileWriter
from logs.reader import Dropped, LogRecord, McapFile, ReadReport


@dataclass(slots=True)
class RecoveryReport:
    """What :func:`recover` did: the input's read report, messages and channels copied."""

    source: ReadReport
    output: Path
    messages: int = 0
    channels: int = 0
    metadata: int = 0
    attachments: int = 0
    dropped: list[Dropped] = field(default_factory=list)


def _same_file(a: Path, b: Path) -> bool:
    if a.resolve() == b.resolve():
        return True
    try:
        return b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def recover(
    src: str | os.PathLike[str],
    dst: str | os.PathLike[str],
    *,
    overwrite: bool = False,
    chunk_size: int = 1 << 20,
) -> RecoveryReport:
    """Copy every complete message of ``src`` into a new complete MCAP file ``dst``.

    Raises :class:`RecoveryError` when ``dst`` is ``src`` (or the same file under another name)
    or exists without ``overwrite``; the typed open errors of :mod:`logs.reader` for a missing,
    empty, non-MCAP or directory ``src``. ``src`` is only read.
    """
    src_p, dst_p = Path(src), Path(dst)
    if _same_file(src_p, dst_p):
        raise RecoveryError(f"{dst_p}: output is the input file; refusing to overwrite it")
    if dst_p.exists() and not overwrite:
        raise RecoveryError(f"{dst_p}: exists (use --force / overwrite=True to replace it)")
    tmp = dst_p.with_name(f".{dst_p.name}.recovering-{os.getpid()}")
    with McapFile(src_p) as f:
        report = RecoveryReport(f.report, dst_p)
        writer = McapFileWriter(tmp, chunk_size=chunk_size, overwrite=True,
                                library=f"hil-slam-stack logs recover ({f.report.library})")
        try:
            schema_ids: dict[int, int] = {}
            channel_ids: dict[int, int] = {}
            for item in f.iter_file_order():
                if isinstance(item, LogRecord):
                    ch = item.channel
                    new_cid = channel_ids.get(ch.id)
                    if new_cid is None:
                        sid = 0
                        if ch.schema is not None:
                            sid = schema_ids.get(ch.schema.id, 0)
                            if not sid:
                                sid = schema_ids[ch.schema.id] = len(schema_ids) + 1
                                writer.add_schema(sid, ch.schema.name, ch.schema.encoding,
                                                  ch.schema.data)
                        new_cid = channel_ids[ch.id] = len(channel_ids) + 1
                        writer.add_channel(new_cid, ch.topic, ch.message_encoding, sid,
                                           ch.metadata)
                    writer.add_message(new_cid, item.sequence, item.log_time_ns,
                                       item.publish_time_ns, item.data)
                    report.messages += 1
                elif isinstance(item, Metadata):
                    writer.add_metadata(item.name, item.metadata)
                    report.metadata += 1
                elif isinstance(item, Attachment):
                    writer.add_attachment(item.name, item.media_type, item.data,
                                          log_time_ns=item.log_time,
                                          create_time_ns=item.create_time)
                    report.attachments += 1
            writer.close()
            os.replace(tmp, dst_p)
        except BaseException:
            with contextlib.suppress(Exception):  # a full disk fails the close too
                writer.close()
            tmp.unlink(missing_ok=True)
            raise
        report.channels = len(channel_ids)
        report.dropped = list(f.report.dropped)
    return report
