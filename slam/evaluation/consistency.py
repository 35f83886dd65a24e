"""Consistency without truth: the normalised innovation squared (NIS) of the filter's updates,
its chi-square bounds over time windows, a verdict, and a maximum-likelihood calibration of the
noise scales.

Real data has no ground truth, but a consistent filter's innovations are white with the
covariance it claims: the joint NIS of an update with k pairings, ``nu' S^-1 nu``, is
chi-square with ``2k`` degrees of freedom, and the NIS of successive updates are independent.
So the sum over a time window of ``W`` seconds is chi-square with the sum of the degrees of
freedom, and the window's mean NIS per degree of freedom has the two-sided bounds
``chi2.ppf([0.025, 0.975], dof) / dof`` (:func:`nis_bounds`). A filter whose windows lie above
the bounds claims more certainty than it has (over-confident); below, less (under-confident).

An associator that gates its pairings (every one but ``known``: a pairing is accepted only
below the individual gate ``c = chi2.ppf(0.99, 2)``) truncates each pairing's NIS: a 2-dof
chi-square truncated at c has mean ``2 - c q / (1 - q)``, ``q = exp(-c/2)`` (1.907 at the 0.99
gate: 0.953 per degree of freedom, not 1). With ``gate=c`` the bounds are those of a sum of
truncated 2-dof terms, a gamma distribution matched to its mean and variance
(:func:`nis_bounds`; without a gate it is the exact chi-square).

Each pairing's own NIS (2 degrees of freedom, with its 2x2 block of S) is reported as the
fraction above ``chi2.ppf(0.975, 2)`` and below ``chi2.ppf(0.025, 2)`` (2.5 % each expected
without a gate; above: ``(0.025 - 0.01) / 0.99 = 1.5 %`` at the 0.99 gate); the pairings of one
scan share the pose error, so their sum is not chi-square and gets no bounds.

Noise calibration (:func:`calibrate_noise`): the scale factors ``(a, b)`` of the control
covariance Q and of the measurement covariance R that maximise the likelihood of the innovation
sequence, ``-1/2 sum_k (log det S_k + nu_k' S_k^-1 nu_k)``, where every ``S_k`` and ``nu_k`` come
from re-running the filter over the log with ``a Q`` and ``b R`` and the log's association
decisions held fixed. It is maximised over ``(log a, log b)`` by Nelder-Mead; the uncertainty is
the inverse of the observed information (the Hessian of the negative log-likelihood in
``(log a, log b)``, by central differences), reported as a 95 % interval of each factor.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from slam.association.apply import apply_association
from slam.association.base import AssociationResult, Scan
from slam.ekf import EkfSlam, JacobianPolicy
from slam.errors import SlamError
from slam.evaluation.nis import (  # noqa: F401 (their home until the split: re-exported)
    CONFIDENCE,
    DEFAULT_WINDOW_S,
    PAIR_NIS_HIGH,
    PAIR_NIS_LOW,
    WARN_FRACTION,
    expected_nis_per_dof,
    nis_bounds,
    truncated_pair_moments,
)
from slam.models.motion import BicycleModel
from slam.models.observation import RangeBearingModel
from slam.sim.simulate import SimRun
from slam.stats import chi2_ppf


@dataclass(frozen=True)
class NisWindows:
    """One run's NIS over consecutive time windows. Arrays are per window (W,): the start time,
    the NIS summed over the window's updates, their degrees of freedom, the mean per degree of
    freedom and its bounds (NaN for a window without an update); ``gate`` the pairings'
    individual gate the bounds assume (None: not gated)."""

    window_s: float
    gate: float | None
    t_start_s: np.ndarray
    nis_sum: np.ndarray
    dof: np.ndarray
    per_dof: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    def fractions(self) -> tuple[float, float, float]:
        """(inside, above, below) over the windows that have an update."""
        ok = self.dof > 0
        if not np.any(ok):
            return math.nan, math.nan, math.nan
        above = float(np.mean(self.per_dof[ok] > self.upper[ok]))
        below = float(np.mean(self.per_dof[ok] < self.lower[ok]))
        return 1.0 - above - below, above, below


def nis_windows(
    nis: np.ndarray,
    dof: np.ndarray,
    times_s: np.ndarray,
    window_s: float = DEFAULT_WINDOW_S,
    gate: float | None = None,
) -> NisWindows:
    """Windows of ``window_s`` seconds from ``times_s[0]``: the NIS of the updates in each
    (``nis`` (K,), NaN for a scan without an update; ``dof`` (K,), 0 there), with the bounds
    of pairings gated at ``gate`` (None: not gated)."""
    if not (math.isfinite(window_s) and window_s > 0.0):
        raise SlamError(f"window_s must be > 0, got {window_s}")
    nis = np.asarray(nis, dtype=float)
    dof = np.asarray(dof, dtype=np.int64)
    t = np.asarray(times_s, dtype=float)
    if not nis.shape == dof.shape == t.shape:
        raise SlamError(f"nis, dof and times differ in shape: {nis.shape}, {dof.shape}, {t.shape}")
    if t.size == 0:
        e = np.zeros(0)
        return NisWindows(window_s, gate, e, e, np.zeros(0, np.int64), e, e, e)
    idx = np.floor((t - t[0]) / window_s).astype(np.int64)
    n_win = int(idx[-1]) + 1 if idx.size else 0
    used = (dof > 0) & np.isfinite(nis)
    nis_sum = np.bincount(idx[used], weights=nis[used], minlength=n_win)
    dof_sum = np.bincount(idx[used], weights=dof[used], minlength=n_win).astype(np.int64)
    with np.errstate(invalid="ignore", divide="ignore"):
        per_dof = np.where(dof_sum > 0, nis_sum / np.maximum(dof_sum, 1), np.nan)
    lo, hi = nis_bounds(dof_sum, gate=gate)
    return NisWindows(
        window_s, gate, t[0] + window_s * np.arange(n_win), nis_sum, dof_sum, per_dof, lo, hi
    )


@dataclass(frozen=True)
class NisVerdict:
    """What the NIS of one log says. ``per_dof``: the whole log's NIS per degree of freedom
    (``expected``, 1 without a gate, when consistent) with the bounds of its total ``dof``
    (tight: a long log detects a few percent); the windows' fractions inside,
    above and below their bounds; ``verdict``: ``"consistent"``, ``"over-confident"`` or
    ``"under-confident"`` (more than :data:`WARN_FRACTION` of the windows on that side),
    ``"no updates"``."""

    per_dof: float
    expected: float
    dof: int
    lower: float
    upper: float
    windows_inside: float
    windows_above: float
    windows_below: float
    verdict: str

    @property
    def warning(self) -> str | None:
        """One line for a report when the filter is not consistent, else None."""
        if self.verdict in ("consistent", "no updates"):
            return None
        side = self.windows_above if self.verdict == "over-confident" else self.windows_below
        where = "above" if self.verdict == "over-confident" else "below"
        return (
            f"NIS says {self.verdict}: {100 * side:.0f} % of the windows {where} the 95 % "
            f"bounds (2.5 % expected), NIS per dof {self.per_dof:.3f} "
            f"(consistent: {self.expected:.3f}, bounds [{self.lower:.3f}, {self.upper:.3f}])"
        )


def nis_verdict(windows: NisWindows, warn_fraction: float = WARN_FRACTION) -> NisVerdict:
    """The verdict of one log's windows (or of several runs' windows concatenated)."""
    dof = int(np.sum(windows.dof))
    expected = expected_nis_per_dof(windows.gate)
    if dof == 0:
        return NisVerdict(math.nan, expected, 0, math.nan, math.nan, math.nan, math.nan,
                          math.nan, "no updates")
    per_dof = float(np.sum(windows.nis_sum) / dof)
    lo, hi = (float(v) for v in nis_bounds(dof, gate=windows.gate))
    inside, above, below = windows.fractions()
    if above > warn_fraction and above >= below:
        verdict = "over-confident"
    elif below > warn_fraction:
        verdict = "under-confident"
    else:
        verdict = "consistent"
    return NisVerdict(per_dof, expected, dof, lo, hi, inside, above, below, verdict)


def concat_windows(parts: Sequence[NisWindows]) -> NisWindows:
    """Several runs' windows as one set (for the fractions over all runs of a cell)."""
    if not parts:
        raise SlamError("no windows to concatenate")
    cat = [np.concatenate([getattr(p, f) for p in parts]) for f in
           ("t_start_s", "nis_sum", "dof", "per_dof", "lower", "upper")]
    return NisWindows(parts[0].window_s, parts[0].gate, *cat)


