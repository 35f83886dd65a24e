"""Offline CAN log tools behind ``hil can decode`` and ``hil can convert``.

Any format python-can reads or writes (``.asc .blf .csv .db .log .mf4 .trc``, ``.txt`` out)
plus ``.mcap`` through the project's plug-in (:mod:`hil_mocks.can_io`). Every problem with the
input is a typed error: :class:`~hil_mocks.errors.CanLogFormatError` (unknown or unreadable
format), :class:`~hil_mocks.errors.ReplaySourceError` (missing file),
:class:`~hil_mocks.errors.DbcError` (DBC cannot be parsed or lacks a requested message).
Frames that cannot be decoded are counted per reason and per id, never dropped silently; lines
python-can's readers skip (they log a warning and go on) are counted in :class:`ReadStats`.

A log with no frames: an empty text log (``.log``, ``.asc``, ``.csv``, ``.trc``), a text log
holding only its header or comments, or a binary log (``.blf``, ``.mf4``, ``.db``, ``.mcap``)
whose header was read, is :class:`~hil_mocks.errors.EmptyCanLogError`. A non-empty text file
in which python-can finds no frame, or an empty (0-byte) binary file, is not a log of that
format (:class:`~hil_mocks.errors.CanLogFormatError`).
DBCs are loaded as the drivers load them (:mod:`drivers.dbc`: cantools' strict load, else the
relaxations real cars' DBCs need, each named in a note).
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import math
import os
from collections import Counter
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from drivers import dbc as dbc_loader
from hil_mocks.errors import (
    CanLogFormatError,
    DbcError,
    EmptyCanLogError,
    MockError,
    ReplaySourceError,
)

#: text formats: python-can's readers skip lines they cannot parse (so a file of another kind
#: reads as 0 frames); the line starts that are only header or comments in each
TEXT_HEADERS: dict[str, tuple[str, ...]] = {
    ".asc": ("date ", "base ", "internal events", "no internal events", "//",
             "begin triggerblock", "end triggerblock", "start of measurement"),
    ".log": ("#",),
    ".csv": ("timestamp,",),
    ".trc": (";",),
    ".txt": (),
}


def _suffix(path: Path) -> str:
    suffixes = [s.lower() for s in path.suffixes]
    if suffixes and suffixes[-1] == ".gz" and len(suffixes) >= 2:
        return suffixes[-2] + ".gz"
    return path.suffix.lower()


@dataclass
class ReadStats:
    """What :func:`read_log` read: frames, lines python-can skipped with a warning, and how the
    times of an ``.asc`` log were set (``times``: a note, empty for other formats)."""

    frames: int = 0
    skipped: list[str] = field(default_factory=list)
    times: str = ""


#: ASC header month names (English, and the German ones Vector's tools also write)
_ASC_MONTHS = {name: k for k, names in enumerate(
    (("jan",), ("feb",), ("mar", "mär"), ("apr",), ("may", "mai"), ("jun",), ("jul",),
     ("aug",), ("sep",), ("oct", "okt"), ("nov",), ("dec", "dez")), start=1) for name in names}


def asc_datetime(text: str, zone: str = "UTC") -> float | None:
    """The Unix time of an ASC header date (``date``/``Begin Triggerblock``, weekday already
    removed: ``Dec 15 10:40:00.500 am 2026``, ``Dez 15 22:40:00 2026``) read as a wall time
    in ``zone`` (an IANA name); None when it is not such a date."""
    import datetime as dt
    from zoneinfo import ZoneInfo

    parts = text.split()
    if len(parts) not in (4, 5) or parts[0].lower() not in _ASC_MONTHS:
        return None
    month = _ASC_MONTHS[parts[0].lower()]
    clock, ampm = parts[2], parts[3].lower() if len(parts) == 5 else None
    if ampm is not None and ampm not in ("am", "pm"):
        return None
    try:
        day, year = int(parts[1]), int(parts[-1])
        hms, _, frac = clock.partition(".")
        h, m, sec = (int(v) for v in hms.split(":"))
        micro = int((frac + "000000")[:6]) if frac else 0
        if ampm is not None:
            if not 1 <= h <= 12:
                return None
            h = h % 12 + (12 if ampm == "pm" else 0)
        wall = dt.datetime(year, month, day, h, m, sec, micro, tzinfo=ZoneInfo(zone))
    except ValueError:
        return None
    return wall.timestamp()


class _ZonedAscReader(can.ASCReader):
    """python-can's ASC reader with absolute times: its header and trigger-block dates read
    in a named time zone (python-can reads them in the machine's local zone, so the same file
    gave other times on another machine), and a date it cannot read taken as 0 (times from
    0 s) with a note instead of an error."""

    def __init__(self, file: Any, zone: str, stats: ReadStats) -> None:
        self._zone = zone
        self._stats = stats
        super().__init__(file, relative_timestamp=False)

    def _datetime_to_timestamp(self, datetime_string: str) -> float:  # type: ignore[override]
        t = asc_datetime(datetime_string, self._zone)
        if t is None:
            self._stats.times = (f"its date {datetime_string!r} is not readable: times from "
                                 "0 s (relative)")
            return 0.0
        if not self._stats.times:
            self._stats.times = f"times from its date {datetime_string!r} read as {self._zone}"
        return t


def check_zone(zone: str) -> str:
    """``zone`` if it names an IANA time zone (``UTC``, ``Europe/Berlin``); else
    :class:`CanLogFormatError`."""
    from zoneinfo import ZoneInfo

    try:
        ZoneInfo(zone)
    except (ValueError, KeyError, OSError) as exc:  # ZoneInfoNotFoundError is a KeyError
        raise CanLogFormatError(f"--tz {zone}: not a time zone (an IANA name such as UTC or "
                                "Europe/Berlin)") from exc
    return zone


class _CollectWarnings(logging.Handler):
    def __init__(self, out: list[str]) -> None:
        super().__init__(logging.WARNING)
        self.out = out

    def emit(self, record: logging.LogRecord) -> None:
        self.out.append(record.getMessage())


@contextlib.contextmanager
def _can_warnings(out: list[str]) -> Iterator[None]:
    """python-can's readers log a warning per line they skip: collect them instead."""
    logger = logging.getLogger("can")
    handler = _CollectWarnings(out)
    propagate = logger.propagate
    logger.addHandler(handler)
    logger.propagate = False
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.propagate = propagate


