"""Association scoring against the true ids, per observation and per scan."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from slam.association.base import AssociationResult

#: the outcome of one observation
OUTCOMES = ("tp", "fp", "false_new", "discarded", "tn")


@dataclass
class AssociationScorer:
    """Tracks which true landmark each map slot was created from and scores each scan.

    Per observation with true id t:
    - paired with a slot made from t: ``tp``; with any other slot: ``fp`` (a wrong landmark, or
      a landmark for an observation of a landmark not yet mapped);
    - new although t is already mapped: ``false_new`` (a duplicate landmark); new and not yet
      mapped: ``tn``;
    - discarded: ``discarded``.
    A scan is exactly right when every observation is ``tp`` or ``tn``.
    """

    slot_owner: list[int] = field(default_factory=list)
    mapped: set[int] = field(default_factory=set)

    def score(self, true_ids: tuple[int, ...], result: AssociationResult) -> np.ndarray:
        """Counts (5,) in the order of :data:`OUTCOMES` for one scan, before it is applied."""
        counts = np.zeros(len(OUTCOMES), dtype=np.int64)
        for i, slot in result.pairs:
            counts[0 if self.slot_owner[slot] == true_ids[i] else 1] += 1
        for i in result.new:
            counts[2 if true_ids[i] in self.mapped else 4] += 1
        counts[3] += len(result.discarded)
        return counts

    def commit_new(self, true_ids: tuple[int, ...], result: AssociationResult) -> None:
        """Record the owners of the slots added for ``result.new`` (in that order)."""
        for i in result.new:
            self.slot_owner.append(int(true_ids[i]))
            self.mapped.add(int(true_ids[i]))

    @property
    def duplicates(self) -> int:
        """Map slots beyond one per true landmark."""
        return len(self.slot_owner) - len(set(self.slot_owner))
