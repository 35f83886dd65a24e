"""Scoring SLAM runs of logs: the method variants, one replay per (log, method) through
:func:`hil.commands.replay.replay`, and the scoring table (one row per log and method).

Used by ``hil batch replay|score`` (:mod:`hil.batch`) and ``hil eval dataset``
(:mod:`hil.dataset_eval`). A *method variant* is a name (the table's ``method`` column) for an
associator and extra keyword arguments of ``replay()``: the four per-scan methods are
registered here; another variant (windowed association, say) is one more
:func:`register_method` call, and every table carries it without a change.

Association figures per observation against the true ids (``slam.association.scoring``):
``tp`` paired with the landmark made from its true id, ``fp`` paired with any other one (a
*false pairing*), ``false_new`` made a new landmark although its true landmark is mapped,
``discarded``, ``tn`` new and not yet mapped. ``precision = tp / (tp + fp)`` (the pairings that
are right); ``recall = tp / (tp + fp + false_new + discarded)`` (of the observations that
should have been paired, those paired right; the denominator also holds the false pairings of
landmarks not yet mapped, at most one per landmark and run: a lower bound of the recall).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil.argtypes import UsageError

#: the four per-scan association methods, in the tables' order
PER_SCAN_METHODS = ("known", "nn", "jcbb", "lsda")


@dataclass(frozen=True)
class MethodVariant:
    """A row label of the tables: associator ``da`` and extra keyword arguments of
    :func:`hil.commands.replay.replay`."""

    name: str
    da: str
    replay_options: Mapping[str, Any] = field(default_factory=dict)
    description: str = ""


METHOD_VARIANTS: dict[str, MethodVariant] = {}


def register_method(name: str, da: str, *, description: str, **replay_options: Any) -> None:
    """Register (or replace) a method variant: ``name`` is what ``--methods`` / ``--da`` accept
    and the table shows; ``replay_options`` go to ``replay()`` (JSON-able values)."""
    if not name or "," in name or name != name.strip():
        raise ValueError(f"method variant name {name!r}: non-empty, no comma, no spaces around")
    METHOD_VARIANTS[name] = MethodVariant(name, da, dict(replay_options), description)


for _m in PER_SCAN_METHODS:
    register_method(_m, _m, description=f"per-scan {_m}" + (" (true ids)" if _m == "known"
                                                          else ""))

#: the window of the ``NAME+window`` variants: the camera experiment's
#: (slam.evaluation.experiment.CAMERA_WINDOW, ``Window(points=4)``, stochastic cloning)
WINDOW_SPEC = "points=4"
#: the windowed variants (docs/datasets.md): as the camera experiment runs them, LSDA with a
#: seed of one pairing verified (``single_pair``: a sparse view often holds one mapped landmark)
WINDOWED_METHODS = ("nn+window", "jcbb+window", "lsda+window")
for _m in ("nn", "jcbb", "lsda"):
    register_method(
        f"{_m}+window", _m, description=f"{_m} over windows of poses ({WINDOW_SPEC}, cloning)"
        + (", single_pair" if _m == "lsda" else ""), window=WINDOW_SPEC,
        **({"associator_options": {"single_pair": True}} if _m == "lsda" else {}))


def parse_methods(spec: str | Iterable[str]) -> list[str]:
    """Method variant names from ``"a,b"`` or a list: known, each once, at least one."""
    names = [t.strip() for t in (spec.split(",") if isinstance(spec, str) else spec)]
    names = [n for n in names if n]
    if not names:
        raise UsageError("no association method given (known: "
                         f"{', '.join(METHOD_VARIANTS)})")
    unknown = [n for n in names if n not in METHOD_VARIANTS]
    if unknown:
        raise UsageError(f"unknown association method {', '.join(map(repr, unknown))} (known: "
                         f"{', '.join(METHOD_VARIANTS)})")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise UsageError(f"association method listed twice: {', '.join(dup)}")
    return names


#: the scoring table: (header, key of a row), in order
ROW_COLUMNS: tuple[tuple[str, str], ...] = (
    ("method", "method"), ("decisions", "decisions"), ("observations", "observations"),
    ("precision", "precision"), ("recall", "recall"), ("false pairings", "fp"),
    ("false new", "false_new"), ("discarded", "discarded"), ("duplicates", "duplicates"),
    ("landmarks", "landmarks"), ("ATE m", "ate_m"), ("ATE unaligned m", "ate_unaligned_m"),
    ("RPE m per m", "rpe_m"), ("RPE deg per m", "rpe_deg"),
    ("NEES mean", "nees_mean"), ("joint NIS/dof", "nis_joint_per_dof"),
    ("moving left out", "excluded_moving"),
    ("false pairings within a cluster", "fp_within_cluster"),
    ("cluster precision", "cluster_precision"),
)

#: posts closer than this (m) form one cluster. MRCLAM Dataset6's 15 posts stand in 7 groups
#: of 2 or 3 (neighbours 0.15 to 0.25 m apart, at most 0.36 m across a group), the groups 1.72 m
#: or more apart: any radius from 0.36 to 1.72 m gives the same groups
CLUSTER_RADIUS_M = 0.5
#: the true landmark positions an importer writes (``foxglove.PointCloud``: x, y, z, true_id)
POINTS_TOPIC = "/groundtruth/landmarks/points"


def _ratio(num: int, den: int) -> float | None:
    return num / den if den > 0 else None


def score_row(method: str, results: Mapping[str, Any]) -> dict[str, Any]:
    """One table row from ``replay()``'s public results (``results["score"]``)."""
    s = results["score"]
    a = s.get("association")
    row: dict[str, Any] = {"method": method, "decisions": s["decisions"],
                           "landmarks": results["landmarks"]}
    if a is not None:
        tp, fp, fn, disc, tn = (int(a[k]) for k in ("tp", "fp", "false_new", "discarded", "tn"))
        row.update(observations=tp + fp + fn + disc + tn, tp=tp, fp=fp, false_new=fn,
                   discarded=disc, tn=tn, precision=_ratio(tp, tp + fp),
                   recall=_ratio(tp, tp + fp + fn + disc), duplicates=s.get("duplicates"))
    else:
        row.update(observations=None, tp=None, fp=None, false_new=None, discarded=None,
                   tn=None, precision=None, recall=None, duplicates=None)
    ate_a, ate_u = s.get("ate_aligned"), s.get("ate_unaligned")
    row["ate_m"] = ate_a["rmse_m"] if ate_a else None
    row["ate_unaligned_m"] = ate_u["rmse_m"] if ate_u else None
    rp = s.get("rpe")
    row["rpe_m"] = rp["trans_rmse_m"] if rp else None
    row["rpe_deg"] = math.degrees(rp["rot_rmse_rad"]) if rp else None
    row["nees_mean"] = s.get("nees_mean")
    nis = s.get("nis_joint") or {}
    row["nis_joint_per_dof"] = nis.get("mean_per_dof") if nis.get("n") else None
    row["excluded_moving"] = int((s.get("counts") or {}).get("excluded_moving", 0))
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in row.items()}


