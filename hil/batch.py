"""``hil batch``: one task per log over many logs, on Dask, with a summary (docs/batch.md).

A task kind is a function ``task(path, options) -> dict`` registered in :data:`TASKS` with the
columns of its summary table (:func:`register_task`). The function runs on a worker: it gets the
log's absolute path and the options (JSON-able), streams the log (``logs.read_messages`` /
``McapFile.iter_messages``, never the whole file in memory) and returns a JSON-able dict. A dict
with a non-empty ``"problems"`` list marks the log *failed* with those problems as its reason;
an exception marks it failed too: a user error (the typed roots, ``OSError``: the input's
fault, deterministic) is recorded like a result, anything else (a bug, a lost worker) is
reported as ``error`` and not recorded, so a rerun tries it again. No task is retried.

Each log gets ``OUTDIR/<kind>/<stem>-<hash of its path>.json`` (written as it completes), each
batch ``OUTDIR/<kind>_summary.csv``, ``.json`` and ``.md`` (every log, in path order; a kind
with ``rows_key`` has one row per entry of that list of its result, e.g. per method). A kind
that ``writes_outputs`` gets ``options["_outputs"]``: the path prefix (``OUTDIR/<kind>/<stem>-
<hash>``) its own output files start with (not part of the options hash). A result is up to
date when its input's path, size and mtime and the hash of the kind and options are those
recorded: a rerun reuses it (``force`` redoes every log).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import csv
import glob
import hashlib
import io
import json
import logging
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from hil.argtypes import UsageError
from hil.dask_local import FALLBACK, LocalClusterError
from hil.outputs import OutputError, atomic_output, check_output

_log = logging.getLogger(__name__)

#: version of the result file layout (a result of another version is redone)
RESULT_FORMAT = 1
#: marks a directory as a batch output directory (created by the first batch)
MARKER = ".hil-batch"
#: outcome of a log: done, failed (the input's fault: recorded), error (not recorded)
OK, FAILED, ERROR = "ok", "failed", "error"

Task = Callable[[str, dict[str, Any]], dict[str, Any]]
Progress = Callable[[Iterable[Any], int], Iterable[Any]]


class BatchError(UsageError):
    """A batch that cannot start: unknown or unavailable kind, nothing matched, bad OUTDIR."""


@dataclass(frozen=True)
class TaskKind:
    """A registered kind: ``func`` (None while not available: ``unavailable`` says why) and the
    summary's columns as (header, key of the task's dict, or of each row of
    ``result[rows_key]`` when ``rows_key`` is set). ``writes_outputs``: the task gets
    ``options["_outputs"]``, the prefix of its output files."""

    name: str
    func: Task | None
    columns: tuple[tuple[str, str], ...]
    description: str
    unavailable: str = ""
    rows_key: str | None = None
    writes_outputs: bool = False


TASKS: dict[str, TaskKind] = {}


def register_task(name: str, func: Task | None, *, columns: Sequence[tuple[str, str]],
                  description: str, unavailable: str = "", rows_key: str | None = None,
                  writes_outputs: bool = False) -> None:
    """Register (or replace) a task kind. ``func`` must be importable by module and name
    (a module-level function), since Dask sends it to the workers by reference."""
    if func is None and not unavailable:
        raise ValueError(f"task kind {name!r}: no function and no reason")
    TASKS[name] = TaskKind(name, func, tuple(columns), description, unavailable, rows_key,
                           writes_outputs)


def task_kind(name: str) -> TaskKind:
    """The kind ``name``, available, else :class:`BatchError` (one line)."""
    kind = TASKS.get(name)
    if kind is None:
        raise BatchError(f"unknown batch task {name!r} (known: {', '.join(sorted(TASKS))})")
    if kind.func is None:
        raise BatchError(f"hil batch {name}: not available in this build yet "
                         f"({kind.unavailable})")
    return kind


# ---- the info task --------------------------------------------------------------------------
def _iso(ns: int | None) -> str:
    if ns is None:
        return ""
    return datetime.fromtimestamp(ns / 1e9, tz=UTC).isoformat(timespec="milliseconds")


def info_task(path: str, options: dict[str, Any]) -> dict[str, Any]:
    """What ``hil log info`` reports, as a dict: status, per-topic counts and schemas, time
    span, duration, chunks, and the problems (not complete; ``options["require"]``: topics that
    must have messages; no messages at all). Streams the file (about one chunk in memory)."""
    from logs.reader import McapFile

    counts: dict[int, int] = {}
    start = end = None
    with _quiet_reader(), McapFile(path) as f:
        for rec in f.iter_messages():
            cid = rec.channel.id
            counts[cid] = counts.get(cid, 0) + 1
            t = rec.log_time_ns
            start = t if start is None else min(start, t)
            end = t if end is None else max(end, t)
        rep = f.report
        topics: dict[str, dict[str, Any]] = {}
        for cid, ch in sorted(f.channels.items(), key=lambda kv: kv[1].topic):
            entry = topics.setdefault(ch.topic, {"count": 0, "schema": "", "encoding": ""})
            entry["count"] += counts.get(cid, 0)
            entry["schema"] = ch.schema.name if ch.schema else ""
            entry["encoding"] = ch.message_encoding
    problems: list[str] = []
    if rep.status != "complete":
        text = rep.describe(hint=False)
        problems.append(text.split(": ", 1)[1] if text.startswith(f"{rep.path}: ") else text)
    if not rep.messages:
        problems.append("no messages")
    required = list(options.get("require") or ())
    missing = [t for t in required if not topics.get(t, {}).get("count")]
    if missing:
        have = ", ".join(t for t, e in topics.items() if e["count"]) or "none"
        problems.append(f"no messages on {', '.join(missing)} (topics with messages: {have})")
    return {
        "status": rep.status,
        "size_bytes": rep.size_bytes,
        "messages": rep.messages,
        "chunks": rep.chunks,
        "compression": sorted(rep.compression),
        "library": rep.library,
        "profile": rep.profile,
        "start_ns": start,
        "end_ns": end,
        "start": _iso(start),
        "end": _iso(end),
        "duration_s": None if start is None or end is None else (end - start) / 1e9,
        "topic_count": sum(1 for e in topics.values() if e["count"]),
        "topics": topics,
        "dropped": [{"offset": d.offset, "length": d.length, "reason": d.reason}
                    for d in rep.dropped],
        "inconsistent": [{"offset": c.offset, "reason": c.reason} for c in rep.inconsistent],
        "index_problems": list(rep.index_problems),
        "problems": problems,
    }


@contextlib.contextmanager
def _quiet_reader() -> Iterator[None]:
    """The batch reports a truncated file itself: the reader's warning stays out of stderr
    (unless -v)."""
    rlog = logging.getLogger("logs.reader")
    before = rlog.level
    if not rlog.isEnabledFor(logging.INFO):
        rlog.setLevel(logging.ERROR)
    try:
        yield
    finally:
        rlog.setLevel(before)


INFO_COLUMNS = (("status", "status"), ("messages", "messages"), ("topics", "topic_count"),
                ("start (UTC)", "start"), ("duration_s", "duration_s"),
                ("size_bytes", "size_bytes"), ("chunks", "chunks"))
register_task("info", info_task, columns=INFO_COLUMNS,
              description="what `hil log info` reports: status, per-topic counts, time span, "
              "problems")


# ---- the SLAM tasks: replay and score ------------------------------------------------------
#: what a log without truth lacks for ``score``
NO_TRUTH = "no /groundtruth/pose messages: no true trajectory to score against"
NO_TRUE_IDS = "no true ids in /perception/landmarks: association cannot be scored"


def _slam_task(path: str, options: dict[str, Any], *, keep: bool) -> dict[str, Any]:
    """Every method of ``options["da"]`` (default lsda) over one log through
    :func:`hil.commands.replay.replay`; ``keep``: the SLAM outputs are kept as
    ``<options["_outputs"]>.<method>.mcap``, else written to a temporary directory."""
    from hil.slam_eval import parse_methods, replay_options

    log = Path(path)
    methods = parse_methods(options.get("da") or ["lsda"])
    common = replay_options(options)
    with _quiet_reader():  # a truncated log is reported in the summary, not warned about
        return _slam_runs(log, methods, common, options, keep=keep)


def _slam_runs(log: Path, methods: list[str], common: dict[str, Any], options: dict[str, Any],
               *, keep: bool) -> dict[str, Any]:
    import tempfile

    from hil.slam_eval import run_method

    path = str(log)
    status = info_task(path, {})  # the log's completeness (no decoding: ~2 % of a replay)
    problems = [f"{p} (the scores are of the messages before it)" for p in status["problems"]
                if status["status"] != "complete"]
    rows: list[dict[str, Any]] = []
    runs: dict[str, Any] = {}
    outputs: dict[str, str] = {}
    with tempfile.TemporaryDirectory(prefix="hil-batch-") as tmp:
        for m in methods:
            if keep:
                out = Path(f"{options['_outputs']}.{m}.mcap")
                outputs[m] = out.name
            else:
                out = Path(tmp) / f"{m}.mcap"
            with atomic_output(out, force=True) as staged:
                run = run_method(log, staged, m, common)
            rows.append(run.row)
            runs[m] = run.results
    first = runs[methods[0]]
    if not keep:
        if not first["stream"]["truth"]:
            problems.append(NO_TRUTH)
        if first["score"]["association"] is None:
            problems.append(NO_TRUE_IDS)
    return {"log": log.name, "methods": methods, "rows": rows, "runs": runs,
            "outputs": outputs, "stream": first["stream"], "status": status["status"],
            "problems": problems}


def replay_task(path: str, options: dict[str, Any]) -> dict[str, Any]:
    """``hil batch replay``: each method's SLAM output kept beside the result, and its scores
    (those the log's truth allows)."""
    return _slam_task(path, options, keep=True)


def score_task(path: str, options: dict[str, Any]) -> dict[str, Any]:
    """``hil batch score``: each method's scores; a log without a true trajectory or true ids
    fails (there is nothing to score against)."""
    return _slam_task(path, options, keep=False)


def _slam_columns() -> tuple[tuple[str, str], ...]:
    from hil.slam_eval import ROW_COLUMNS

    return ROW_COLUMNS


register_task("replay", replay_task, columns=_slam_columns(), rows_key="rows",
              writes_outputs=True, description="replay each log through SLAM (hil replay) "
              "with each --da method; its output MCAPs and scores per method")
register_task("score", score_task, columns=_slam_columns(), rows_key="rows",
              description="score each log's SLAM run against its truth, per --da method "
              "(association precision/recall, false pairings, duplicates, ATE, NEES, NIS)")


# ---- finding logs and their results ------------------------------------------------------
def find_logs(patterns: Sequence[str], *, exclude: Path | None = None) -> list[Path]:
    """Every file a pattern names: a glob (``**`` recursive), a directory (its ``*.mcap``) or a
    file. Resolved, deduplicated, in path order; files under ``exclude`` are left out. A
    pattern that names nothing is a :class:`BatchError`."""
    found: dict[Path, None] = {}
    ex = exclude.resolve() if exclude is not None else None
    for pattern in patterns:
        p = Path(pattern)
        if glob.has_magic(pattern):
            names = [Path(n) for n in sorted(glob.glob(pattern, recursive=True))]
        elif p.is_dir():
            names = sorted(p.glob("*.mcap"))
        elif p.exists() or p.is_symlink():
            names = [p]
        else:
            raise BatchError(f"{pattern}: no such file or directory")
        files = [n.resolve() for n in names if n.is_file()]
        files = [f for f in files if ex is None or not f.is_relative_to(ex)]
        if not files:
            raise BatchError(f"{pattern!r} matches no log file")
        for f in files:
            found.setdefault(f, None)
    return sorted(found)


def options_hash(kind: str, options: dict[str, Any]) -> str:
    text = json.dumps({"kind": kind, "options": options, "format": RESULT_FORMAT},
                      sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def result_path(out_dir: Path, kind: str, log: Path) -> Path:
    digest = hashlib.sha256(str(log).encode()).hexdigest()[:8]
    return out_dir / kind / f"{log.stem}-{digest}.json"


def input_key(log: Path) -> dict[str, Any]:
    st = log.stat()
    return {"path": str(log), "size_bytes": st.st_size, "mtime_ns": st.st_mtime_ns}


def _load_result(path: Path) -> dict[str, Any] | None:
    """A result file this module wrote (any version), None when there is none; OutputError
    when the file there is something else."""
    if not (path.exists() or path.is_symlink()):
        return None
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        doc = None
    if not (isinstance(doc, dict) and "hil_batch" in doc):
        raise OutputError(f"{path}: exists and is not a hil batch result (use --force to "
                          "replace it)")
    return doc


def up_to_date(doc: dict[str, Any] | None, kind: str, key: dict[str, Any], ohash: str) -> bool:
    return (doc is not None and doc.get("hil_batch") == RESULT_FORMAT and doc.get("kind") == kind
            and doc.get("input") == key and doc.get("options_hash") == ohash
            and doc.get("outcome") in (OK, FAILED))


# ---- running -------------------------------------------------------------------------------
@dataclass
class LogOutcome:
    """One log of a batch: its outcome, reason (one line, "" when ok), the task's dict (None
    when it raised), whether it ran in this batch, and its result file (None: not recorded)."""

    log: Path
    outcome: str
    reason: str
    result: dict[str, Any] | None
    ran: bool
    result_file: Path | None


@dataclass
class BatchReport:
    kind: str
    out_dir: Path
    logs: list[LogOutcome]
    summary_csv: Path
    summary_md: Path
    wall_time_s: float
    workers: str
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def ran(self) -> int:
        return sum(1 for o in self.logs if o.ran)

    @property
    def reused(self) -> int:
        return sum(1 for o in self.logs if not o.ran)

    @property
    def failed(self) -> int:
        return sum(1 for o in self.logs if o.outcome != OK)


def one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    message = text[0].strip() if text else ""
    return message or type(exc).__name__


def _is_user_error(exc: BaseException) -> bool:
    from hil.cli import is_user_error

    return is_user_error(exc)


def _infrastructure(exc: BaseException) -> bool:
    """A failure of the cluster, not of the task: a lost worker, a cancelled future."""
    names = {f"{c.__module__}.{c.__qualname__}" for c in type(exc).__mro__}
    return bool(names & {"distributed.scheduler.KilledWorker", "asyncio.exceptions."
                         "CancelledError", "concurrent.futures._base.CancelledError",
                         "distributed.comm.core.CommClosedError"})


def classify(log: Path, result: dict[str, Any] | None, exc: BaseException | None
             ) -> tuple[str, str, bool]:
    """(outcome, reason, record it?) of a finished task."""
    if exc is not None:
        if _infrastructure(exc):
            return ERROR, f"lost: {type(exc).__name__}: {one_line(exc)} (not recorded: a rerun "\
                "tries again)", False
        if _is_user_error(exc):
            reason = one_line(exc)
            for prefix in (f"{log}: ", f"{log.name}: "):
                reason = reason.removeprefix(prefix)
            return FAILED, reason, True
        return ERROR, f"internal error: {type(exc).__name__}: {one_line(exc)} (not recorded)", \
            False
    assert result is not None
    problems = result.get("problems") or []
    if problems:
        return FAILED, "; ".join(str(p) for p in problems), True
    return OK, "", True


def tqdm_progress(items: Iterable[Any], total: int, desc: str = "hil batch") -> Iterable[Any]:
    from tqdm import tqdm

    return tqdm(items, total=total, file=sys.stderr, unit="log", desc=desc)


def _finite(obj: Any) -> Any:
    """NaN and infinities -> None (JSON has no such numbers)."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {str(k): _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


@contextlib.contextmanager
def _dask_client(workers: int, scheduler: str | None, connect_timeout_s: float
                 ) -> Iterator[Any]:
    import dask
    from distributed import Client

    from hil.dask_local import local_cluster

    dlog = logging.getLogger("distributed")
    if logging.getLogger().getEffectiveLevel() > logging.INFO:
        dlog.setLevel(logging.WARNING)  # the scheduler's INFO chatter only with -v
    with dask.config.set({"distributed.comm.timeouts.connect": f"{connect_timeout_s}s"}):
        if scheduler:
            client = Client(scheduler)
            cluster = None
        else:
            # a task's exception is reported per log: the workers' "Compute Failed" logging
            # (level ERROR) only with -v
            quiet = logging.ERROR if dlog.isEnabledFor(logging.INFO) else logging.CRITICAL
            cluster = local_cluster(workers, silence_logs=quiet)
            client = Client(cluster)
        try:
            yield client
        finally:
            level = dlog.level
            if not dlog.isEnabledFor(logging.INFO):  # a loaded machine makes shutdown noisy
                dlog.setLevel(logging.CRITICAL)  # (closed heartbeats): the results are in
            try:
                client.close()
                if cluster is not None:
                    cluster.close()
            finally:
                dlog.setLevel(level)


OptionsFor = Callable[[Path], dict[str, Any]]


def _run_local(func: Task, todo: list[Path], options: OptionsFor, progress: Progress
               ) -> Iterator[tuple[Path, dict[str, Any] | None, BaseException | None]]:
    def one(log: Path) -> tuple[Path, dict[str, Any] | None, BaseException | None]:
        try:
            return log, func(str(log), options(log)), None
        except Exception as exc:  # reported per log; the batch goes on
            return log, None, exc

    yield from progress((one(log) for log in todo), len(todo))


def _run_dask(client: Any, func: Task, todo: list[Path], options: OptionsFor,
              progress: Progress
              ) -> Iterator[tuple[Path, dict[str, Any] | None, BaseException | None]]:
    from distributed import as_completed

    futures = {client.submit(func, str(log), options(log), pure=False, retries=0): log
               for log in todo}
    try:
        for fut in progress(as_completed(futures), len(futures)):
            log = futures[fut]
            try:
                exc = fut.exception()
            except (asyncio.CancelledError, concurrent.futures.CancelledError) as cancelled:
                exc = cancelled
            if exc is not None:
                yield log, None, exc
            else:
                yield log, fut.result(), None
    finally:
        for fut in futures:
            fut.cancel()


def run_batch(
    kind_name: str,
    patterns: Sequence[str],
    out_dir: str | os.PathLike[str],
    *,
    options: dict[str, Any] | None = None,
    workers: int = 2,
    scheduler: str | None = None,
    connect_timeout_s: float = 5.0,
    force: bool = False,
    progress: Progress | None = None,
) -> BatchReport:
    """Run ``kind_name`` on every log ``patterns`` name; write the results and the summary into
    ``out_dir``. ``workers=0`` runs in this process (no Dask); ``scheduler`` uses an existing
    cluster. Everything is checked before the first task."""
    kind = task_kind(kind_name)
    assert kind.func is not None
    opts = dict(options or {})
    out = Path(out_dir)
    _check_out_dir(out, force=force)
    logs = find_logs(patterns, exclude=out)
    ohash = options_hash(kind.name, opts)
    outcomes: dict[Path, LogOutcome] = {}
    todo: list[Path] = []
    keys: dict[Path, dict[str, Any]] = {}
    for log in logs:
        rpath = result_path(out, kind.name, log)
        doc = _load_result(rpath) if not force else None
        try:
            keys[log] = input_key(log)
        except OSError as exc:
            outcomes[log] = LogOutcome(log, FAILED, one_line(exc), None, False, None)
            continue
        if up_to_date(doc, kind.name, keys[log], ohash):
            assert doc is not None
            outcomes[log] = LogOutcome(log, doc["outcome"], doc.get("reason") or "",
                                       doc.get("result"), False, rpath)
        else:
            todo.append(log)
    _mark_out_dir(out)
    desc = f"hil batch {kind.name}"
    prog: Progress = progress or (lambda items, total: tqdm_progress(items, total, desc))
    where = "nothing to run" if not todo else "in this process" if not scheduler and \
        workers == 0 else (f"scheduler {scheduler}" if scheduler else
                           f"{workers} local worker process(es)")

    def options_for(log: Path) -> dict[str, Any]:
        if not kind.writes_outputs:
            return opts
        return dict(opts, _outputs=str(result_path(out, kind.name, log).with_suffix("")))

    t0 = time.perf_counter()
    with contextlib.ExitStack() as stack:
        done: Iterator[tuple[Path, dict[str, Any] | None, BaseException | None]]
        if not todo:
            done = iter(())
        elif scheduler or workers > 0:
            try:
                client = stack.enter_context(_dask_client(workers, scheduler,
                                                          connect_timeout_s))
            except LocalClusterError as exc:  # no worker processes here: one process
                _log.warning("%s; %s", exc, FALLBACK)
                where = "in this process (the local workers did not start)"
                done = _run_local(kind.func, todo, options_for, prog)
            else:
                done = _run_dask(client, kind.func, todo, options_for, prog)
        else:
            done = _run_local(kind.func, todo, options_for, prog)
        for done_log, result, error in done:
            outcome, reason, record = classify(done_log, result, error)
            written = result_path(out, kind.name, done_log) if record else None
            if written is not None:
                try:
                    text = json.dumps(_finite({
                        "hil_batch": RESULT_FORMAT, "kind": kind.name, "log": str(done_log),
                        "input": keys[done_log], "options": opts, "options_hash": ohash,
                        "outcome": outcome, "reason": reason or None, "result": result}),
                        indent=2, sort_keys=True, allow_nan=False) + "\n"
                except (TypeError, ValueError) as exc:  # a task that broke its contract
                    outcome, written, result = ERROR, None, None
                    reason = f"internal error: the task's result is not JSON ({exc})"
                else:
                    _write_text(written, text)
            outcomes[done_log] = LogOutcome(done_log, outcome, reason, result, True, written)
    wall = time.perf_counter() - t0
    rows = [outcomes[log] for log in logs]
    csv_path, md_path = out / f"{kind.name}_summary.csv", out / f"{kind.name}_summary.md"
    report = BatchReport(kind.name, out, rows, csv_path, md_path, wall, where)
    report.counts = {k: sum(1 for o in rows if o.outcome == k) for k in (OK, FAILED, ERROR)}
    _write_text(csv_path, summary_csv(kind, rows))
    _write_text(out / f"{kind.name}_summary.json", summary_json(kind, rows))
    _write_text(md_path, summary_markdown(kind, report))
    return report


def _check_out_dir(out: Path, *, force: bool) -> None:
    """OUTDIR is new, empty, or a batch's own (it has the marker); else refused unless
    ``force``. Nothing is created here."""
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out}: exists and is not a directory (an output directory is "
                          "needed)")
    if out.is_dir() and not (out / MARKER).exists() and any(out.iterdir()) and not force:
        raise OutputError(f"{out}: holds files not written by hil batch (use --force to write "
                          "into it anyway)")
    if not out.exists():
        check_output(out, force=False)  # its parent must be a writable directory


def _mark_out_dir(out: Path) -> None:
    marker = out / MARKER
    if not marker.exists():
        with atomic_output(marker, force=True) as tmp:
            tmp.write_text(json.dumps({"hil_batch": RESULT_FORMAT}) + "\n", encoding="utf-8")


def _write_text(path: Path, text: str) -> None:
    with atomic_output(path, force=True) as tmp:
        tmp.write_text(text, encoding="utf-8")


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, (list, tuple)):
        return " ".join(map(str, value))
    return str(value)


def _entries(kind: TaskKind, o: LogOutcome) -> list[dict[str, Any]]:
    """The summary rows of one log: its result, or each of ``result[rows_key]`` (one empty
    row when there are none, e.g. a log that failed)."""
    res = o.result or {}
    if kind.rows_key is None:
        return [res]
    return list(res.get(kind.rows_key) or ()) or [{}]


def _table(kind: TaskKind, rows: list[LogOutcome]) -> tuple[list[str], list[list[str]]]:
    headers = ["log", "outcome", "reason", *(h for h, _ in kind.columns)]
    body = []
    for o in rows:
        for res in _entries(kind, o):
            body.append([str(o.log), o.outcome, o.reason,
                         *(_cell(res.get(key)) for _, key in kind.columns)])
    return headers, body


def summary_json(kind: TaskKind, rows: list[LogOutcome]) -> str:
    """The summary table as JSON: a list of objects with ``log``, ``outcome``, ``reason`` and
    the columns' keys (numbers as numbers; NaN as null)."""
    body = []
    for o in rows:
        for res in _entries(kind, o):
            entry: dict[str, Any] = {"log": str(o.log), "outcome": o.outcome,
                                     "reason": o.reason or None}
            entry.update({key: res.get(key) for _, key in kind.columns})
            body.append(entry)
    return json.dumps(_finite({"hil_batch": RESULT_FORMAT, "kind": kind.name,
                               "columns": [{"header": h, "key": k} for h, k in kind.columns],
                               "rows": body}), indent=2, allow_nan=False) + "\n"


def summary_csv(kind: TaskKind, rows: list[LogOutcome]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    headers, body = _table(kind, rows)
    w.writerow(headers)
    w.writerows(body)
    return buf.getvalue()


def _md(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def summary_markdown(kind: TaskKind, report: BatchReport) -> str:
    headers, body = _table(kind, report.logs)
    c = report.counts
    lines = [f"# hil batch {kind.name}", "",
             f"{len(report.logs)} logs: {c.get(OK, 0)} ok, {c.get(FAILED, 0)} failed, "
             f"{c.get(ERROR, 0)} error; {report.ran} run in this batch, {report.reused} "
             "reused (up to date).", "",
             "| " + " | ".join(headers) + " |",
             "|" + "|".join("---" for _ in headers) + "|"]
    lines += ["| " + " | ".join(_md(v) for v in row) + " |" for row in body]
    return "\n".join(lines) + "\n"
