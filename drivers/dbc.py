"""Loading a DBC as real cars' DBCs are written: cantools' strict load first, then, only when
that refuses the file, the relaxations that keep its messages readable, each one named.

Of the 58 DBC files of opendbc 0.3.1 (comma.ai's database of production cars, MIT; measured
here with cantools 45.1), cantools' default (strict) load refused 22: 10 for signals that
overlap or do not fit their message (alternative readings of the same bits), 6 for 29-bit ids
written without the extended flag (bit 31 of the id on a ``BO_`` line), 2 for ``VAL_`` tables
of signals that do not exist, and 4 for syntax cantools' parser does not accept (names that
start with a digit, for instance). :func:`load_dbc` loads 18 of them too (54 of 58) and says
what it relaxed; what is left (names that start with a digit, a ``BO_`` line cantools does not
parse, ids wider than 29 bits) stays an error with cantools' reason.

The relaxations:

- ``strict=False``: cantools keeps overlapping signals, and signals that run past the
  message's length. cantools then decodes no signal of a message whose signals overlap
  ("unpacking failed"): :class:`MessageDecoder` decodes such a message signal by signal. A
  driver that maps signals checks its own (:func:`mapped_signals_problem`).
- ids above 0x7FF without the extended flag are read as extended (29-bit) ids: the id is
  given the flag on its ``BO_`` line and everywhere the file names that message.
- ``VAL_`` lines whose signal does not exist are left out; ``VAL_`` lines without their
  closing ``;`` are closed.
- ``CM_`` comments of a form cantools does not parse (``CM_ SG_ 304 "..."`` without the
  signal's name, ``CM_ 145 "..."``) are left out: a comment carries nothing a decoder needs.
- numbers without their leading zero in signal lines (``(.25,-500)``) are read as ``0.25``.

Over all 115 DBC files of that package (with the generator's partial files), the strict load
reads 81 and :func:`load_dbc` 111; 54 of the 58 complete ones.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cantools

#: a DBC's flag for an extended (29-bit) id in its ``BO_`` lines
EXTENDED_FLAG = 0x80000000
#: the keywords after which a DBC names a message by its id
_ID_REF = re.compile(r"\b(BO_|VAL_|SG_|SG_MUL_VAL_|BO_TX_BU_|SIG_VALTYPE_|SIG_GROUP_)(\s+)(\d+)\b")
_BO_LINE = re.compile(r"^\s*BO_\s+(\d+)\s", re.MULTILINE)
_UNUSED_VAL = re.compile(r"^\s*VAL_\s+(\d+)\s+(\w+)", re.MULTILINE)
#: a ``CM_`` statement (its text may span lines), and one of the forms cantools parses
_CM_ANY = re.compile(r'^[ \t]*CM_\b(?:[^"\n;]*)"(?:[^"\\]|\\.)*"[ \t]*;[ \t]*\n?',
                     re.MULTILINE)
_CM_OK = re.compile(r'^[ \t]*CM_\s+(?:(?:BU_\s+\w+|BO_\s+\d+|SG_\s+\d+\s+\w+|EV_\s+\w+)\s+)?'
                    r'"(?:[^"\\]|\\.)*"[ \t]*;')
#: a number written without its leading zero (``(.25,-500)``, ``[-.5|1]``) in a signal line
_BARE_FRACTION = re.compile(r"(?<=[(,\[|])(-?)\.(?=\d)")


class DbcLoadError(ValueError):
    """The DBC cannot be read (missing, not text, or syntax cantools does not parse)."""


@dataclass(frozen=True)
class LoadedDbc:
    """A loaded DBC and what had to be relaxed to load it (empty: loaded strictly)."""

    db: Any  # cantools.database.can.Database
    notes: tuple[str, ...]

    @property
    def strict(self) -> bool:
        return not self.notes


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _flag_extended(text: str) -> tuple[str, int]:
    """``text`` with every id above 0x7FF that lacks the extended flag given it, on its
    ``BO_`` line and in every reference to it; and how many ids."""
    ids = {int(m.group(1)) for m in _BO_LINE.finditer(text)}
    bad = {i for i in ids if 0x7FF < i < (1 << 29)}
    if not bad:
        return text, 0

    def fix(m: re.Match[str]) -> str:
        i = int(m.group(3))
        return f"{m.group(1)}{m.group(2)}{i | EXTENDED_FLAG}" if i in bad else m.group(0)

    return _ID_REF.sub(fix, text), len(bad)


def _drop_unused_val(text: str) -> tuple[str, int]:
    """``text`` without the ``VAL_`` lines that name a signal no message of the file has."""
    signals: set[tuple[int, str]] = set()
    current: int | None = None
    for line in text.splitlines():
        s = line.strip()
        if s.startswith("BO_ "):
            parts = s.split()
            current = int(parts[1]) if len(parts) > 1 and parts[1].isdigit() else None
        elif s.startswith("SG_ ") and current is not None:
            parts = s.split()
            if len(parts) > 1:
                signals.add((current, parts[1]))
    kept, dropped = [], 0
    for line in text.splitlines(keepends=True):
        m = _UNUSED_VAL.match(line)
        if m is not None and (int(m.group(1)), m.group(2)) not in signals:
            dropped += 1
            continue
        kept.append(line)
    return "".join(kept), dropped


def _drop_bad_comments(text: str) -> tuple[str, int]:
    """``text`` without the ``CM_`` statements of a form cantools does not parse (a signal
    comment without the signal's name, a message id without ``BO_``): comments carry nothing
    a decoder needs."""
    dropped = 0

    def keep(m: re.Match[str]) -> str:
        nonlocal dropped
        if _CM_OK.match(m.group(0)):
            return m.group(0)
        dropped += 1
        return ""

    return _CM_ANY.sub(keep, text), dropped


def _per_line(text: str, fix: Callable[[str], tuple[str, int]]) -> tuple[str, int]:
    """``text`` with ``fix(line) -> (line, changes)`` applied to every line; the changes."""
    count = 0
    lines = []
    for line in text.splitlines(keepends=True):
        line, n = fix(line)
        count += n
        lines.append(line)
    return "".join(lines), count


def _leading_zero(line: str) -> tuple[str, int]:
    """``.25`` read as ``0.25`` in a signal line (factor, offset, range)."""
    if line.lstrip().startswith("SG_ "):
        return _BARE_FRACTION.subn(r"\g<1>0.", line)
    return line, 0


def _closed_val(line: str) -> tuple[str, int]:
    """A ``VAL_`` line that lacks its closing ``;``, closed."""
    body = line.rstrip()
    if body.lstrip().startswith("VAL_ ") and not body.endswith(";"):
        return body + " ;" + line[len(body):], 1
    return line, 0


#: (what cantools' reason says, the fix of the text, the note of ``n`` fixes), tried in order,
#: each at most once
_RELAXATIONS: tuple[tuple[tuple[str, ...], Callable[[str], tuple[str, int]], str], ...] = (
    (("more than 11 bits",), _flag_extended,
     "{n} message id(s) above 0x7FF without the extended flag read as extended (29-bit) ids"),
    (("unused VAL_",), _drop_unused_val,
     "{n} VAL_ table(s) of signals that do not exist left out"),
    (("Invalid syntax", "CM_"), _drop_bad_comments,
     "{n} comment(s) (CM_) in a form cantools does not parse left out"),
    (("Invalid syntax", "SG_"), lambda t: _per_line(t, _leading_zero),
     "{n} number(s) without a leading zero (.25) in signal lines read as 0.25"),
    (("Invalid syntax", "VAL_"), lambda t: _per_line(t, _closed_val),
     "{n} VAL_ line(s) without their closing ';' closed"),
)


def load_dbc_text(text: str, source: str = "<text>") -> LoadedDbc:
    """:func:`load_dbc` of DBC text; ``source`` names it in messages."""
    notes: list[str] = []
    strict = True
    tried: set[int] = set()
    while True:
        try:
            db = cantools.database.load_string(text, database_format="dbc", strict=strict)
            return LoadedDbc(db, tuple(notes))
        except Exception as exc:  # cantools raises parse errors of several kinds
            reason = _first_line(exc)
            fix = next((k for k, (needles, _, _) in enumerate(_RELAXATIONS)
                        if k not in tried and all(w in reason for w in needles)), None)
            if fix is not None:
                tried.add(fix)
                _, relax, note = _RELAXATIONS[fix]
                text, n = relax(text)
                if n:
                    notes.append(note.format(n=n))
                    continue
            elif strict and ("overlapping" in reason or "does not fit" in reason):
                strict = False
                why = reason.removeprefix("DBC: ").strip('"')
                notes.append(f"loaded without cantools' strict checks (first: {why})")
                continue
            raise DbcLoadError(f"{source}: cannot load DBC: {reason}") from exc


def load_dbc(path: str | Path) -> LoadedDbc:
    """Load a DBC file (cantools; the file's text read as cantools reads it, cp1252) strictly,
    else with the relaxations of the module docstring; :class:`DbcLoadError` when it cannot
    be read at all."""
    p = Path(path)
    try:
        text = p.read_bytes().decode("cp1252", errors="replace")
    except OSError as exc:
        raise DbcLoadError(f"{p}: cannot read DBC: {exc.strerror or exc}") from exc
    return load_dbc_text(text, str(p))


def bit_positions(signal: Any) -> list[int]:
    """Payload bit indices (byte*8 + bit-in-byte, LSB = 0) a cantools signal occupies."""
    if signal.byte_order == "little_endian":
        return [signal.start + i for i in range(signal.length)]
    # Motorola: start is the MSB in DBC sawtooth numbering; walk towards the LSB
    bits: list[int] = []
    pos = signal.start
    for _ in range(signal.length):
        bits.append(pos)
        pos = pos + 15 if pos % 8 == 0 else pos - 1
    return bits


def _bit_conflict(signals: Iterable[Any], size_bits: int | None = None
                  ) -> tuple[Any, Any | None] | None:
    """The first signal (in order) past ``size_bits`` bits, as ``(signal, None)``, or sharing
    bits with an earlier one that can be in the same frame, as ``(earlier, signal)``; None."""
    used: dict[int, Any] = {}
    for sig in signals:
        bits = bit_positions(sig)
        if size_bits is not None and (min(bits) < 0 or max(bits) >= size_bits):
            return sig, None
        for b in bits:
            other = used.get(b)
            if other is not None and not _other_pages(other, sig):
                return other, sig
            used[b] = sig
    return None


def mapped_signals_problem(message: Any, names: Iterable[str]) -> str | None:
    """Why the signals ``names`` of a cantools message cannot all be read from its frames (a
    signal past the message's length, or two that share bits in one frame), or None. What
    cantools' strict load checks for all signals, for the ones a driver reads."""
    by_name = {s.name: s for s in message.signals}
    conflict = _bit_conflict([by_name[n] for n in names], 8 * int(message.length))
    if conflict is None:
        return None
    first, second = conflict
    if second is None:
        return f"signal {first.name} does not fit in the {message.length}-byte message"
    return f"signals {first.name} and {second.name} share bits"


def overlapping(message: Any) -> bool:
    """Whether two signals of a message that can be in one frame share bits."""
    return _bit_conflict(message.signals) is not None


class MessageDecoder:
    """``decode(data)`` of one cantools message as ``message.decode(data, decode_choices,
    scaling=True)``; a message with overlapping signals (not multiplexed), which cantools
    cannot decode at all, is decoded signal by signal (each signal's own bits)."""

    def __init__(self, message: Any, *, decode_choices: bool = True) -> None:
        self.message = message
        self.decode_choices = decode_choices
        #: ``decode(data) -> {signal: value}``: cantools' own where it can decode the message
        self.decode: Callable[[bytes], Mapping[str, Any]] = functools.partial(
            message.decode, decode_choices=decode_choices, scaling=True)
        if overlapping(message) and not message.is_multiplexed():
            from cantools.database.utils import create_encode_decode_formats

            self._alone = [(sig, create_encode_decode_formats([sig], message.length))
                           for sig in message.signals]
            self.decode = self._one_by_one

    def _one_by_one(self, data: bytes) -> dict[str, Any]:
        from cantools.database.utils import decode_data

        out: dict[str, Any] = {}
        for sig, formats in self._alone:
            out.update(decode_data(data, self.message.length, [sig], formats,
                                   self.decode_choices, True, False, True))
        return out


def _other_pages(a: Any, b: Any) -> bool:
    """Whether two multiplexed signals are never in the same frame."""
    if not a.multiplexer_ids or not b.multiplexer_ids:
        return False
    return a.multiplexer_signal == b.multiplexer_signal and not (
        set(a.multiplexer_ids) & set(b.multiplexer_ids))