def replay_options(options: Mapping[str, Any]) -> dict[str, Any]:
    """The keyword arguments of ``replay()`` common to every method, from task options."""
    out: dict[str, Any] = {}
    for key in ("max_range_m", "fov_deg", "management", "reorder_window_s"):
        if options.get(key) is not None:
            out[key] = options[key]
    return out


@dataclass
class MethodRun:
    """One method's replay of one log: the public results (``results.json``'s content), its
    table row, the measured times (never in a result file: they differ run to run) and the
    series the plots need (stamps, estimated poses, NEES, joint NIS, map, confusion)."""

    method: str
    results: dict[str, Any]
    row: dict[str, Any]
    measured: dict[str, float]
    series: dict[str, Any]


def run_method(log: Path, out_mcap: Path, method: str, common: Mapping[str, Any],
               progress: Any = None) -> MethodRun:
    """Replay ``log`` with method variant ``method`` into ``out_mcap`` (replaced)."""
    import numpy as np

    from hil.commands.replay import replay

    variant = METHOD_VARIANTS[method]
    kwargs = dict(common)
    kwargs.update(variant.replay_options)
    res = replay(log, out_mcap, da=variant.da, progress=progress, **kwargs)
    public = {k: v for k, v in res.items() if not k.startswith("_")}
    public["method"] = method
    run_log, score = res["_log"], res["_score"]
    decisions = run_log.decisions
    series = {
        "stamps_ns": run_log.stamps_ns(),
        "poses": run_log.poses(),
        "nees": score.nees,
        "joint_nis_per_dof": np.array([d.joint_nis / d.joint_dof if d.joint_dof > 0
                                       else np.nan for d in decisions]),
        "landmarks": np.asarray(run_log.landmarks),
        "confusion": confusion(run_log, res.get("_window_true_ids")),
    }
    row = score_row(method, public)
    truth_lm = read_true_landmarks(log)
    row.update(cluster_figures(row, series["confusion"],
                               None if truth_lm is None else clusters(truth_lm)))
    public["true_landmark_clusters"] = None if truth_lm is None else {
        str(k): v for k, v in clusters(truth_lm).items()}
    public["confusion"] = [[t, o, n] for (t, o), n in series["confusion"].items()]
    return MethodRun(method, public, row, dict(res["_measured"]), series)


