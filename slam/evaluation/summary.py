"""Aggregate the runs of one (noise, method) cell: the numbers of the report."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from slam.errors import SlamError
from slam.evaluation.consistency import (
    DEFAULT_WINDOW_S,
    NisVerdict,
    concat_windows,
    monte_carlo_nis,
    nis_verdict,
    nis_windows,
)
from slam.evaluation.metrics import (
    NeesFractions,
    nees_bounds,
    nees_fractions,
    pose_errors,
    pose_rmse,
)
from slam.evaluation.runner import RunResult
from slam.evaluation.scoring import OUTCOMES

if TYPE_CHECKING:
    from slam.evaluation.experiment import BlindWindow

#: blind-loop: wrong pairings are counted this long after the re-entry
REENTRY_SCORE_S = 20.0
#: blind-loop: the filter has recovered when the mean NEES is back inside the bounds and stays
#: there this long
RECOVERY_HOLD_S = 5.0


@dataclass(frozen=True)
class ReentryStats:
    """The blind-loop scenario's re-entry, over the runs of one cell: the pose error at the
    re-entry (after the blind stretch, before the first update; median and 90th percentile
    over the runs), the wrong pairings (FP) and false new in the first
    :data:`REENTRY_SCORE_S` seconds after it (per run, and the runs with at least one FP),
    and the recovery: the time after the re-entry from which the run-averaged NEES is inside
    the bounds for :data:`RECOVERY_HOLD_S` (None: not before the end), the median NEES in the
    10 s before the blind stretch and in the last 10 s of the route."""

    reentry_s: float
    blind_s: float
    position_error_median_m: float
    position_error_p90_m: float
    heading_error_median_deg: float
    heading_error_p90_deg: float
    fp_per_run: float
    false_new_per_run: float
    observations_per_run: float
    runs_with_fp: int
    recovery_s: float | None
    median_nees_before: float
    median_nees_end: float


def reentry_stats(
    results: list[RunResult], mean_nees: np.ndarray, lower: float, upper: float,
    blind: BlindWindow, scan_dt_s: float,
) -> ReentryStats:
    k0 = blind.reentry_scan
    last_blind = k0 - 1
    ok = [r for r in results if r.scans_done > k0]
    err = (
        pose_errors(
            np.array([r.true_poses[last_blind] for r in ok]),
            np.array([r.est_poses[last_blind] for r in ok]),
        )
        if ok
        else np.zeros((0, 3))
    )
    pos = np.hypot(err[:, 0], err[:, 1])
    head = np.degrees(np.abs(err[:, 2]))
    k1 = k0 + int(round(REENTRY_SCORE_S / scan_dt_s))
    fp = [int(r.outcomes[k0:k1, 1].sum()) for r in results]
    fnew = [int(r.outcomes[k0:k1, 2].sum()) for r in results]
    n_obs = [int(r.outcomes[k0:k1].sum()) for r in results]
    hold = int(round(RECOVERY_HOLD_S / scan_dt_s))
    inside = (mean_nees >= lower) & (mean_nees <= upper)
    recovery = None
    for k in range(k0, mean_nees.size - hold + 1):
        if np.all(inside[k : k + hold]):
            recovery = (k - k0) * scan_dt_s
            break
    w = int(round(10.0 / scan_dt_s))

    def med(a: np.ndarray) -> float:
        a = a[~np.isnan(a)]
        return float(np.median(a)) if a.size else math.nan

    def pct(a: np.ndarray, q: float) -> float:
        return float(np.percentile(a, q)) if a.size else math.nan

    return ReentryStats(
        reentry_s=blind.reentry_s,
        blind_s=blind.reentry_s - blind.start_s,
        position_error_median_m=pct(pos, 50),
        position_error_p90_m=pct(pos, 90),
        heading_error_median_deg=pct(head, 50),
        heading_error_p90_deg=pct(head, 90),
        fp_per_run=float(np.mean(fp)),
        false_new_per_run=float(np.mean(fnew)),
        observations_per_run=float(np.mean(n_obs)),
        runs_with_fp=int(sum(v > 0 for v in fp)),
        recovery_s=recovery,
        median_nees_before=med(mean_nees[max(0, blind.start_scan - w) : blind.start_scan]),
        median_nees_end=med(mean_nees[-w:]),
    )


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
    jacobians: str = "standard"  # the filter's Jacobian policy
    # NIS (slam.evaluation.consistency): needs no truth
    nis_per_dof: float = math.nan  # all updates of all runs
    mc_nis: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (K,) over the runs
    mc_nis_lower: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (K,)
    mc_nis_upper: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (K,)
    nis_window_s: float = DEFAULT_WINDOW_S
    nis_verdict: NisVerdict | None = None  # each run's windows, all runs together
    pair_nis_mean: float = math.nan  # 2 when consistent
    pair_nis_high: float = math.nan  # fraction of pairings above chi2(2, 0.975): 0.025 expected
    pair_nis_low: float = math.nan  # fraction below chi2(2, 0.025): 0.025 expected
    reentry: ReentryStats | None = None  # the blind-loop scenario only
    # of the pairings, the fractions whose own NIS is above the pairing gate chi2(2, 0.99)
    # (0.01 expected of a consistent filter's true matches) and above the new-landmark gate
    # chi2(2, 0.999) (0.001 expected); for `known` every true match is paired, so these are
    # the true matches a gated associator loses / adds again (duplicates)
    pair_over_gate: float = math.nan
    pair_over_augment: float = math.nan

    def mc_nis_fractions(self) -> NeesFractions:
        """Fractions of the scan steps whose run-summed NIS per dof is inside / above / below
        its bounds (steps without an update left out)."""
        ok = ~np.isnan(self.mc_nis)
        m, lo, hi = self.mc_nis[ok], self.mc_nis_lower[ok], self.mc_nis_upper[ok]
        if m.size == 0:
            return NeesFractions(math.nan, math.nan, math.nan, math.nan, math.nan)
        above, below = float(np.mean(m > hi)), float(np.mean(m < lo))
        return NeesFractions(1.0 - above - below, above, below, float(np.median(lo)),
                             float(np.median(hi)))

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
        for name in ("mc_nis", "mc_nis_lower", "mc_nis_upper"):
            arr = getattr(self, name)
            d[name] = [None if math.isnan(v) else float(v) for v in arr] if with_curve else None
        d["mc_nis_fractions"] = asdict(self.mc_nis_fractions())
        d["nis_verdict"] = None if self.nis_verdict is None else asdict(self.nis_verdict)
        d["reentry"] = None if self.reentry is None else asdict(self.reentry)
        return d


def summarize(
    results: list[RunResult],
    true_landmarks: np.ndarray,
    confidence: float = 0.95,
    *,
    scan_dt_s: float = 0.2,
    nis_window_s: float = DEFAULT_WINDOW_S,
    blind: BlindWindow | None = None,
) -> MethodSummary:
    """Summary of the runs of one method at one noise level in one filter (bounds for
    N = len(results)); ``scan_dt_s`` the time between scans (for the NIS windows), ``blind``
    the blind-loop scenario's stretch (for :class:`ReentryStats`)."""
    if not results:
        raise SlamError("no runs to summarise")
    methods = {(r.method, r.noise, r.jacobians) for r in results}
    if len(methods) != 1:
        raise SlamError(f"runs of several methods, noise levels or filters: {sorted(methods)}")
    method, noise, jacobians = methods.pop()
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
    nis_all = np.vstack([r.nis for r in results])
    dof_all = np.vstack([r.nis_dof for r in results])
    gates = {r.nis_gate for r in results}
    if len(gates) != 1:
        raise SlamError(f"runs gated differently: {sorted(map(str, gates))}")
    gate = gates.pop()
    mc, mc_lo, mc_hi = monte_carlo_nis(nis_all, dof_all, gate)
    t_scan = scan_dt_s * np.arange(1, nis_all.shape[1] + 1)
    windows = concat_windows([nis_windows(r.nis, r.nis_dof, t_scan, nis_window_s, gate)
                              for r in results])
    verdict = nis_verdict(windows)
    n_pairs = sum(int(np.sum(r.nis_dof)) // 2 for r in results)
    pair_sum = sum(float(np.sum(r.pair_nis_sum)) for r in results)
    pair_high = sum(int(np.sum(r.pair_nis_high)) for r in results)
    pair_low = sum(int(np.sum(r.pair_nis_low)) for r in results)
    gate_sums = np.sum([r.gate_counts.sum(axis=0) for r in results], axis=0)
    reentry = None
    if blind is not None:
        reentry = reentry_stats(results, mean_nees, lo, hi, blind, scan_dt_s)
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
        jacobians=jacobians,
        nis_per_dof=verdict.per_dof,
        mc_nis=mc,
        mc_nis_lower=mc_lo,
        mc_nis_upper=mc_hi,
        nis_window_s=nis_window_s,
        nis_verdict=verdict,
        pair_nis_mean=pair_sum / n_pairs if n_pairs else math.nan,
        pair_nis_high=pair_high / n_pairs if n_pairs else math.nan,
        pair_nis_low=pair_low / n_pairs if n_pairs else math.nan,
        reentry=reentry,
        pair_over_gate=float(gate_sums[0] / n_pairs) if n_pairs else math.nan,
        pair_over_augment=float(gate_sums[1] / n_pairs) if n_pairs else math.nan,
    )
