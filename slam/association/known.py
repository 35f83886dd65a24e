"""``known``: association from the ground-truth ids, the ceiling of every method.

A true id seen for the first time is new; afterwards it is paired with the slot it got.
Only this associator reads ``Scan.true_ids``.
"""

from __future__ import annotations

from slam.association.base import AssociationResult, Scan, ScanDiagnostics
from slam.ekf import EkfSlam
from slam.errors import SlamError
from slam.models.observation import SensorFov


class KnownAssociator:
    """Ground-truth association. Relies on :func:`slam.association.apply_association`'s
    contract: the landmarks of ``new`` get the next slots in the order of ``new``."""

    name = "known"

    def __init__(self, *, seed: int = 0, fov: SensorFov | None = None) -> None:
        self.seed = seed
        self.fov = fov
        self._slot_of: dict[int, int] = {}
        self._expected_landmarks = 0

    def associate(self, ekf: EkfSlam, scan: Scan) -> AssociationResult:
        if scan.true_ids is None:
            raise SlamError("the known associator needs Scan.true_ids")
        if len(scan.true_ids) != scan.size:
            raise SlamError(f"{len(scan.true_ids)} true ids for {scan.size} observations")
        if ekf.n_landmarks < self._expected_landmarks:
            raise SlamError(
                f"the map has {ekf.n_landmarks} landmarks but {self._expected_landmarks} were "
                "promised: apply every result with apply_association before the next scan"
            )
        self._expected_landmarks = ekf.n_landmarks
        pairs: list[tuple[int, int]] = []
        new: list[int] = []
        discarded: list[int] = []
        seen_in_scan: set[int] = set()
        for i, tid in enumerate(scan.true_ids):
            tid = int(tid)
            if tid in seen_in_scan:
                discarded.append(i)  # the same landmark twice in one scan: keep the first
                continue
            seen_in_scan.add(tid)
            if tid in self._slot_of:
                pairs.append((i, self._slot_of[tid]))
            else:
                self._slot_of[tid] = self._expected_landmarks + len(new)
                new.append(i)
        self._expected_landmarks += len(new)
        diag = ScanDiagnostics(method=self.name, n_observations=scan.size)
        return AssociationResult(pairs=pairs, new=new, discarded=discarded, diagnostics=diag)
