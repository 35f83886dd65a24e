"""Landmark management: tentative landmarks, removal by a quality counter, merging duplicates
(docs/slam.md, "Landmark management").

- **Tentative landmarks.** An observation the associator declares new becomes a tentative
  landmark: it is added to the filter (so that its later observations are fused with all
  cross-covariances) but takes no part in association against the map (the associator sees
  only confirmed slots, ``Scan.map_slots``). The observations it declares new are then
  associated by the same associator against the tentative landmarks only (its own gates and
  method; what it pairs goes to that tentative landmark, what it discards is discarded); a
  tentative landmark seen ``confirm_hits`` times (its first sighting included) within
  ``confirm_window`` decisions of its first is confirmed, one that is not is removed.
- **Quality counter.** A confirmed landmark predicted inside the field of view shrunk by
  ``visible_margin_sigma`` sigmas (clearly in view) and not paired counts a miss; a pairing
  resets the count. ``remove_misses`` consecutive misses remove it (0: never; without a field
  of view nothing is ever predicted visible).
- **Duplicates.** After each decision, two confirmed landmarks in view, not both paired in it
  (two observations of one scan are two points), whose difference ``d = l_a - l_b`` has
  ``d' C^-1 d < chi2(2, merge_p)`` with ``C = P_aa + P_bb - P_ab - P_ba`` are one point, if
  their difference is also well known, ``sqrt(lambda_max(C)) <= merge_max_sigma_m`` (two
  poorly known landmarks are compatible with one point without being one: on MRCLAM and in
  the simulator every merge without this condition joined two different landmarks): the
  filter is conditioned on ``l_a = l_b`` and the younger is removed
  (:meth:`slam.ekf.EkfSlam.merge_landmarks`), nearest pairs first (``merge_p=None``: never).

The bookkeeping per slot (:class:`LandmarkBook`) moves with the filter's slots: every removal
returns the map from old to new slots and the book, the scorer and any stateful associator
follow it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from slam.errors import SlamError


class ManagementSettingsError(SlamError, ValueError):
    """A landmark-management setting out of its range."""


@dataclass(frozen=True, kw_only=True)
class LandmarkManagement:
    """The settings of landmark management (module docstring); the defaults were chosen on
    the paper's experiment (docs/results.md, "Landmark management"): ``confirm_window`` is in
    decisions (5 = 1 s of the simulator's 5 Hz sensor); merging is off by default (every merge
    measured joined two different landmarks)."""

    confirm_hits: int = 2
    confirm_window: int = 5
    remove_misses: int = 5
    visible_margin_sigma: float = 3.0
    merge_p: float | None = None
    merge_max_sigma_m: float = 0.3

    def __post_init__(self) -> None:
        if self.confirm_hits < 1:
            raise ManagementSettingsError(f"confirm_hits must be >= 1, got {self.confirm_hits}")
        if self.confirm_window < self.confirm_hits:
            raise ManagementSettingsError(
                f"confirm_window ({self.confirm_window}) must be >= confirm_hits "
                f"({self.confirm_hits}) decisions"
            )
        if self.remove_misses < 0:
            raise ManagementSettingsError(f"remove_misses must be >= 0, got {self.remove_misses}")
        if self.merge_p is not None and not 0.0 < float(self.merge_p) < 1.0:
            raise ManagementSettingsError(
                f"merge_p must be a probability in (0, 1), got {self.merge_p}"
            )
        if not (math.isfinite(self.merge_max_sigma_m) and self.merge_max_sigma_m > 0.0):
            raise ManagementSettingsError(
                f"merge_max_sigma_m must be finite and > 0, got {self.merge_max_sigma_m}"
            )
        if not (math.isfinite(self.visible_margin_sigma) and self.visible_margin_sigma >= 0.0):
            raise ManagementSettingsError(
                f"visible_margin_sigma must be finite and >= 0, got {self.visible_margin_sigma}"
            )


class LandmarkBook:
    """Per-slot bookkeeping, aligned with the filter's landmark slots: the stable landmark id,
    whether it is confirmed, its sightings, the decision of its first sighting and its
    consecutive misses."""

    def __init__(self) -> None:
        self.ids = np.zeros(0, dtype=np.int64)
        self.confirmed = np.zeros(0, dtype=bool)
        self.hits = np.zeros(0, dtype=np.int64)
        self.first_decision = np.zeros(0, dtype=np.int64)
        self.misses = np.zeros(0, dtype=np.int64)
        self._next_id = 0

    def __len__(self) -> int:
        return int(self.ids.size)

    def add(self, n: int, decision: int, confirmed: bool) -> np.ndarray:
        """Append ``n`` slots with fresh ids; returns the ids."""
        if n == 0:  # most decisions add none: the arrays stay as they are
            return np.zeros(0, dtype=np.int64)
        ids = np.arange(self._next_id, self._next_id + n, dtype=np.int64)
        self._next_id += n
        self.ids = np.concatenate((self.ids, ids))
        self.confirmed = np.concatenate((self.confirmed, np.full(n, confirmed)))
        self.hits = np.concatenate((self.hits, np.ones(n, dtype=np.int64)))
        self.first_decision = np.concatenate(
            (self.first_decision, np.full(n, decision, dtype=np.int64))
        )
        self.misses = np.concatenate((self.misses, np.zeros(n, dtype=np.int64)))
        return ids

    def keep(self, mapping: np.ndarray) -> None:
        """Follow a slot map (old slot -> new slot, -1 removed)."""
        kept = mapping >= 0
        for name in ("ids", "confirmed", "hits", "first_decision", "misses"):
            setattr(self, name, getattr(self, name)[kept])

    def confirmed_slots(self) -> np.ndarray:
        return np.flatnonzero(self.confirmed).astype(np.intp)

    def tentative_slots(self) -> np.ndarray:
        return np.flatnonzero(~self.confirmed).astype(np.intp)