def monte_carlo_nis(
    nis: np.ndarray, dof: np.ndarray, gate: float | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per scan step over R runs (``nis``, ``dof`` (R, K)): the NIS per degree of freedom
    summed over the runs, ``sum_r nis / sum_r dof`` (K,), and its bounds (K,) each (pairings
    gated at ``gate``)."""
    nis = np.asarray(nis, dtype=float)
    dof = np.asarray(dof, dtype=np.int64)
    used = (dof > 0) & np.isfinite(nis)
    s = np.where(used, nis, 0.0).sum(axis=0)
    d = np.where(used, dof, 0).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        per_dof = np.where(d > 0, s / np.maximum(d, 1), np.nan)
    lo, hi = nis_bounds(d, gate=gate)
    return per_dof, lo, hi


# ---- noise calibration -------------------------------------------------------------------
@dataclass(frozen=True)
class InnovationTotals:
    """What the likelihood of an innovation sequence needs: ``sum_k nu_k' S_k^-1 nu_k``,
    ``sum_k log det S_k`` and the total degrees of freedom; ``failed`` when the filter broke
    (S not positive definite) on the way."""

    nis_sum: float
    logdet_sum: float
    dof: int
    failed: bool = False

    def neg_log_likelihood(self) -> float:
        """``1/2 (sum log det S + sum NIS + dof log 2 pi)``; inf for a failed replay."""
        if self.failed:
            return math.inf
        return 0.5 * (self.logdet_sum + self.nis_sum + self.dof * math.log(2.0 * math.pi))


#: ``replay(control_cov_scale, sensor_cov_scale)``: the innovation totals of the log re-run
#: with those noise scales (and the log's association decisions)
Replay = Callable[[float, float], InnovationTotals]


@dataclass(frozen=True)
class NoiseCalibration:
    """The maximum-likelihood noise scales and their uncertainty (module docstring).

    ``control_cov_scale``, ``sensor_cov_scale``: multiply the Q and R the log was run with;
    ``*_interval``: 95 % intervals (from the observed information in log scale);
    ``log_sd``: standard deviations of (log a, log b); ``nis_per_dof_before`` / ``_after``:
    the log's NIS per dof with the given noise and with the suggested one; ``evaluations``:
    replays run."""

    control_cov_scale: float
    sensor_cov_scale: float
    control_cov_interval: tuple[float, float]
    sensor_cov_interval: tuple[float, float]
    log_sd: tuple[float, float]
    correlation: float
    nis_per_dof_before: float
    nis_per_dof_after: float
    dof: int
    evaluations: int

    def config(self) -> dict[str, float]:
        """The suggestion as settings (``[filter_noise]`` of a config file)."""
        return {
            "control_cov_scale": round(self.control_cov_scale, 4),
            "sensor_cov_scale": round(self.sensor_cov_scale, 4),
        }

    def toml(self) -> str:
        """The ``[filter_noise]`` table, with the intervals as comments."""
        c = self.config()
        lo_q, hi_q = self.control_cov_interval
        lo_r, hi_r = self.sensor_cov_interval
        return (
            "# maximum-likelihood noise scales from the innovations "
            f"({self.dof} degrees of freedom); NIS per dof {self.nis_per_dof_before:.3f} "
            f"before, {self.nis_per_dof_after:.3f} after\n"
            "[filter_noise]\n"
            f"control_cov_scale = {c['control_cov_scale']}  # 95 % interval "
            f"[{lo_q:.4g}, {hi_q:.4g}]\n"
            f"sensor_cov_scale = {c['sensor_cov_scale']}  # 95 % interval "
            f"[{lo_r:.4g}, {hi_r:.4g}]\n"
        )


def calibrate_noise(
    replay: Replay,
    *,
    start: tuple[float, float] = (1.0, 1.0),
    log_step: float = 0.05,
    xatol: float = 0.01,
    max_evaluations: int = 200,
) -> NoiseCalibration:
    """Maximum-likelihood scales of Q and R for the log that ``replay`` re-runs (module
    docstring). ``start``: the first guess; ``log_step``: the central-difference step of the
    Hessian in log scale; ``xatol``: the Nelder-Mead tolerance in log scale."""
    cache: dict[tuple[float, float], InnovationTotals] = {}

    def totals(u: np.ndarray) -> InnovationTotals:
        key = (round(float(u[0]), 12), round(float(u[1]), 12))
        if key not in cache:
            cache[key] = replay(math.exp(key[0]), math.exp(key[1]))
        return cache[key]

    def nll(u: np.ndarray) -> float:
        return totals(u).neg_log_likelihood()

    u0 = np.log(np.asarray(start, dtype=float))
    base = totals(u0)
    if base.failed or base.dof == 0:
        raise SlamError("the log has no innovations to calibrate from (no update, or the "
                        "filter failed with the given noise)")
    import scipy.optimize  # here: the replay imports this module, not this function

    res = scipy.optimize.minimize(
        nll, u0, method="Nelder-Mead",
        options={"xatol": xatol, "fatol": 1e-3, "maxfev": max_evaluations,
                 "initial_simplex": u0 + np.array([[0.0, 0.0], [0.5, 0.0], [0.0, 0.5]])},
    )
    u = np.asarray(res.x, dtype=float)
    h = log_step
    f0 = nll(u)
    hess = np.empty((2, 2))
    for i in range(2):
        e = np.zeros(2)
        e[i] = h
        hess[i, i] = (nll(u + e) - 2.0 * f0 + nll(u - e)) / h**2
    e0, e1 = np.array([h, 0.0]), np.array([0.0, h])
    hess[0, 1] = hess[1, 0] = (
        nll(u + e0 + e1) - nll(u + e0 - e1) - nll(u - e0 + e1) + nll(u - e0 - e1)
    ) / (4.0 * h**2)
    try:
        cov = np.linalg.inv(hess)
        sd = np.sqrt(np.diag(cov))
        corr = float(cov[0, 1] / (sd[0] * sd[1]))
    except np.linalg.LinAlgError:
        sd, corr = np.array([math.inf, math.inf]), math.nan
    if not np.isfinite(sd).all():
        sd, corr = np.array([math.inf, math.inf]), math.nan
    z = float(chi2_ppf(CONFIDENCE, 1) ** 0.5)  # 1.96
    after = totals(u)
    return NoiseCalibration(
        control_cov_scale=math.exp(u[0]),
        sensor_cov_scale=math.exp(u[1]),
        control_cov_interval=(math.exp(u[0] - z * sd[0]), math.exp(u[0] + z * sd[0])),
        sensor_cov_interval=(math.exp(u[1] - z * sd[1]), math.exp(u[1] + z * sd[1])),
        log_sd=(float(sd[0]), float(sd[1])),
        correlation=corr,
        nis_per_dof_before=base.nis_sum / base.dof,
        nis_per_dof_after=after.nis_sum / after.dof if after.dof else math.nan,
        dof=base.dof,
        evaluations=len(cache),
    )



def replay_innovations(
    sim: SimRun,
    decisions: Sequence[AssociationResult],
    *,
    jacobians: JacobianPolicy,
    control_cov_scale: float = 1.0,
    sensor_cov_scale: float = 1.0,
) -> InnovationTotals:
    """Re-run the filter over ``sim`` with ``control_cov_scale Q`` and ``sensor_cov_scale R``,
    applying the recorded association ``decisions`` (one per scan, in order) instead of
    associating again, and total the innovations of its updates (the replay that
    :func:`calibrate_noise` maximises over). The filter is the runner's: the run's bicycle
    and range-bearing models, its initial pose covariance."""
    if len(decisions) > len(sim.scans):
        raise SlamError(f"{len(decisions)} decisions for {len(sim.scans)} scans")
    ekf = EkfSlam(sim.initial_estimate, sim.noise.initial_pose_cov,
                  BicycleModel(sim.vehicle.wheelbase_m), RangeBearingModel(), jacobians=jacobians)
    q = sim.noise.control_cov * control_cov_scale
    dt = sim.vehicle.control_dt_s
    nis_sum = logdet_sum = 0.0
    dof = 0
    step = 0
    try:
        for k, result in enumerate(decisions):
            for t in range(step, int(sim.scan_steps[k])):
                ekf.predict(sim.controls[t], q, dt)
            step = int(sim.scan_steps[k])
            scan = sim.scans[k]
            if sensor_cov_scale != 1.0:
                scan = Scan(z=scan.z, noise_cov=np.asarray(scan.noise_cov) * sensor_cov_scale,
                            true_ids=scan.true_ids, stamp_ns=scan.stamp_ns)
            apply_association(ekf, scan, result)
            if result.pairs and ekf.last_update is not None:
                nis_sum += ekf.last_update.nis
                logdet_sum += ekf.last_update.logdet
                dof += ekf.last_update.dof
    except SlamError:
        return InnovationTotals(nis_sum, logdet_sum, dof, failed=True)
    return InnovationTotals(nis_sum, logdet_sum, dof)
