"""The NIS bounds of :mod:`slam.evaluation.consistency` (its module docstring), apart from
the rest of it: ``hil replay`` writes them on ``/slam/nis`` at every scan and needs nothing
else of the consistency tools (whose imports, the simulator and the motion models, it would
load for nothing).
"""

from __future__ import annotations

import math

import numpy as np

from slam.errors import SlamError
from slam.stats import chi2_ppf, gamma_ppf

#: the two-sided confidence of every NIS bound here
CONFIDENCE = 0.95
#: a single pairing's NIS (2 dof) above / below these is outside its 95 % interval
PAIR_NIS_HIGH = float(chi2_ppf(0.975, 2))
PAIR_NIS_LOW = float(chi2_ppf(0.025, 2))
#: the default time window of the windowed NIS: 10 s (50 scans of the paper's experiment, about
#: 1200 degrees of freedom there: bounds of +-8 % around 1)
DEFAULT_WINDOW_S = 10.0
#: the verdict warns when more than this fraction of the windows is above (or below) the
#: bounds; a consistent filter has 2.5 % on each side
WARN_FRACTION = 0.10


def truncated_pair_moments(gate: float | None) -> tuple[float, float]:
    """Mean and variance of a 2-dof chi-square truncated at ``gate`` (None: not truncated,
    (2, 4)). The 2-dof chi-square is the exponential of mean 2."""
    if gate is None or not math.isfinite(gate):
        return 2.0, 4.0
    if not gate > 0.0:
        raise SlamError(f"gate must be > 0, got {gate}")
    q = math.exp(-gate / 2.0)
    mean = 2.0 - gate * q / (1.0 - q)
    second = (8.0 - q * (gate * gate + 4.0 * gate + 8.0)) / (1.0 - q)
    return mean, second - mean * mean


def expected_nis_per_dof(gate: float | None) -> float:
    """The mean NIS per degree of freedom of a consistent filter's gated pairings (1 without a
    gate; 0.953 at chi2(2, 0.99))."""
    return truncated_pair_moments(gate)[0] / 2.0


def nis_bounds(
    dof: np.ndarray | int, confidence: float = CONFIDENCE, gate: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of the mean NIS per degree of freedom of a sum with ``dof`` degrees of freedom
    (NaN where ``dof`` is 0): without a gate ``chi2.ppf([(1 - c)/2, (1 + c)/2], dof) / dof``;
    with ``gate``, a sum of ``dof / 2`` pairings each truncated at it (the gamma distribution
    of that mean and variance; the chi-square itself when not truncated)."""
    d = np.asarray(dof, dtype=float)
    a = (1.0 - confidence) / 2.0
    mean, var = truncated_pair_moments(gate)
    pairs = np.maximum(d, 1.0) / 2.0
    shape = pairs * mean * mean / var
    scale = var / mean
    with np.errstate(invalid="ignore", divide="ignore"):
        lo = np.where(d > 0, gamma_ppf(a, shape, scale) / np.maximum(d, 1), np.nan)
        hi = np.where(d > 0, gamma_ppf(1.0 - a, shape, scale) / np.maximum(d, 1), np.nan)
    return lo, hi
