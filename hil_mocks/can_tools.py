"""Offline CAN log tools behind ``hil can decode`` and ``hil can convert``.

Any format python-can reads or writes (``.asc .blf .csv .db .log .mf4 .trc``, ``.txt`` out)
plus ``.mcap`` through the project's plug-in (:mod:`hil_mocks.can_io`). Every problem with the
input is a typed error: :class:`~hil_mocks.errors.CanLogFormatError` (unknown or unreadable
format), :class:`~hil_mocks.errors.ReplaySourceError` (missing file),
:class:`~hil_mocks.errors.DbcError` (DBC cannot be parsed or lacks a requested message).
Frames that cannot be decoded are counted per reason and per id, never dropped silently.
"""

from __future__ import annotations

import math
import os
from collections import Counter
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import cantools

from hil_mocks.errors import CanLogFormatError, DbcError, MockError, ReplaySourceError


def _suffix(path: Path) -> str:
    suffixes = [s.lower() for s in path.suffixes]
    if suffixes and suffixes[-1] == ".gz" and len(suffixes) >= 2:
        return suffixes[-2] + ".gz"
    return path.suffix.lower()


def read_log(path: str | os.PathLike[str]) -> Iterator[can.Message]:
    """Every frame of a CAN log in file order; typed errors for a missing or bad file."""
    p = Path(path)
    if not p.is_file():
        raise ReplaySourceError(f"{p}: no such CAN log")
    try:
        reader = can.LogReader(p)
    except ValueError as exc:
        raise CanLogFormatError(f"{p}: unknown CAN log format {_suffix(p)!r}") from exc
    with reader:
        try:
            yield from reader
        except MockError:
            raise
        except (ValueError, IndexError, KeyError, UnicodeDecodeError, OSError) as exc:
            raise CanLogFormatError(f"{p}: cannot read as {_suffix(p)}: {exc}") from exc


def load_dbc(path: str | os.PathLike[str]) -> Any:
    p = Path(path)
    if not p.is_file():
        raise ReplaySourceError(f"{p}: no such DBC file")
    try:
        return cantools.database.load_file(str(p), database_format="dbc", strict=False)
    except (cantools.database.UnsupportedDatabaseFormatError, ValueError, KeyError,
            UnicodeDecodeError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise DbcError(f"{p}: cannot parse DBC: {first}") from exc


@dataclass(frozen=True)
class DecodedFrame:
    timestamp_s: float
    arbitration_id: int
    name: str
    signals: dict[str, float | int | str]
    channel: str | None


@dataclass
class DecodeReport:
    frames: int = 0
    decoded: int = 0
    filtered_out: int = 0  #: in the DBC but not among --messages
    unknown_id: Counter[int] = field(default_factory=Counter)  #: id not in the DBC
    undecodable: Counter[int] = field(default_factory=Counter)  #: in the DBC, decode failed
    reasons: Counter[str] = field(default_factory=Counter)

    @property
    def not_decoded(self) -> int:
        return sum(self.unknown_id.values()) + sum(self.undecodable.values())


def _signal_value(value: Any) -> float | int | str:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return value
    if isinstance(value, bool):
        return int(value)
    return str(value)  # cantools NamedSignalValue (a choice)


def select_messages(db: Any, wanted: Sequence[str] | None) -> set[int] | None:
    """Frame ids of the ``--messages`` (names, or ids like 0x1D0 / 464); None = all."""
    if not wanted:
        return None
    ids: set[int] = set()
    for item in wanted:
        try:
            ids.add(db.get_message_by_name(item).frame_id)
            continue
        except KeyError:
            pass
        try:
            frame_id = int(item, 0)
            db.get_message_by_frame_id(frame_id)
        except (ValueError, KeyError) as exc:
            raise DbcError(f"message {item!r} is not in the DBC") from exc
        ids.add(frame_id)
    return ids


def decode_frames(
    messages: Iterable[can.Message], db: Any, only_ids: set[int] | None, report: DecodeReport
) -> Iterator[DecodedFrame]:
    """Decode each frame with the DBC; count every frame that cannot be in ``report``."""
    known = {m.frame_id: m for m in db.messages}
    for msg in messages:
        report.frames += 1
        if msg.is_error_frame or msg.is_remote_frame:
            report.unknown_id[msg.arbitration_id] += 1
            report.reasons["error or remote frame"] += 1
            continue
        spec = known.get(msg.arbitration_id)
        if spec is None:
            report.unknown_id[msg.arbitration_id] += 1
            report.reasons["id not in DBC"] += 1
            continue
        if only_ids is not None and msg.arbitration_id not in only_ids:
            report.filtered_out += 1
            continue
        try:
            values = spec.decode(bytes(msg.data), decode_choices=True, scaling=True)
        except Exception as exc:  # cantools raises DecodeError, ValueError, struct.error, ...
            report.undecodable[msg.arbitration_id] += 1
            report.reasons[type(exc).__name__] += 1
            continue
        report.decoded += 1
        yield DecodedFrame(
            timestamp_s=msg.timestamp,
            arbitration_id=msg.arbitration_id,
            name=spec.name,
            signals={k: _signal_value(v) for k, v in values.items()},
            channel=None if msg.channel is None else str(msg.channel),
        )


def format_line(frame: DecodedFrame) -> str:
    def fmt(v: float | int | str) -> str:
        if isinstance(v, float):
            return f"{v:.6g}" if math.isfinite(v) else str(v)
        return str(v)

    sigs = " ".join(f"{k}={fmt(v)}" for k, v in frame.signals.items())
    return f"{frame.timestamp_s:.6f} 0x{frame.arbitration_id:X} {frame.name} {sigs}"


@dataclass(frozen=True)
class ConvertReport:
    frames_in: int
    frames_out: int


def convert_log(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> ConvertReport:
    """Copy every frame of ``src`` into ``dst`` (formats chosen by suffix)."""
    s, d = Path(src), Path(dst)
    if s.is_file() and d.exists() and s.resolve() == d.resolve():
        raise CanLogFormatError(f"{s}: input and output are the same file")
    frames = read_log(s)
    first = next(frames, None)  # surface input errors before creating the output
    try:
        writer = can.Logger(d)
    except ValueError as exc:
        raise CanLogFormatError(f"{d}: unknown CAN log format {_suffix(d)!r}") from exc
    n = 0
    try:
        with writer:
            if first is not None:
                writer.on_message_received(first)
                n = 1
                for msg in frames:
                    writer.on_message_received(msg)
                    n += 1
    except MockError:
        d.unlink(missing_ok=True)  # no half-converted output that looks complete
        raise
    return ConvertReport(frames_in=n, frames_out=n)