def _header_only(path: Path, suffix: str) -> bool:
    """True when every non-blank line of a text log is header or comment (an empty log)."""
    starts = TEXT_HEADERS.get(suffix.removesuffix(".gz"), ())
    opener: Any = open
    if suffix.endswith(".gz"):
        import gzip

        opener = gzip.open
    try:
        with opener(path, "rt", encoding="utf-8", errors="replace") as fh:
            return all(not line.strip() or line.strip().lower().startswith(starts)
                       for line in fh)
    except OSError:
        return False


def read_log(path: str | os.PathLike[str], stats: ReadStats | None = None, *,
             tz: str = "UTC") -> Iterator[can.Message]:
    """Every frame of a CAN log in file order; typed errors for a missing, bad or empty file.

    An ``.asc`` log's times are absolute: its ``date`` / ``Begin Triggerblock`` wall time read
    in the zone ``tz`` (default UTC, as python-can reads ``.blf`` and ``.trc`` start times),
    plus each frame's offset; ``stats.times`` says how (python-can's own reader gives times
    from 0 s, i.e. 1970, or with ``relative_timestamp=False`` the machine's local zone).

    Any exception of python-can's reader on the file's content is a
    :class:`CanLogFormatError` (the readers raise ``ValueError``, ``struct.error``,
    ``BLFParseError``, ``zlib.error``, ... on bad input).
    """
    p = Path(path)
    st = stats if stats is not None else ReadStats()
    if not p.is_file():
        raise ReplaySourceError(f"{p}: no such CAN log")
    fmt = _suffix(p)
    size = p.stat().st_size
    if size == 0:
        if fmt.removesuffix(".gz") in TEXT_HEADERS:
            raise EmptyCanLogError(f"{p}: empty file, no CAN frames")
        raise CanLogFormatError(f"{p}: empty file, not a {fmt} log (no header)")
    with _can_warnings(st.skipped):
        reader: Any
        try:
            if fmt.removesuffix(".gz") == ".asc":
                import gzip

                # the reader owns the file: ``with reader`` below closes it
                fh = (gzip.open(p, "rt", encoding="utf-8", errors="replace")  # noqa: SIM115
                      if fmt.endswith(".gz")
                      else p.open(encoding="utf-8", errors="replace"))  # noqa: SIM115
                reader = _ZonedAscReader(fh, check_zone(tz), st)
            else:
                reader = can.LogReader(p)
        except ValueError as exc:
            if "unknown" in str(exc).lower() or "no read support" in str(exc).lower():
                raise CanLogFormatError(f"{p}: unknown CAN log format {fmt!r}") from exc
            raise CanLogFormatError(f"{p}: cannot read as {fmt}: {exc}") from exc
        except MockError:
            raise
        except Exception as exc:
            raise CanLogFormatError(f"{p}: cannot read as {fmt}: {_reason(exc)}") from exc
        with reader:
            try:
                for msg in reader:
                    st.frames += 1
                    yield msg
            except MockError:
                raise
            except Exception as exc:
                raise CanLogFormatError(f"{p}: cannot read as {fmt}: {_reason(exc)}") from exc
    if fmt.removesuffix(".gz") == ".asc" and not st.times:
        st.times = "no date in its header: times from 0 s (relative)"
    if st.frames == 0:
        if fmt.removesuffix(".gz") in TEXT_HEADERS and not _header_only(p, fmt):
            skipped = f" ({len(st.skipped)} lines skipped by python-can)" if st.skipped else ""
            raise CanLogFormatError(f"{p}: no CAN frames in {size} bytes: not a {fmt} log"
                                    f"{skipped}")
        raise EmptyCanLogError(f"{p}: no CAN frames (the log holds only its header)")