def confusion(run_log: Any, window_true_ids: Mapping[int, Any] | None = None
              ) -> dict[tuple[int, int], int]:
    """How often an observation of true id ``t`` was paired with a landmark made from true id
    ``o``: ``{(t, o): count}`` (the diagonal are the right pairings; ``o = -1``: a landmark
    made from an unlabelled observation). From the decisions' stable landmark ids.
    ``window_true_ids``: per window decision (by index), the true ids of its observations in
    the order of ``obs_refs`` (:attr:`hil.pipeline.slam_stage.SlamStage.window_true_ids`)."""
    owner: dict[int, int] = {}
    out: dict[tuple[int, int], int] = {}
    for d in run_log.decisions:
        ids = d.scan.true_ids
        at = {i: k for k, (_, i) in enumerate(d.obs_refs)}
        if window_true_ids is not None and d.index in window_true_ids:
            ids = window_true_ids[d.index]  # pairs / new index the window's observations
            at = {k: k for k in range(len(d.obs_refs))}
        # the new landmarks first: a window's other observations of one may be paired with it
        for i, lid in zip(d.new, d.new_ids, strict=True):
            owner[int(lid)] = int(ids[at[i]]) if ids is not None else -1
        for i, lid in d.pairs:
            if ids is not None and lid in owner and ids[at[i]] >= 0:
                key = (int(ids[at[i]]), owner[lid])
                out[key] = out.get(key, 0) + 1
    return dict(sorted(out.items()))


def read_true_landmarks(log: Path) -> dict[int, tuple[float, float]] | None:
    """The true landmarks of an imported log (:data:`POINTS_TOPIC`), None without them."""
    import struct

    from logs import RawFallback, read_messages

    with read_messages(log, topics=[POINTS_TOPIC]) as stream:
        for rec in stream:
            msg = rec.decode(fallback=RawFallback())
            names = [f.name for f in getattr(msg, "fields", ())]
            if names[:4] != ["x", "y", "z", "true_id"] or msg.point_stride != 16:
                return None
            return {int(t): (float(x), float(y))
                    for x, y, _z, t in struct.iter_unpack("<fffI", msg.data)}
    return None


def clusters(landmarks: Mapping[int, tuple[float, float]], radius_m: float = CLUSTER_RADIUS_M
             ) -> dict[int, int]:
    """Each landmark's cluster (the smallest true id of its group): single linkage, two
    landmarks closer than ``radius_m`` are in one group."""
    ids = sorted(landmarks)
    group = {i: i for i in ids}

    def root(i: int) -> int:
        while group[i] != i:
            i = group[i]
        return i

    for a_i, a in enumerate(ids):
        for b in ids[a_i + 1:]:
            (xa, ya), (xb, yb) = landmarks[a], landmarks[b]
            if math.hypot(xa - xb, ya - yb) < radius_m:
                ra, rb = root(a), root(b)
                group[max(ra, rb)] = min(ra, rb)
    return {i: root(i) for i in ids}


def cluster_figures(row: Mapping[str, Any], conf: Mapping[tuple[int, int], int],
                    groups: Mapping[int, int] | None) -> dict[str, Any]:
    """``fp_within_cluster`` (false pairings with another post of the same cluster) and
    ``cluster_precision`` (a pairing right when its landmark is of the observation's cluster)."""
    if groups is None or row.get("tp") is None:
        return {"fp_within_cluster": None, "cluster_precision": None}
    within = sum(n for (t, o), n in conf.items()
                 if t != o and t in groups and o in groups and groups[t] == groups[o])
    tp, fp = int(row["tp"]), int(row["fp"])
    return {"fp_within_cluster": within, "cluster_precision": _ratio(tp + within, tp + fp)}


def table_markdown(rows: Sequence[Mapping[str, Any]], columns: Sequence[tuple[str, str]]
                   ) -> list[str]:
    """A Markdown table of ``rows`` (lines)."""
    lines = ["| " + " | ".join(h for h, _ in columns) + " |",
             "|" + "|".join("---" for _ in columns) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(fmt(r.get(k)) for _, k in columns) + " |")
    return lines


def fmt(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, float):
        return f"{value:.3f}" if abs(value) < 1e4 else f"{value:.4g}"
    return str(value).replace("|", "\\|")
