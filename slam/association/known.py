"""``known``: association from the ground-truth ids, the ceiling of every method.

A true id seen for the first time is new; afterwards it is paired with the slot it got.
Only this associator reads ``Scan.true_ids``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from slam.association.base import AssociationResult, Scan, ScanDiagnostics
from slam.ekf import EkfSlam
from slam.errors import SlamError
from slam.sensor import FieldOfView


class KnownAssociator:
    """Ground-truth association. Relies on :func:`slam.association.apply_association`'s
    contract: the landmarks of ``new`` get the next slots in the order of ``new``, unless told
    otherwise by :meth:`on_applied` and :meth:`on_slots_moved` (the runner's calls when it
    keeps new landmarks tentative, removes or merges landmarks). A true id whose slot is not in
    ``Scan.map_slots`` (a tentative landmark) is reported new. ``fov`` is not used."""

    name = "known"

    def __init__(self, *, seed: int = 0, fov: FieldOfView | None = None) -> None:
        self.seed = seed
        self.fov = fov
        self._slot_of: dict[int, int] = {}
        self._expected_landmarks = 0
        #: the ids promised a slot by the last scan
        self._promised: set[int] = set()
        #: True once a caller reports where new landmarks went (:meth:`on_applied`): no more
        #: promises of slots in apply_association's order
        self._told = False

    def on_applied(self, scan: Scan, result: AssociationResult, new_slots: Sequence[int]) -> None:
        """The slot each observation of ``result.new`` ended in (-1: not in the map)."""
        if scan.true_ids is None:
            return
        for i, slot in zip(result.new, new_slots, strict=True):
            tid = int(scan.true_ids[i])
            if slot >= 0:
                self._slot_of[tid] = int(slot)
            elif tid in self._promised:
                del self._slot_of[tid]  # promised a slot it did not get
        self._promised = set()
        self._told = True

    def on_slots_moved(self, mapping: np.ndarray) -> None:
        """Slots renumbered after landmarks were removed (``mapping[old]`` = new or -1)."""
        moved = {tid: int(mapping[s]) for tid, s in self._slot_of.items() if s < mapping.size}
        self._slot_of = {tid: s for tid, s in moved.items() if s >= 0}
        self._expected_landmarks = int(np.count_nonzero(mapping >= 0))

    def associate(self, ekf: EkfSlam, scan: Scan) -> AssociationResult:
        if scan.size == 0:
            return AssociationResult([], [], [], ScanDiagnostics(method=self.name))
        if scan.true_ids is None:
            raise SlamError("the known associator needs Scan.true_ids")
        if len(scan.true_ids) != scan.size:
            raise SlamError(f"{len(scan.true_ids)} true ids for {scan.size} observations")
        if not self._told and ekf.n_landmarks < self._expected_landmarks:
            raise SlamError(
                f"the map has {ekf.n_landmarks} landmarks but {self._expected_landmarks} were "
                "promised: apply every result with apply_association before the next scan"
            )
        self._expected_landmarks = ekf.n_landmarks
        eligible = None if scan.map_slots is None else set(scan.map_slots.tolist())
        pairs: list[tuple[int, int]] = []
        new: list[int] = []
        discarded: list[int] = []
        seen_in_scan: set[int] = set()
        promised: set[int] = set()
        for i, tid in enumerate(scan.true_ids):
            tid = int(tid)
            if tid in seen_in_scan:
                discarded.append(i)  # the same landmark twice in one scan: keep the first
                continue
            seen_in_scan.add(tid)
            if tid in self._slot_of:
                if eligible is None or self._slot_of[tid] in eligible:
                    pairs.append((i, self._slot_of[tid]))
                else:
                    new.append(i)  # a tentative landmark: the caller matches it
            else:
                if not self._told:
                    self._slot_of[tid] = self._expected_landmarks + len(new)
                    promised.add(tid)
                new.append(i)
        self._expected_landmarks += len(new)
        self._promised = promised
        diag = ScanDiagnostics(method=self.name, n_observations=scan.size)
        return AssociationResult(pairs=pairs, new=new, discarded=discarded, diagnostics=diag)
