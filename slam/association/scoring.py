"""Association scoring against the true ids, per observation and per scan."""

from __future__ import annotations

from collections import Counter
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
    A scan is exactly right when every observation is ``tp`` or ``tn``. A negative true id is
    an unlabelled observation: it is not scored (:attr:`unscored`), and a slot made from one
    has owner -1 and is never a duplicate. Slots removed or merged by the runner leave the
    scorer through :meth:`keep`.
    """

    slot_owner: list[int] = field(default_factory=list)
    mapped: set[int] = field(default_factory=set)
    #: observations not scored (no label, or paired with a slot made from an unlabelled one)
    unscored: int = 0

    def score(self, true_ids: tuple[int, ...], result: AssociationResult) -> np.ndarray:
        """Counts (5,) in the order of :data:`OUTCOMES` for one scan, before it is applied."""
        counts = np.zeros(len(OUTCOMES), dtype=np.int64)
        for i, slot in result.pairs:
            owner = self.slot_owner[slot]
            if true_ids[i] < 0 or owner < 0:
                self.unscored += 1
                continue
            counts[0 if owner == true_ids[i] else 1] += 1
        for i in result.new:
            if true_ids[i] < 0:
                self.unscored += 1
                continue
            counts[2 if true_ids[i] in self.mapped else 4] += 1
        counts[3] += sum(1 for i in result.discarded if true_ids[i] >= 0)
        self.unscored += sum(1 for i in result.discarded if true_ids[i] < 0)
        return counts

    def commit_new(self, true_ids: tuple[int, ...], result: AssociationResult) -> None:
        """Record the owners of the slots added for ``result.new`` (in that order)."""
        self.commit_owners([int(true_ids[i]) for i in result.new])

    def commit_owners(self, owners: list[int]) -> None:
        """Record the owners of slots added at the end of the map (-1: unlabelled)."""
        for t in owners:
            self.slot_owner.append(int(t) if t >= 0 else -1)
            if t >= 0:
                self.mapped.add(int(t))

    def keep(self, mapping: np.ndarray) -> None:
        """Follow a slot map after removals (``mapping[old]`` = new slot or -1)."""
        self.slot_owner = [o for o, m in zip(self.slot_owner, mapping, strict=True) if m >= 0]
        self.mapped = {o for o in self.slot_owner if o >= 0}

    def owner(self, slot: int) -> int:
        return self.slot_owner[slot]

    @property
    def duplicates(self) -> int:
        """Map slots beyond one per true landmark."""
        return duplicates_of([o for o in self.slot_owner if o >= 0])


def duplicates_of(owners: list[int] | np.ndarray) -> int:
    """Slots beyond one per true landmark among ``owners`` (negative owners ignored)."""
    labelled = [int(o) for o in owners if o >= 0]
    return sum(n - 1 for n in Counter(labelled).values())
