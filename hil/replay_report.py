"""The report of ``hil replay`` and ``hil demo``: Markdown with PNGs, and ``results.json``.

``write_report(results, paths)`` takes the results of one or more replays of the same log
(:func:`hil.commands.replay.replay`) and writes, to the paths ``paths`` names
(:func:`report_names`):

- ``report.md``: what was read, the comparison table (pose RMSE, association precision and
  recall, landmarks mapped against true, time per stage), then per run the scores, the faults
  counted (the stages', the stream's) and the time per stage;
- ``map.png``: the estimated map (2-sigma ellipses) and path against the true landmarks and
  path, one panel per run;
- ``consistency.png``: the pose NEES (3 dof) and the joint NIS per degree of freedom per
  decision, with their 95 % chi-square bounds;
- ``associations.png``: the association confusion (true ids) per run;
- ``results.json``: the scores (one run: its results; several: ``{"runs": [...]}``), no
  measured time, so the same log gives the same file.

Precision and recall of association (true ids; :data:`slam.association.scoring.OUTCOMES`):
precision = tp / (tp + fp) (the pairings that were right), recall = tp / (tp + fp + false_new +
discarded) (the observations of a mapped landmark that were paired with it).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

#: the Foxglove layout of a replay's output (3D map, camera with detections, plots, diagnostics)
LAYOUT = Path(__file__).resolve().parent / "layouts" / "replay.foxglove-layout.json"
REPORT_FILES = ("report.md", "results.json", "map.png", "consistency.png", "associations.png")
OUTCOME_NAMES = ("tp", "fp", "false_new", "discarded", "tn")


def report_names() -> tuple[str, ...]:
    return REPORT_FILES


def precision_recall(assoc: Mapping[str, int] | None) -> tuple[float | None, float | None]:
    """(precision, recall) of association from the confusion counts (module docstring)."""
    if not assoc:
        return None, None
    tp, fp = assoc.get("tp", 0), assoc.get("fp", 0)
    seen = tp + fp + assoc.get("false_new", 0) + assoc.get("discarded", 0)
    return (tp / (tp + fp) if tp + fp else None), (tp / seen if seen else None)


def _f(v: float | None, fmt: str = ".3f") -> str:
    return "n/a" if v is None else format(v, fmt)


def comparison_rows(results: Sequence[Mapping[str, Any]]) -> list[list[str]]:
    """The comparison table (header first): per run the method, pose RMSE (SE(2)-aligned and
    not), association precision and recall, landmarks mapped / true, duplicates, NEES, NIS, and
    the wall time per stage and in all (x real time)."""
    stages = list(results[0]["_measured"]["stages"]) if results else []
    head = ["method", "pose RMSE m (aligned)", "pose RMSE m", "precision", "recall",
            "landmarks mapped / true", "duplicates", "mean NEES", "mean NIS/dof"]
    head += [f"{s} s" for s in stages] + ["total s (x real time)"]
    rows = [head]
    for r in results:
        score = r["_score"]
        p, rc = precision_recall(score.association)
        m = r["_measured"]
        xrt = m["log_s"] / m["wall_s"] if m["wall_s"] > 0 else float("nan")
        row = [r["method"],
               _f(score.ate_aligned.rmse_m if score.ate_aligned else None),
               _f(score.ate_unaligned.rmse_m if score.ate_unaligned else None),
               _f(p), _f(rc),
               f"{r['landmarks']} / {r['true_landmarks'] if r['true_landmarks'] else '?'}",
               "n/a" if score.duplicates is None else str(score.duplicates),
               _f(score.nees_mean, ".1f"),
               _f(score.nis_joint.mean_per_dof if score.nis_joint.n else None, ".2f")]
        row += [f"{m['stages'][s][0]:.2f}" for s in stages]
        row.append(f"{m['wall_s']:.1f} ({xrt:.1f}x)")
        rows.append(row)
    return rows


def markdown_table(rows: Sequence[Sequence[str]]) -> list[str]:
    out = ["| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0])]
    out += ["| " + " | ".join(r) + " |" for r in rows[1:]]
    return out


def text_table(rows: Sequence[Sequence[str]]) -> str:
    """The same table in fixed-width columns (the terminal)."""
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows)


def _run_section(r: Mapping[str, Any]) -> list[str]:
    score = r["_score"]
    log = r["_log"]
    s = r["stream"]
    lines = [
        f"## `{r['method']}`", "",
        f"- filter: `{r.get('filter', '?')}`; landmark management: "
        f"{'on' if r['management'] else 'off'}; field of view: "
        f"{r['field_of_view'] or 'none (every landmark predicted)'}",
        f"- initial pose {[round(v, 4) for v in r['initial_pose']['pose']]} from the "
        f"{r['initial_pose']['from']}",
        f"- read: {s['odometry']} odometry increments, {s['observation_sets']} observation sets "
        f"({s['observations']} observations), {s['truth']} true poses",
        f"- left out: {s['dropped'] or 'nothing'}; odometry across unbridged gaps: "
        f"{s['odometry_gaps']}; with zero covariance: {s['zero_odometry_cov']}",
        f"- decisions: {score.decisions}; map: {r['landmarks']} landmarks "
        f"({r['tentative_at_end']} tentative at the end); counts: {log.counts}",
        f"- fallbacks: {r['fallbacks'] or 'none'}",
    ]
    if score.association is not None:
        p, rc = precision_recall(score.association)
        lines.append(f"- association (true ids): {score.association}; precision {_f(p)}, "
                     f"recall {_f(rc)}; decisions all right: {score.right_decisions:.3f}; "
                     f"duplicates at the end: {score.duplicates}")
    else:
        lines.append("- association: no true ids in the log")
    if score.nees_mean is not None and score.ate_aligned is not None:
        a, u = score.ate_aligned, score.ate_unaligned
        lines.append(f"- NEES: mean {score.nees_mean:.2f} (3 dof), inside the 95 % chi-square "
                     f"bounds on {score.nees_inside:.3f} of the decisions")
        lines.append(f"- ATE (position RMSE, as evo_ape): {a.rmse_m:.3f} m after SE(2) "
                     f"alignment (rotation {math.degrees(a.rotation_rad):.2f} deg), "
                     f"{u.rmse_m:.3f} m unaligned; {a.n} poses, {a.unmatched} without a true "
                     "pose within 10 ms")
        if score.rpe is not None:
            rp = score.rpe
            lines.append(f"- RPE per {rp.delta_m:g} m of true path (RMSE, as evo_rpe --delta 1 "
                         f"--delta_unit m --pairs_from_reference): {rp.trans_rmse_m:.3f} m, "
                         f"{math.degrees(rp.rot_rmse_rad):.2f} deg over {rp.n} pairs")
    else:
        lines.append("- NEES / ATE: no true trajectory in the log")
    for name, c in (("joint update", score.nis_joint), ("each pairing", score.nis_pairs)):
        if c.n:
            lines.append(f"- NIS of {name}: {c.n} values, mean NIS/dof {c.mean_per_dof:.2f}, "
                         f"inside the 95 % bounds {c.inside:.3f} (above {c.above:.3f}, below "
                         f"{c.below:.3f})")
    m = r["_measured"]
    lines += ["", "Time per stage (measured on this run, not in results.json; CPU is this "
              "thread's; the association's CPU is its share of the SLAM steps' wall time):", "",
              "| stage | wall s | CPU s | x real time (wall) |", "|---|---|---|---|"]
    for k, (w, c) in m["stages"].items():
        lines.append(f"| {k} | {w:.2f} | {c:.2f} | "
                     f"{(m['log_s'] / w) if w > 0 else float('inf'):.0f} |")
    lines.append(f"| **all** | **{m['wall_s']:.2f}** | **{m['cpu_s']:.2f}** | "
                 f"**{(m['log_s'] / m['wall_s']) if m['wall_s'] > 0 else 0:.1f}** |")
    lines += ["", f"Log span {m['log_s']:.1f} s; association {m['time_per_decision_ms']:.2f} ms "
              "per decision.", ""]
    return lines


def _faults_section(r: Mapping[str, Any]) -> list[str]:
    lines = ["## Faults counted", ""]
    if "faults" in r:
        lines += ["The replay stages (also on the output's `/diagnostics`, `hil.perceive`):", "",
                  "| fault | count |", "|---|---|"]
        lines += [f"| {k} | {v} |" for k, v in r["faults"].items()]
        lines.append("")
    else:
        lines += ["The log held decoded topics: no stage ran.", ""]
    dropped = r["stream"]["dropped"]
    lines.append("Left out of the SLAM stream (also on `/diagnostics`, `hil.slam`): "
                 + (", ".join(f"{k}: {v}" for k, v in dropped.items()) if dropped else "nothing")
                 + ".")
    lines.append("")
    return lines


def report_markdown(results: Sequence[Mapping[str, Any]]) -> str:
    first = results[0]
    lines = [f"# hil replay: {first['log']}", ""]
    lines.append("The log went through the replay stages (drivers on the recorded bytes, "
                 "perception)." if first["stages"] else
                 "The log held decoded odometry and landmark topics (no stage ran).")
    lines += ["", "## Comparison", ""]
    lines += markdown_table(comparison_rows(results))
    lines += ["", "Precision = tp / (tp + fp); recall = tp / (tp + fp + false_new + discarded) "
              "(true ids). Pose RMSE as `evo_ape`, after SE(2) alignment and without. Times "
              "are wall seconds measured on this run (not in results.json)."]
    if len(results) > 1 and first["_measured"].get("runs_together", 1) > 1:
        lines.append("The runs shared one pass over the log: decode and perception ran once "
                     "for all of them (the same figures), the total is the pass's.")
    lines += ["",
              "![map and path against the truth](map.png)", "",
              "![NEES and NIS](consistency.png)", "",
              "![association confusion](associations.png)", ""]
    lines += _faults_section(first)
    for r in results:
        lines += _run_section(r)
    return "\n".join(lines)


def public(res: Mapping[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in res.items() if not k.startswith("_")}


# ---------------------------------------------------------------------------- plots
def _pyplot() -> Any:
    """matplotlib.pyplot on the Agg backend (:mod:`hil.plots` sets it)."""
    from hil import plots

    return plots.plt


def _colour(method: str, i: int) -> str:
    from hil.plots import METHOD_COLOURS

    return METHOD_COLOURS.get(method, f"C{i % 10}")


def plot_maps(results: Sequence[Mapping[str, Any]], path: Path) -> None:
    """One panel per run: true path and landmarks, the estimated path and landmarks with their
    2-sigma ellipses."""
    from filterpy.stats import covariance_ellipse
    from matplotlib.patches import Ellipse

    plt = _pyplot()
    n = len(results)
    fig, axes = plt.subplots(1, n, figsize=(6.2 * n, 5.0), dpi=100, squeeze=False)
    for i, r in enumerate(results):
        ax = axes[0][i]
        colour = _colour(r["method"], i)
        truth = r["_truth"]
        if truth is not None:
            ax.plot(truth.poses[:, 0], truth.poses[:, 1], color="0.55", lw=1.0,
                    label="true path")
        lms = r["_true_landmarks"]
        if lms:
            xy = np.array(list(lms.values()))
            ax.plot(xy[:, 0], xy[:, 1], "k*", ms=8, label="true landmark")
        log = r["_log"]
        est = log.poses()
        if len(est):
            ax.plot(est[:, 0], est[:, 1], color=colour, lw=0.9, label="estimated path")
        ax.plot(log.landmarks[:, 0], log.landmarks[:, 1], "+", color=colour, ms=7,
                label="estimated landmark")
        for xy, cov in zip(log.landmarks, log.landmark_covs):
            angle, w, h = covariance_ellipse(cov, deviations=2)
            ax.add_patch(Ellipse(xy, 2 * w, 2 * h, angle=math.degrees(angle), fill=False,
                                 lw=0.6, color=colour, alpha=0.8))
        score = r["_score"]
        ate = f", RMSE {score.ate_aligned.rmse_m:.2f} m" if score.ate_aligned else ""
        ax.set_title(f"{r['method']}: {r['landmarks']} landmarks"
                     f"{' / ' + str(r['true_landmarks']) + ' true' if r['true_landmarks'] else ''}"
                     f"{ate}", fontsize=10)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.grid(True, alpha=0.3)
        if i == 0:
            ax.legend(loc="best", fontsize=7)
    fig.suptitle(f"Map and path against the truth: {results[0]['log']}")
    fig.tight_layout()
    fig.savefig(path, format="png")
    plt.close(fig)


def plot_consistency(results: Sequence[Mapping[str, Any]], path: Path) -> None:
    """Pose NEES per decision (3 dof, 95 % bounds) and joint NIS per dof per decision (its
    rolling mean over 25 decisions), one line per run."""
    from slam.stats import chi2_ppf

    plt = _pyplot()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 6.5), dpi=100, sharex=True)
    lo, hi = float(chi2_ppf(0.025, 3)), float(chi2_ppf(0.975, 3))
    t0 = None
    for i, r in enumerate(results):
        log, score = r["_log"], r["_score"]
        stamps = log.stamps_ns()
        if not len(stamps):
            continue
        t0 = stamps[0] if t0 is None else t0
        t = (stamps - t0) / 1e9
        colour = _colour(r["method"], i)
        if score.nees is not None and len(score.nees) == len(t):
            a1.plot(t, score.nees, color=colour, lw=0.8, label=r["method"])
        nis = np.array([d.joint_nis / d.joint_dof if d.joint_dof else np.nan
                        for d in log.decisions])
        ok = np.isfinite(nis)
        if ok.any():
            k = 25
            vals = nis[ok]
            roll = np.convolve(vals, np.ones(k) / k, mode="same") if vals.size >= k else vals
            a2.plot(t[ok], vals, ".", color=colour, ms=2, alpha=0.35)
            a2.plot(t[ok], roll, color=colour, lw=1.2, label=f"{r['method']} (mean of {k})")
    a1.axhline(lo, color="k", ls="--", lw=0.8)
    a1.axhline(hi, color="k", ls="--", lw=0.8, label=f"95 % bounds [{lo:.2f}, {hi:.2f}]")
    a1.set_yscale("log")
    a1.set_ylabel("pose NEES (3 dof)")
    a1.grid(True, which="both", alpha=0.3)
    a1.legend(fontsize=8, loc="upper left")
    a2.axhline(1.0, color="k", ls="--", lw=0.8, label="expected 1")
    a2.set_yscale("log")
    a2.set_ylabel("joint NIS / dof")
    a2.set_xlabel("time (s)")
    a2.grid(True, which="both", alpha=0.3)
    a2.legend(fontsize=8, loc="upper left")
    fig.suptitle("Consistency: NEES and NIS per decision")
    fig.tight_layout()
    fig.savefig(path, format="png")
    plt.close(fig)


def plot_associations(results: Sequence[Mapping[str, Any]], path: Path) -> None:
    """Association outcomes (true ids) per run, as grouped bars with their counts."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4), dpi=100)
    n = max(1, len(results))
    width = 0.8 / n
    x = np.arange(len(OUTCOME_NAMES))
    for i, r in enumerate(results):
        assoc = r["_score"].association or {}
        vals = [assoc.get(k, 0) for k in OUTCOME_NAMES]
        bars = ax.bar(x + (i - (n - 1) / 2) * width, vals, width,
                      color=_colour(r["method"], i), label=r["method"])
        ax.bar_label(bars, fontsize=7)
    ax.set_xticks(x, ["right pairing (tp)", "wrong pairing (fp)", "new, was mapped",
                      "discarded", "new, right (tn)"], fontsize=8)
    ax.set_ylabel("observations")
    ax.set_yscale("symlog")
    ax.set_title("Association confusion (true ids)")
    ax.legend(fontsize=8)
    ax.grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, format="png")
    plt.close(fig)


def write_report(results: Sequence[Mapping[str, Any]], paths: Mapping[str, Path]) -> None:
    """Every file of :func:`report_names` to ``paths[name]`` (temporary names are fine: the
    PNGs are named in report.md by their final names)."""
    pub = public(results[0]) if len(results) == 1 else {"runs": [public(r) for r in results]}
    paths["results.json"].write_text(json.dumps(pub, indent=2, sort_keys=True) + "\n",
                                     encoding="utf-8")
    paths["report.md"].write_text(report_markdown(results), encoding="utf-8")
    plot_maps(results, paths["map.png"])
    plot_consistency(results, paths["consistency.png"])
    plot_associations(results, paths["associations.png"])
