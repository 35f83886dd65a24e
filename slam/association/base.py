"""The one interface every data associator implements, and what it returns.

An associator looks at the filter (read-only) and one scan of observations and decides, for
each observation, one of: paired with a map landmark, a new landmark, or discarded (ambiguous).
The filter update and augmentation are done by the caller with the result.

Observation ids (``Scan.true_ids``) are ground truth for scoring; only the ``known``
associator may read them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

if TYPE_CHECKING:
    from slam.ekf import EkfSlam


@dataclass(frozen=True)
class Scan:
    """One scan of observations.

    ``z``: (m, 2) measurements in the observation model's space (range_m, bearing_rad for
    range-bearing; x_m, y_m in the robot frame for Cartesian points).
    ``noise_cov``: (2, 2) shared or (m, 2, 2) per-observation measurement noise covariance.
    ``true_ids``: ground-truth landmark ids, for ``known`` and for scoring only.
    """

    z: np.ndarray
    noise_cov: np.ndarray
    true_ids: tuple[int, ...] | None = None
    stamp_ns: int = 0

    @property
    def size(self) -> int:
        return int(self.z.shape[0])

    def cov(self, i: int) -> np.ndarray:
        """Noise covariance of observation ``i`` (2, 2)."""
        return self.noise_cov if self.noise_cov.ndim == 2 else self.noise_cov[i]


@dataclass
class ScanDiagnostics:
    """Per-scan diagnostics. ``time_s`` is filled by the caller (timing is not algorithm)."""

    method: str
    n_observations: int = 0
    n_predicted: int = 0
    n_candidates: int = 0  # total individually compatible (observation, landmark) pairs
    joint_nis: float = 0.0
    fallbacks: list[str] = field(default_factory=list)
    time_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass
class AssociationResult:
    """``pairs``: (observation index, landmark slot in the map). Every observation index
    appears exactly once in ``pairs``, ``new`` or ``discarded``; a landmark slot at most once."""

    pairs: list[tuple[int, int]]
    new: list[int]
    discarded: list[int]
    diagnostics: ScanDiagnostics

    def check(self, n_observations: int) -> None:
        """Raise ``ValueError`` if the partition or one-to-one rule is broken."""
        obs = [i for i, _ in self.pairs] + list(self.new) + list(self.discarded)
        if sorted(obs) != list(range(n_observations)):
            raise ValueError(f"observations not partitioned: {sorted(obs)}")
        slots = [j for _, j in self.pairs]
        if len(set(slots)) != len(slots):
            raise ValueError(f"landmark used twice: {slots}")


class Associator(Protocol):
    """``associate`` must not modify the filter."""

    name: str

    def associate(self, ekf: EkfSlam, scan: Scan) -> AssociationResult: ...
