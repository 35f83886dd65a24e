"""The one rule for files a ``hil`` command writes (every command uses this module).

1. **Checked before any work** (:func:`check_output`): an output that exists is refused unless
   the command was given ``--force``; an output that *is* one of the command's inputs is
   refused even with ``--force``. "Is" means the same file (:func:`same_file`: device and
   inode, as ``os.path.samefile``), so a hard link or a symlink to the input counts, not only
   the same path. A directory where a file is expected, a parent that is a file, or a parent
   that is not writable is refused too. Every refusal is an :class:`OutputError`: one line at
   the CLI, exit 2.
2. **Written under a temporary name, renamed on success** (:func:`atomic_output`,
   :class:`StagedFiles`): the data goes to ``.NAME.<owner>-<random>.tmp<suffix>`` in the output's
   own directory (same file system, so the rename is atomic; the format suffix is kept for
   writers that choose the format by suffix, such as python-can's). When the command succeeds
   the file is renamed to NAME; when it fails, is interrupted or is stopped by a signal, the
   temporary file is removed. So NAME is either absent, the old file, or the complete new one:
   never half written. Without ``--force`` the rename never replaces a file that appeared
   while the command ran (hard link + unlink, not ``os.replace``). ``<owner>`` names the
   process (:mod:`hil_base.owner`): a SIGKILL leaves the temporary file, and the next command
   writing NAME removes it once that process is gone (never one of a running process, nor
   one made on another host or in another pid namespace).
3. **Live recordings** (``hil record``) are the one variation: a recording must survive a
   SIGKILL or a power cut, so its temporary name is visible, ``NAME.part``
   (:func:`part_path`), written with the recorder's periodic fsync. A clean end (duration
   reached, Ctrl-C, SIGTERM, SIGHUP) closes the file and renames it to NAME; a killed recording
   leaves ``NAME.part``, which ``hil log recover NAME.part -o NAME`` turns into a complete
   file. A leftover ``NAME.part`` counts as an existing output.

Later commands that write files (replay, export, import, batch) use the same functions and
``add_force_argument``, so the rule and the ``--help`` text stay the same everywhere.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import re
import secrets
import shutil
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from types import TracebackType

from hil_base.owner import owner_tag, tag_owner_gone

FORCE_HELP = "replace existing output files (an output is never allowed to be an input)"
_STAGING = re.compile(r"^\.hil-staging\.([0-9a-f]{8})-(\d+)-(\d+)-[0-9a-f]{8}$")
log = logging.getLogger(__name__)


class OutputError(ValueError):
    """An output file cannot or must not be written (exists, is an input, bad place)."""


def add_force_argument(parser: argparse.ArgumentParser, help: str = FORCE_HELP) -> None:
    """The ``--force`` flag every writing command has, with the same help text."""
    parser.add_argument("--force", action="store_true", help=help)


def same_file(a: str | os.PathLike[str], b: str | os.PathLike[str]) -> bool:
    """True when ``a`` and ``b`` name the same existing file (hard links and symlinks too)."""
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist (or cannot be stat'ed): not the same file
        return False


def part_path(path: str | os.PathLike[str]) -> Path:
    """``run.mcap`` -> ``run.mcap.part``: where a live recording is written until it ends."""
    p = Path(path)
    return p.with_name(p.name + ".part")


def _format_suffix(path: Path) -> str:
    suffixes = [s for s in path.suffixes if s]
    if len(suffixes) >= 2 and suffixes[-1].lower() == ".gz":
        return "".join(suffixes[-2:])
    return path.suffix


def temp_path(path: str | os.PathLike[str]) -> Path:
    """A fresh hidden name next to ``path`` that keeps its format suffix:
    ``.NAME.<owner>-<random>.tmp<suffix>`` (``<owner>``: :func:`hil_base.owner.owner_tag`).
    The temporary files of ``path`` that a killed process left are removed first
    (:func:`remove_stale_temps`)."""
    p = Path(path)
    remove_stale_temps(p)
    return p.with_name(f".{p.name}.{owner_tag()}-{secrets.token_hex(4)}.tmp{_format_suffix(p)}")


def _stale(directory: Path, pattern: re.Pattern[str]) -> list[Path]:
    """The entries of ``directory`` whose name matches ``pattern`` (groups: an owner tag's
    host, pid and start) and whose owner process is gone."""
    try:
        entries = list(directory.iterdir())
    except OSError:  # not there yet, not readable: nothing to clean
        return []
    out = []
    for entry in entries:
        m = pattern.match(entry.name)
        if m is not None and tag_owner_gone(*m.groups()):
            out.append(entry)
    return out


def remove_stale_temps(path: str | os.PathLike[str]) -> int:
    """Remove the temporary files of ``path`` (:func:`temp_path` names) whose process was
    killed before it could remove them (a SIGKILL, a power cut); how many. Those of a process
    still running, or made on another host or in another pid namespace, are kept."""
    p = Path(path)
    pattern = re.compile(rf"^\.{re.escape(p.name)}\.([0-9a-f]{{8}})-(\d+)-(\d+)-[0-9a-f]{{8}}"
                         rf"\.tmp{re.escape(_format_suffix(p))}$")
    removed = 0
    for entry in _stale(p.parent, pattern):
        with contextlib.suppress(OSError):
            entry.unlink()
            removed += 1
    if removed:
        log.info("%s: removed %d temporary file(s) of killed runs", p, removed)
    return removed


def _existing_ancestor(path: Path) -> Path:
    p = path.absolute().parent
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_output(
    path: str | os.PathLike[str],
    *,
    force: bool,
    inputs: Iterable[str | os.PathLike[str]] = (),
    what: str = "output",
) -> Path:
    """Refuse ``path`` as an output by the rule above; returns it as a :class:`Path`."""
    p = Path(path)
    for src in inputs:
        if same_file(src, p):
            same = "" if Path(src) == p else f" ({src})"
            raise OutputError(f"{p}: {what} is the input file{same}; refusing to overwrite it")
    if p.is_dir():
        raise OutputError(f"{p}: {what} is a directory (expected a file name)")
    if (p.exists() or p.is_symlink()) and not force:
        raise OutputError(f"{p}: exists (use --force to replace it)")
    anc = _existing_ancestor(p)
    if not anc.is_dir():
        raise OutputError(f"{p}: {anc} is not a directory")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise OutputError(f"{p}: cannot write in {anc} (permission denied)")
    return p



def check_live_output(
    out: Path, *, force: bool, inputs: Sequence[str | os.PathLike[str]] = ()
) -> Path:
    """The checks of a live recording's output (``hil record``, ``hil run``): ``out`` must be a
    ``.mcap`` file and, with its ``.part`` (where it is written until the run ends), pass
    :func:`check_output`; a ``.part`` left by a killed run is refused with the command that
    completes it. Returns the ``.part`` path."""
    from hil.config import ConfigFileError

    if out.suffix.lower() != ".mcap":
        raise ConfigFileError(f"{out}: output must be a .mcap file")
    part = part_path(out)
    check_output(out, force=force, inputs=inputs)
    if (part.exists() or part.is_symlink()) and not force:
        raise OutputError(f"{part}: exists, from a run that was killed? "
                          f"'hil log recover {part} -o {out}' completes it; --force replaces it")
    check_output(part, force=force, inputs=inputs)
    return part

def check_output_dir(
    path: str | os.PathLike[str],
    names: Iterable[str],
    *,
    force: bool,
    inputs: Iterable[str | os.PathLike[str]] = (),
) -> Path:
    """An output directory (created if missing) and the files the command writes into it."""
    d = Path(path)
    if d.exists() and not d.is_dir():
        raise OutputError(f"{d}: exists and is not a directory (an output directory is needed)")
    srcs = list(inputs)
    for name in names:
        check_output(d / name, force=force, inputs=srcs)
    if not d.exists():
        check_output(d, force=False)  # its parent must be a writable directory
    return d


def _make_dirs(path: Path) -> list[Path]:
    """``mkdir -p`` that returns the directories it created (innermost last)."""
    missing: list[Path] = []
    p = path
    while not p.exists():
        missing.append(p)
        p = p.parent
    for d in reversed(missing):
        d.mkdir(exist_ok=True)
    return list(reversed(missing))


def _remove_empty(dirs: Sequence[Path]) -> None:
    for d in reversed(dirs):
        with contextlib.suppress(OSError):
            d.rmdir()


def commit(tmp: str | os.PathLike[str], path: str | os.PathLike[str], *, force: bool) -> None:
    """Rename the finished ``tmp`` to ``path``; without ``force`` never replace a file."""
    t, p = Path(tmp), Path(path)
    if force:
        os.replace(t, p)
        return
    try:
        os.link(t, p)  # fails if p appeared meanwhile: nothing is replaced
    except FileExistsError:
        raise OutputError(f"{p}: appeared while the command ran (use --force to replace it); "
                          "nothing written") from None
    except OSError:  # no hard links on this file system: check, then rename
        if p.exists() or p.is_symlink():
            raise OutputError(f"{p}: appeared while the command ran (use --force to replace "
                              "it); nothing written") from None
        os.replace(t, p)
        return
    t.unlink()


@contextlib.contextmanager
def atomic_output(
    path: str | os.PathLike[str],
    *,
    force: bool,
    inputs: Iterable[str | os.PathLike[str]] = (),
    tmp: str | os.PathLike[str] | None = None,
) -> Iterator[Path]:
    """Yield the temporary path to write; on success it becomes ``path``, else it is removed.

    ``tmp`` chooses the temporary name (``hil record`` passes :func:`part_path`); the default
    is :func:`temp_path`. The yielded file does not exist yet: the writer creates it.
    """
    p = check_output(path, force=force, inputs=inputs)
    t = Path(tmp) if tmp is not None else temp_path(p)
    created = _make_dirs(p.parent)
    try:
        yield t
        commit(t, p, force=force)
    except BaseException:
        with contextlib.suppress(OSError):
            t.unlink()
        _remove_empty(created)
        raise


class StagedFiles:
    """Several outputs written under temporary names and committed together at the end.

    ``with StagedFiles(force=...) as staged: tmp = staged.add(final)``: :meth:`add` checks
    ``final`` by the rule and returns the temporary name to write; on a clean exit every file
    is renamed to its final name (in the order added); on an exception all are removed.
    """

    def __init__(self, *, force: bool, inputs: Iterable[str | os.PathLike[str]] = ()) -> None:
        self.force = force
        self.inputs = list(inputs)
        self._files: list[tuple[Path, Path]] = []
        self._created: list[Path] = []

    def add(self, path: str | os.PathLike[str]) -> Path:
        p = check_output(path, force=self.force, inputs=self.inputs)
        self._created += _make_dirs(p.parent)
        t = temp_path(p)
        self._files.append((t, p))
        return t

    def commit(self) -> list[Path]:
        done = []
        while self._files:
            t, p = self._files[0]
            commit(t, p, force=self.force)
            self._files.pop(0)
            done.append(p)
        return done

    def discard(self) -> None:
        for t, _ in self._files:
            with contextlib.suppress(OSError):
                t.unlink()
        self._files.clear()
        _remove_empty(self._created)

    def __enter__(self) -> StagedFiles:
        return self

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        if et is None:
            try:
                self.commit()
            except BaseException:
                self.discard()
                raise
        else:
            self.discard()


@contextlib.contextmanager
def staged_directory(
    out_dir: str | os.PathLike[str], *, force: bool,
    inputs: Iterable[str | os.PathLike[str]] = (),
) -> Iterator[Path]:
    """For writers that fill a directory: yield an empty hidden directory inside ``out_dir``;
    on success move each file it holds to ``out_dir`` by the rule (existing ones only with
    ``force``), then remove it; on failure remove it and everything in it."""
    d = Path(out_dir)
    if d.exists() and not d.is_dir():
        raise OutputError(f"{d}: exists and is not a directory (an output directory is needed)")
    srcs = list(inputs)
    created = _make_dirs(d)
    for entry in _stale(d, _STAGING):  # of killed runs
        shutil.rmtree(entry, ignore_errors=True)
    stage = d / f".hil-staging.{owner_tag()}-{secrets.token_hex(4)}"
    try:
        stage.mkdir()
        yield stage
        files = sorted(stage.iterdir())
        for f in files:
            check_output(d / f.name, force=force, inputs=srcs)
        for f in files:
            commit(f, d / f.name, force=force)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        _remove_empty(created)
        raise
    shutil.rmtree(stage, ignore_errors=True)
