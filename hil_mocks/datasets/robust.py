"""Robust spread of residuals: the median absolute deviation scaled to a Gaussian sigma."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: 1 / Phi^-1(3/4): MAD * this = sigma for Gaussian residuals
MAD_TO_SIGMA = 1.482602218505602
#: a residual farther than this many robust sigmas from the median is counted as an outlier
OUTLIER_SIGMAS = 3.0


@dataclass(frozen=True, slots=True)
class RobustStats:
    """``n`` residuals: ``median``, ``sigma`` = 1.4826 * MAD about the median, the plain
    standard deviation ``std`` (outliers included) and ``outliers``: how many lie more than
    :data:`OUTLIER_SIGMAS` sigmas from the median (0.27 % of a Gaussian sample)."""

    n: int
    median: float
    sigma: float
    std: float
    outliers: int

    @property
    def outlier_fraction(self) -> float:
        return self.outliers / self.n if self.n else math.nan


def robust_stats(residuals: np.ndarray) -> RobustStats:
    """The :class:`RobustStats` of a 1-D array of finite residuals (NaN for an empty one)."""
    e = np.asarray(residuals, dtype=float)
    if e.size == 0:
        return RobustStats(0, math.nan, math.nan, math.nan, 0)
    med = float(np.median(e))
    dev = np.abs(e - med)
    sigma = MAD_TO_SIGMA * float(np.median(dev))
    outliers = int(np.count_nonzero(dev > OUTLIER_SIGMAS * sigma)) if sigma > 0 else 0
    return RobustStats(int(e.size), med, sigma, float(np.std(e)), outliers)
