"""The one interface every data associator implements, and what it returns.

An associator looks at the filter (read-only) and one scan of observations and decides, for
each observation, one of: paired with a map landmark, a new landmark, or discarded (ambiguous).
The filter update and augmentation are done by the caller with the result.

Observation ids (``Scan.true_ids``) are ground truth for scoring; only the ``known``
associator may read them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from slam._frozen import unchecked
from slam.errors import CovarianceError, ModelError

if TYPE_CHECKING:
    from slam.ekf import EkfSlam

#: relative tolerance of the symmetry check of a measurement covariance
_NOISE_SYMMETRY_RTOL = 1e-9


def check_measurements(z: Any, where: str = "z") -> np.ndarray:
    """Measurements as a finite float array (m, 2), else :class:`ModelError` naming ``where``.

    A list of pairs is accepted; an empty sequence is zero observations, (0, 2). One
    observation of shape (2,) is refused (it is ambiguous with two scalars): pass ``[[a, b]]``.
    """
    arr = np.asarray(z, dtype=float)
    if arr.ndim == 1 and arr.size == 0:
        arr = arr.reshape(0, 2)
    if arr.ndim != 2 or arr.shape[1] != 2:
        hint = ": one observation is [[a, b]], shape (1, 2)" if arr.shape == (2,) else ""
        raise ModelError(f"{where} must have shape (m, 2), got {arr.shape}{hint}")
    bad = np.flatnonzero(~np.all(np.isfinite(arr), axis=1))
    if bad.size:
        raise ModelError(f"{where}[{int(bad[0])}] is not finite: {arr[bad[0]].tolist()}")
    return arr


def check_noise_covariances(noise_cov: Any, m: int, where: str = "noise_cov") -> np.ndarray:
    """Measurement covariances (2, 2) shared or (m, 2, 2), finite, symmetric and positive
    definite, else :class:`ModelError` (shape, finite) or :class:`CovarianceError` (not
    symmetric positive definite) naming ``where`` and the observation."""
    r = np.asarray(noise_cov, dtype=float)
    if r.shape != (2, 2) and r.shape != (m, 2, 2):
        raise ModelError(f"{where} must have shape (2, 2) or ({m}, 2, 2), got {r.shape}")
    stack = r.reshape(-1, 2, 2)
    finite = np.all(np.isfinite(stack), axis=(1, 2))
    a, b, c, d = stack[:, 0, 0], stack[:, 0, 1], stack[:, 1, 0], stack[:, 1, 1]
    scale = np.maximum(np.abs(stack).max(axis=(1, 2), initial=0.0), 1e-300)
    symmetric = np.abs(b - c) <= _NOISE_SYMMETRY_RTOL * scale
    pd = (a > 0.0) & (a * d - b * c > 0.0)
    for name, ok, exc in (
        ("is not finite", finite, ModelError),
        ("is not symmetric", symmetric, CovarianceError),
        ("is not positive definite", pd, CovarianceError),
    ):
        bad = np.flatnonzero(~ok)
        if bad.size:
            label = where if r.ndim == 2 else f"{where}[{int(bad[0])}]"
            raise exc(f"{label} {name}: {stack[bad[0]].tolist()}")
    return r


def check_true_ids(true_ids: Any, m: int, where: str = "true_ids") -> tuple[int, ...] | None:
    """Ground-truth ids as a tuple of m ints (or None), else :class:`ModelError`."""
    if true_ids is None:
        return None
    ids = tuple(int(i) for i in true_ids)
    if len(ids) != m:
        raise ModelError(f"{where} has {len(ids)} ids for {m} observations")
    return ids


@dataclass(frozen=True)
class Scan:
    """One scan of observations, checked when made.

    ``z``: (m, 2) measurements in the observation model's space (range_m, bearing_rad for
    range-bearing; x_m, y_m in the robot frame for Cartesian points); a list is accepted, an
    empty one is no observation, a NaN or a single (2,) observation is a :class:`ModelError`.
    ``noise_cov``: (2, 2) shared or (m, 2, 2) per-observation measurement noise covariance,
    symmetric positive definite (else :class:`CovarianceError` naming the observation).
    ``true_ids``: ground-truth landmark ids, for ``known`` and for scoring only.
    ``map_slots``: the landmark slots the observations may be paired with (None: every slot of
    the filter); the runner leaves its tentative landmarks out.
    """

    z: np.ndarray
    noise_cov: np.ndarray
    true_ids: tuple[int, ...] | None = None
    stamp_ns: int = 0
    map_slots: np.ndarray | None = None

    def __post_init__(self) -> None:
        z = check_measurements(self.z, "Scan.z")
        object.__setattr__(self, "z", z)
        m = z.shape[0]
        object.__setattr__(
            self, "noise_cov", check_noise_covariances(self.noise_cov, m, "Scan.noise_cov")
        )
        object.__setattr__(self, "true_ids", check_true_ids(self.true_ids, m, "Scan.true_ids"))
        object.__setattr__(self, "stamp_ns", int(self.stamp_ns))
        if self.map_slots is not None:
            slots = np.asarray(self.map_slots, dtype=np.intp).reshape(-1)
            object.__setattr__(self, "map_slots", slots)

    @classmethod
    def prechecked(cls, z: np.ndarray, noise_cov: np.ndarray, true_ids: tuple[int, ...] | None,
                   stamp_ns: int, map_slots: np.ndarray | None = None) -> Scan:
        """A scan made without the checks, from values that have passed them (the runner's
        scan of an :class:`~slam.runner.steps.ObservationSet`, or rows of one): a float
        (m, 2) ``z`` of finite values, a (2, 2) or (m, 2, 2) symmetric positive definite
        ``noise_cov``, a tuple of m ints or None, an int stamp. Anything else must use the
        constructor."""
        return unchecked(cls, z=z, noise_cov=noise_cov, true_ids=true_ids, stamp_ns=stamp_ns,
                         map_slots=None if map_slots is None
                         else np.asarray(map_slots, dtype=np.intp).reshape(-1))

    @property
    def size(self) -> int:
        return int(self.z.shape[0])

    def cov(self, i: int) -> np.ndarray:
        """Noise covariance of observation ``i`` (2, 2)."""
        return self.noise_cov if self.noise_cov.ndim == 2 else self.noise_cov[i]


#: why an associator fell back, and what it did instead (docs/slam_association.md section 2)
FALLBACK_REASONS: dict[str, str] = {
    "too_few_observations": "jcbb",  # lsda: fewer observations than a sequence needs
    "too_few_points": "jcbb",  # lsda-literal: too few observations or predictions in view
    "no_verified_hypothesis": "jcbb",  # lsda, lsda-literal: every hypothesis failed
    "weak_hypothesis": "none",  # lsda, lsda-literal: < min_pairs with an ambiguous pairing
    "node_budget": "best_so_far",  # jcbb (also as lsda's fallback): the node budget ran out
}


@dataclass(frozen=True)
class Fallback:
    """One decision an associator made other than by its own method, as counts.

    ``method`` fell back for ``reason`` (a key of :data:`FALLBACK_REASONS`) and did ``action``
    instead; ``counts`` are the numbers that decided it, e.g. ``{"observations": 2,
    "minimum": 3}`` or ``{"nodes": 10000, "budget": 10000}``. ``key`` (``"lsda.
    too_few_observations"``) is what run summaries count."""

    method: str
    reason: str
    counts: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.reason not in FALLBACK_REASONS:
            raise ValueError(f"unknown fallback reason {self.reason!r}")

    @property
    def action(self) -> str:
        return FALLBACK_REASONS[self.reason]

    @property
    def key(self) -> str:
        return f"{self.method}.{self.reason}"

    def __str__(self) -> str:
        counts = ", ".join(f"{k}={v}" for k, v in self.counts.items())
        return f"{self.key} -> {self.action}" + (f" ({counts})" if counts else "")


def count_fallbacks(fallbacks: Sequence[Fallback], into: dict[str, int]) -> None:
    """Add one to ``into[key]`` for each fallback."""
    for fb in fallbacks:
        into[fb.key] = into.get(fb.key, 0) + 1


@dataclass
class ScanDiagnostics:
    """Per-scan diagnostics. ``time_s`` is filled by the caller (timing is not algorithm)."""

    method: str
    n_observations: int = 0
    n_predicted: int = 0
    n_candidates: int = 0  # total individually compatible (observation, landmark) pairs
    joint_nis: float = 0.0
    fallbacks: list[Fallback] = field(default_factory=list)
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
    """``associate`` must not modify the filter.

    An associator that keeps per-landmark state (``known``) may also define
    ``on_applied(scan, result, new_slots)`` (the slot each ``result.new`` observation ended in,
    -1 if none) and ``on_slots_moved(mapping)`` (old slot -> new slot, -1 removed); the runner
    calls them after it applies a decision and after it removes or merges landmarks."""

    name: str

    def associate(self, ekf: EkfSlam, scan: Scan) -> AssociationResult: ...