def _reason(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    first = text[0] if text else ""
    name = type(exc).__name__
    if name == "error":  # struct.error, zlib.error
        name = f"{type(exc).__module__}.error"
    return f"{name}: {first}" if first else name


def load_dbc(path: str | os.PathLike[str], notes: list[str] | None = None) -> Any:
    """The DBC as the drivers load it (:func:`drivers.dbc.load_dbc`: strictly, else with
    the named relaxations real cars' DBCs need, appended to ``notes``)."""
    p = Path(path)
    if not p.is_file():
        raise ReplaySourceError(f"{p}: no such DBC file")
    try:
        loaded = dbc_loader.load_dbc(p)
    except dbc_loader.DbcLoadError as exc:
        raise DbcError(str(exc)) from exc
    if notes is not None:
        notes.extend(loaded.notes)
    return loaded.db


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
    #: per undecodable id: cantools' reason (first line of its message) -> frames
    undecodable_reasons: dict[int, Counter[str]] = field(default_factory=dict)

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
    # a standard and an extended frame with the same number are different messages
    known = {(m.frame_id, bool(m.is_extended_frame)): dbc_loader.MessageDecoder(m)
             for m in db.messages}
    for msg in messages:
        report.frames += 1
        if msg.is_error_frame or msg.is_remote_frame:
            report.unknown_id[msg.arbitration_id] += 1
            report.reasons["error or remote frame"] += 1
            continue
        decoder = known.get((msg.arbitration_id, bool(msg.is_extended_id)))
        if decoder is None:
            report.unknown_id[msg.arbitration_id] += 1
            report.reasons["id not in DBC"] += 1
            continue
        if only_ids is not None and msg.arbitration_id not in only_ids:
            report.filtered_out += 1
            continue
        try:
            values = decoder.decode(bytes(msg.data))
        except Exception as exc:  # cantools raises DecodeError, ValueError, struct.error, ...
            report.undecodable[msg.arbitration_id] += 1
            report.reasons[type(exc).__name__] += 1
            report.undecodable_reasons.setdefault(msg.arbitration_id, Counter())[
                _reason(exc)] += 1
            continue
        report.decoded += 1
        yield DecodedFrame(
            timestamp_s=msg.timestamp,
            arbitration_id=msg.arbitration_id,
            name=decoder.message.name,
            signals={k: _signal_value(v) for k, v in values.items()},
            channel=None if msg.channel is None else str(msg.channel),
        )


def undecodable_lines(report: DecodeReport, *, max_reasons: int = 3) -> list[str]:
    """``0x1D0: 1032 frames undecodable (reason)``, one line per id and reason, the
    ``max_reasons`` commonest per id; the rest of that id in one line (cantools puts values in
    its reasons, e.g. every multiplexer id it did not expect, so they can be hundreds)."""
    out = []

    def frames(n: int) -> str:
        return f"{n} frame{'s' if n != 1 else ''}"

    for frame_id in sorted(report.undecodable_reasons):
        ranked = sorted(report.undecodable_reasons[frame_id].items(),
                        key=lambda kv: (-kv[1], kv[0]))
        for reason, n in ranked[:max_reasons]:
            out.append(f"0x{frame_id:X}: {frames(n)} undecodable ({reason})")
        rest = ranked[max_reasons:]
        if rest:
            out.append(f"0x{frame_id:X}: {frames(sum(n for _, n in rest))} more undecodable "
                       f"for {len(rest)} other reason{'s' if len(rest) != 1 else ''}")
    return out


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
    #: frames the output format's writer refused, by its warning (python-can's TRC writer
    #: holds no CAN FD, error or remote frame: it warns and writes nothing)
    not_written: Counter[str] = field(default_factory=Counter)


def check_output_format(path: str | os.PathLike[str]) -> None:
    """Raise :class:`CanLogFormatError` unless python-can (or a plug-in) writes ``path``'s
    format; checked before any work, so no input is read for an output that cannot be made."""
    from importlib.metadata import entry_points

    from can.io.logger import MESSAGE_WRITERS

    fmt = _suffix(Path(path))
    real = fmt.removesuffix(".gz") if fmt.endswith(".gz") and fmt != ".gz" else fmt
    plugins = {ep.name for ep in entry_points(group="can.io.message_writer")}
    if real.lower() not in {k.lower() for k in MESSAGE_WRITERS} | plugins:
        raise CanLogFormatError(f"{path}: unknown CAN log format {fmt!r}")


def convert_log(src: str | os.PathLike[str], dst: str | os.PathLike[str],
                stats: ReadStats | None = None, *, tz: str = "UTC") -> ConvertReport:
    """Copy every frame of ``src`` into ``dst`` (formats chosen by suffix).

    Refuses ``dst`` when it is ``src`` (the same file: hard links and symlinks count); input
    errors, and :class:`EmptyCanLogError` for a log without frames, come before ``dst`` is
    created. ``dst`` is replaced if it exists: the CLI applies :mod:`hil.outputs` first.
    """
    s, d = Path(src), Path(dst)
    if _same_file(s, d):
        raise CanLogFormatError(f"{d}: output is the input file {s}; refusing to overwrite it")
    st = stats if stats is not None else ReadStats()
    frames = read_log(s, st, tz=tz)
    first = next(frames)  # input errors, or EmptyCanLogError, before creating the output
    try:
        if d.suffix.lower() == ".mcap":  # a file conversion is offline: same input, same bytes
            from hil_mocks.can_io import McapCanWriter

            writer: Any = McapCanWriter(d, mode="offline")
        else:
            writer = can.Logger(d)
    except ValueError as exc:
        raise CanLogFormatError(f"{d}: unknown CAN log format {_suffix(d)!r}") from exc
    n = written = 0
    refused: Counter[str] = Counter()
    warned: list[str] = []
    try:
        # the writer's warnings are its own (not lines the reader skipped): a frame it warns
        # about is one it did not write
        with writer, _can_warnings(warned):
            for msg in itertools.chain([first], frames):
                n += 1
                skipped = len(st.skipped)
                writer.on_message_received(msg)
                if warned:
                    refused[warned[0]] += 1
                    warned.clear()
                    del st.skipped[skipped:]  # the reader's collector heard it too
                else:
                    written += 1
    except BaseException:
        d.unlink(missing_ok=True)  # no half-converted output that looks complete
        raise
    return ConvertReport(frames_in=n, frames_out=written, not_written=refused)


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False
