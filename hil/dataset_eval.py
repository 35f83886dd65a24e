"""``hil eval dataset mrclam``: import robots of an MRCLAM dataset, replay each with every
method (one task per robot and method, on Dask or in this process), score, and write the
report (docs/datasets.md).

Outputs, all in one directory: ``robot<N>.mcap`` (the import), ``robot<N>_<method>.mcap``
(each SLAM run, as ``hil replay`` writes it), ``scores.csv`` and ``results.json`` (the scoring
table and every run's results: no timings, the same input gives the same files),
``report.md`` (the table, the confusions, the import's noise model and skipped lines, the
measured times), ``paths_robot<N>.png``, ``nees_robot<N>.png`` and ``nis_robot<N>.png``.
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil.slam_eval import (
    METHOD_VARIANTS,
    ROW_COLUMNS,
    MethodRun,
    clusters,
    fmt,
    parse_methods,
    run_method,
    table_markdown,
)

#: the table's columns: the robot, then the scoring row's
TABLE_COLUMNS: tuple[tuple[str, str], ...] = (("robot", "robot"), *ROW_COLUMNS)
REPORT_FILES = ("report.md", "results.json", "scores.csv")


@dataclass(frozen=True)
class DatasetEvalConfig:
    directory: Path
    robots: tuple[int, ...]
    methods: tuple[str, ...]
    duration_s: float | None = None
    skip_bad_lines: bool = True
    replay_options: dict[str, Any] = field(default_factory=dict)
    workers: int = 2
    scheduler: str | None = None
    connect_timeout_s: float = 5.0


def output_names(robots: Iterable[int], methods: Iterable[str]) -> list[str]:
    """Every file the evaluation writes into its directory."""
    names = list(REPORT_FILES)
    ms = list(methods)
    for r in robots:
        names += [f"robot{r}.mcap", *(f"robot{r}_{m}.mcap" for m in ms),
                  f"paths_robot{r}.png", f"nees_robot{r}.png", f"nis_robot{r}.png"]
    return names


def parse_robots(spec: str, available: Sequence[int]) -> tuple[int, ...]:
    """``"1,2"`` (or ``"all"``/``""``: every robot there) -> robot numbers, each there, once."""
    from hil.argtypes import UsageError

    if spec.strip() in ("", "all"):
        return tuple(available)
    out: list[int] = []
    for tok in (t.strip() for t in spec.split(",")):
        if not tok.isdigit():
            raise UsageError(f"--robots {spec!r}: {tok!r} is not a robot number")
        r = int(tok)
        if r not in available:
            raise UsageError(f"--robots: no robot {r} in the dataset (robots there: "
                             f"{', '.join(map(str, available))})")
        if r in out:
            raise UsageError(f"--robots: robot {r} listed twice")
        out.append(r)
    return tuple(out)


def eval_task(log: str, out_mcap: str, method: str, common: dict[str, Any]) -> MethodRun:
    """One (robot, method) replay: a module-level function, for Dask."""
    return run_method(Path(log), Path(out_mcap), method, common)


@dataclass
class DatasetEvalResult:
    config: DatasetEvalConfig
    imports: dict[int, Any]  # robot -> mrclam.ImportReport
    runs: dict[tuple[int, str], MethodRun]
    rows: list[dict[str, Any]]
    wall_time_s: float
    where: str


def run_dataset_eval(cfg: DatasetEvalConfig, stage: Path,
                     progress: Callable[[Iterable[Any], int], Iterable[Any]] | None = None
                     ) -> DatasetEvalResult:
    """Import, replay and score into ``stage`` (a directory the caller commits)."""
    from hil.batch import _dask_client
    from hil_mocks.datasets import mrclam

    t0 = time.perf_counter()
    imports = {}
    for r in cfg.robots:
        imports[r] = mrclam.import_mrclam(cfg.directory, r, stage / f"robot{r}.mcap",
                                          skip_bad_lines=cfg.skip_bad_lines,
                                          duration_s=cfg.duration_s)
    jobs = [(r, m) for r in cfg.robots for m in cfg.methods]
    prog = progress or (lambda items, total: items)

    def args(job: tuple[int, str]) -> tuple[str, str, str, dict[str, Any]]:
        r, m = job
        return (str(stage / f"robot{r}.mcap"), str(stage / f"robot{r}_{m}.mcap"), m,
                dict(cfg.replay_options))

    runs: dict[tuple[int, str], MethodRun] = {}
    if cfg.workers == 0 and not cfg.scheduler:
        where = "in this process"
        for job in prog((j for j in jobs), len(jobs)):
            runs[job] = eval_task(*args(job))
    else:
        from distributed import as_completed

        where = (f"scheduler {cfg.scheduler}" if cfg.scheduler
                 else f"{cfg.workers} local worker process(es)")
        with _dask_client(cfg.workers, cfg.scheduler, cfg.connect_timeout_s) as client:
            futures = {client.submit(eval_task, *args(j), pure=False, retries=0): j
                       for j in jobs}
            try:
                for fut in prog(as_completed(futures), len(futures)):
                    runs[futures[fut]] = fut.result()  # a failure here fails the evaluation
            finally:
                for fut in futures:
                    fut.cancel()
    rows = [dict(runs[(r, m)].row, robot=r) for r in cfg.robots for m in cfg.methods]
    return DatasetEvalResult(cfg, imports, {j: runs[j] for j in jobs}, rows,
                             time.perf_counter() - t0, where)


# ---- outputs -------------------------------------------------------------------------------
def scores_csv(rows: Sequence[dict[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([h for h, _ in TABLE_COLUMNS])
    for r in rows:
        w.writerow(["" if r.get(k) is None else r.get(k) for _, k in TABLE_COLUMNS])
    return buf.getvalue()


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def results_json(res: DatasetEvalResult) -> str:
    cfg = res.config
    doc = {
        "dataset": str(cfg.directory.resolve().name),
        "robots": list(cfg.robots),
        "methods": list(cfg.methods),
        "method_variants": {m: {"da": METHOD_VARIANTS[m].da,
                                "replay_options": dict(METHOD_VARIANTS[m].replay_options),
                                "description": METHOD_VARIANTS[m].description}
                            for m in cfg.methods},
        "duration_s": cfg.duration_s,
        "replay_options": cfg.replay_options,
        "columns": [{"header": h, "key": k} for h, k in TABLE_COLUMNS],
        "rows": res.rows,
        "imports": {str(r): {"skipped_lines": [str(s) for s in rep.skipped],
                             "observations": rep.observations, "moving": rep.moving,
                             "noise": {k: v for k, v in rep.metadata.items()
                                       if k.startswith("noise.")}}
                    for r, rep in res.imports.items()},
        "runs": {f"robot{r}/{m}": run.results for (r, m), run in res.runs.items()},
    }
    return json.dumps(_plain(doc), indent=2, sort_keys=True, allow_nan=False) + "\n"


def _confusion_lines(run: MethodRun, groups: dict[int, int] | None) -> list[str]:
    conf = run.series["confusion"]
    wrong = sorted(((n, t, o) for (t, o), n in conf.items() if t != o), reverse=True)
    right = sum(n for (t, o), n in conf.items() if t == o)
    if not wrong:
        return [f"- `{run.method}`: {right} pairings, none wrong"]
    parts = []
    for n, t, o in wrong:
        same = groups is not None and t in groups and o in groups and groups[t] == groups[o]
        parts.append(f"{t}->{o} x{n}" + ("" if same else " (other cluster)"))
    return [f"- `{run.method}`: {right} right; wrong (true -> landmark made from): "
            + ", ".join(parts)]


def report_markdown(res: DatasetEvalResult) -> str:
    cfg = res.config
    span = "the whole recording" if cfg.duration_s is None else f"the first {cfg.duration_s:g} s"
    lines = [f"# hil eval dataset mrclam: {cfg.directory.resolve().name}", "",
             f"Robots {', '.join(map(str, cfg.robots))}, {span}; methods "
             f"{', '.join(cfg.methods)}; replay options {cfg.replay_options or 'the defaults'}"
             "; ids hidden from all but `known`; the other robots' observations (moving) left "
             "out of association and map.", "",
             "## Scores", ""]
    lines += table_markdown(res.rows, TABLE_COLUMNS)
    lines += ["", "precision = tp / (tp + fp), recall = tp / (tp + fp + false new + discarded) "
              "(per observation against the barcodes); duplicates: map landmarks beyond one per "
              "true landmark at the end; ATE: position RMSE against the Vicon truth after SE(2) "
              "alignment (as evo_ape); RPE: RMSE of the relative pose error (translation, "
              "rotation) over pose pairs 1 m of true path apart (as evo_rpe --delta 1 "
              "--delta_unit m --pairs_from_reference); a cluster: posts closer than 0.5 m; "
              "cluster precision counts a pairing with another post of the same cluster as "
              "right.", "",
              "## Confusion (false pairings)", ""]
    for r in cfg.robots:
        rep = res.imports[r]
        lm = _true_landmarks(rep)
        groups = clusters(lm) if lm else None
        lines.append(f"Robot {r}:")
        for m in cfg.methods:
            lines += _confusion_lines(res.runs[(r, m)], groups)
        lines.append("")
    lines += ["## Imports", ""]
    for r in cfg.robots:
        rep = res.imports[r]
        mn = rep.measurement_noise
        lines.append(f"- robot {r}: {rep.observations} observations ({rep.moving} moving), "
                     f"range sigma {mn.range_m.sigma:.4f} m, bearing sigma "
                     f"{mn.bearing_rad.sigma:.5f} rad (1.4826 MAD of the residuals against the "
                     f"truth); skipped lines: "
                     + (", ".join(str(s) for s in rep.skipped) or "none"))
    lines += ["", "## Measured (not in results.json)", ""]
    lines += ["| robot | method | wall s | CPU s | association ms per decision |",
              "|---|---|---|---|---|"]
    for (r, m), run in res.runs.items():
        t = run.measured
        lines.append(f"| {r} | {m} | {t['wall_s']:.1f} | {t['cpu_s']:.1f} | "
                     f"{t['time_per_decision_ms']:.3f} |")
    lines += ["", f"Whole evaluation: {res.wall_time_s:.1f} s ({res.where}).", "",
              "Plots: " + ", ".join(f"`paths_robot{r}.png`, `nees_robot{r}.png`, "
                                    f"`nis_robot{r}.png`" for r in cfg.robots), ""]
    return "\n".join(lines)


def _true_landmarks(rep: Any) -> dict[int, tuple[float, float]] | None:
    from hil.slam_eval import read_true_landmarks

    return read_true_landmarks(rep.output)


def write_plots(res: DatasetEvalResult, stage: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from hil.plots import METHOD_COLOURS
    from hil.stream import read_truth

    def colour(m: str, i: int) -> str:
        return METHOD_COLOURS.get(m, f"C{i % 10}")

    for r in res.config.robots:
        runs = [(m, res.runs[(r, m)]) for m in res.config.methods]
        fig, ax = plt.subplots(figsize=(7, 7), dpi=100)
        truth = read_truth(res.imports[r].output)
        if truth is not None:
            tp = truth.poses
            ax.plot(tp[:, 0], tp[:, 1], color="k", lw=1.2, label="truth (Vicon)")
        lm = _true_landmarks(res.imports[r])
        if lm:
            xy = np.array(list(lm.values()))
            ax.scatter(xy[:, 0], xy[:, 1], marker="*", s=60, color="k", label="true landmarks")
        for i, (m, run) in enumerate(runs):
            p = run.series["poses"]
            ax.plot(p[:, 0], p[:, 1], lw=0.8, color=colour(m, i), label=m)
            lmk = run.series["landmarks"]
            if lmk.size:
                ax.scatter(lmk[:, 0], lmk[:, 1], marker="+", s=25, color=colour(m, i))
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(f"robot {r}: estimated paths (at the decisions) and maps (+)")
        ax.legend(fontsize=7, loc="best")
        ax.grid(True, alpha=0.3)
        fig.tight_layout()
        fig.savefig(stage / f"paths_robot{r}.png")
        plt.close(fig)
        for key, name, ylabel in (("nees", "nees", "pose NEES (3 dof)"),
                                  ("joint_nis_per_dof", "nis", "joint NIS / dof")):
            fig, ax = plt.subplots(figsize=(9, 4), dpi=100)
            for i, (m, run) in enumerate(runs):
                s = run.series
                if s[key] is None:
                    continue
                t = (s["stamps_ns"] - s["stamps_ns"][0]) / 1e9 if s["stamps_ns"].size else []
                ax.plot(t, s[key], lw=0.7, color=colour(m, i), label=m)
            ax.set_yscale("log")
            ax.set_xlabel("time since the first decision (s)")
            ax.set_ylabel(ylabel)
            ax.set_title(f"robot {r}: {ylabel} per decision")
            ax.legend(fontsize=7)
            ax.grid(True, which="both", alpha=0.3)
            fig.tight_layout()
            fig.savefig(stage / f"{name}_robot{r}.png")
            plt.close(fig)


def write_outputs(res: DatasetEvalResult, stage: Path) -> None:
    (stage / "scores.csv").write_text(scores_csv(res.rows), encoding="utf-8")
    (stage / "results.json").write_text(results_json(res), encoding="utf-8")
    (stage / "report.md").write_text(report_markdown(res), encoding="utf-8")
    write_plots(res, stage)


def summary_lines(res: DatasetEvalResult) -> Iterator[str]:
    cols = (("robot", "robot"), ("method", "method"), ("precision", "precision"),
            ("recall", "recall"), ("false pairings", "fp"), ("false new", "false_new"),
            ("duplicates", "duplicates"), ("ATE m", "ate_m"), ("RPE m per m", "rpe_m"))
    yield "  ".join(f"{h:>14}" for h, _ in cols)
    for row in res.rows:
        yield "  ".join(f"{fmt(row.get(k)):>14}" for _, k in cols)


__all__ = ["DatasetEvalConfig", "DatasetEvalResult", "eval_task", "output_names",
           "parse_methods", "parse_robots", "run_dataset_eval", "write_outputs"]
