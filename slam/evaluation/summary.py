"""Aggregate the runs of one (noise, method) cell: the numbers of the report."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from slam.errors import SlamError
from slam.evaluation.metrics import NeesFractions, nees_bounds, nees_fractions, pose_rmse
from slam.evaluation.runner import RunResult
from slam.evaluation.scoring import OUTCOMES


@dataclass
class MethodSummary:
    """One method at one noise level over N runs. ``mean_nees``: (K,) per scan step."""

    method: str
    noise: str
    n_runs: int
    n_failed: int
    mean_nees: np.ndarray
    fractions: NeesFractions
    outcomes: dict[str, int]  # totals over all runs
    observations: int
    right_scan_fraction: float
    position_rmse_m: float  # mean over runs of each run's RMSE over its steps
    heading_rmse_deg: float
    map_error_mean_m: float  # mean over runs of the mean slot error
    duplicates_mean: float  # duplicate landmarks at the end, mean over runs
    fallbacks: dict[str, int] = field(default_factory=dict)
    # timing: measurement, not bit-reproducible
    time_per_scan_ms_mean: float = math.nan
    time_per_scan_ms_median: float = math.nan
    time_per_scan_ms_p95: float = math.nan
    cpu_time_s_total: float = 0.0  # CPU time of all runs of this cell

    @property
    def median_nees(self) -> float:
        """Median over the steps of the run-averaged NEES."""
        m = self.mean_nees[~np.isnan(self.mean_nees)]
        return float(np.median(m)) if m.size else math.nan

    def rate(self, outcome: str) -> float:
        return self.outcomes[outcome] / self.observations if self.observations else 0.0

    def to_dict(self, with_curve: bool = True) -> dict[str, Any]:
        d = asdict(self)
        d["fractions"] = asdict(self.fractions)
        d["mean_nees"] = (
            [None if math.isnan(v) else float(v) for v in self.mean_nees] if with_curve else None
        )
        d["rates"] = {k: self.rate(k) for k in OUTCOMES}
        d["median_nees"] = self.median_nees
        return d


def summarize(
    results: list[RunResult], true_landmarks: np.ndarray, confidence: float = 0.95
) -> MethodSummary:
    """Summary of the runs of one method at one noise level (bounds for N = len(results))."""
    if not results:
        raise SlamError("no runs to summarise")
    methods = {(r.method, r.noise) for r in results}
    if len(methods) != 1:
        raise SlamError(f"runs of several methods or noise levels: {sorted(methods)}")
    method, noise = methods.pop()
    n = len(results)
    nees = np.vstack([r.nees for r in results])
    with np.errstate(all="ignore"):
        alive = np.sum(~np.isnan(nees), axis=0)
        mean_nees = np.where(alive > 0, np.nansum(nees, axis=0) / np.maximum(alive, 1), np.nan)
    lo, hi = nees_bounds(n, 3, confidence)
    totals = {k: 0 for k in OUTCOMES}
    fallbacks: dict[str, int] = {}
    right = scans = 0
    pos_rmse, head_rmse, map_err, dups, times = [], [], [], [], []
    for r in results:
        for k, v in r.totals().items():
            totals[k] += v
        for k, v in r.fallbacks.items():
            fallbacks[k] = fallbacks.get(k, 0) + v
        right += r.right_scans()
        scans += r.scans_done
        pr, hr = pose_rmse(r.true_poses[: r.scans_done], r.est_poses[: r.scans_done])
        pos_rmse.append(pr)
        head_rmse.append(math.degrees(hr))
        err = r.map_error_m(true_landmarks)
        map_err.append(float(err.mean()) if err.size else 0.0)
        dups.append(r.duplicates)
        times.append(r.assoc_time_s[: r.scans_done])
    all_times = np.concatenate(times) * 1e3 if times else np.zeros(0)
    return MethodSummary(
        method=method,
        noise=noise,
        n_runs=n,
        n_failed=sum(r.failure is not None for r in results),
        mean_nees=mean_nees,
        fractions=nees_fractions(mean_nees, lo, hi),
        outcomes=totals,
        observations=sum(totals.values()),
        right_scan_fraction=right / scans if scans else 0.0,
        position_rmse_m=float(np.mean(pos_rmse)),
        heading_rmse_deg=float(np.mean(head_rmse)),
        map_error_mean_m=float(np.mean(map_err)),
        duplicates_mean=float(np.mean(dups)),
        fallbacks=fallbacks,
        time_per_scan_ms_mean=float(all_times.mean()) if all_times.size else math.nan,
        time_per_scan_ms_median=float(np.median(all_times)) if all_times.size else math.nan,
        time_per_scan_ms_p95=float(np.percentile(all_times, 95)) if all_times.size else math.nan,
        cpu_time_s_total=float(sum(r.cpu_time_s for r in results)),
    )
