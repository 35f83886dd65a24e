"""``nn``: gated nearest neighbour with Bailey's two gates, one-to-one.

Pairs are taken greedily by increasing Mahalanobis distance among those below
``CHI2_2_GATE`` (each observation and each landmark at most once); an unpaired observation
is new when it is farther than ``CHI2_2_AUGMENT`` from every predicted landmark, otherwise
it is discarded as ambiguous (Bailey's ``data_associate.m``: accept gate, augment gate).
"""

from __future__ import annotations

from typing import Unpack

from slam.association.base import AssociationResult, Scan, ScanDiagnostics
from slam.association.prediction import (
    classify_unpaired,
    gated_pairs,
    individual_compatibility,
    joint_nis,
    predict_landmarks,
)
from slam.association.settings import GatedAssociator, GateOptions
from slam.ekf import EkfSlam


class NearestNeighbourAssociator(GatedAssociator):
    """Options: the shared :class:`~slam.association.settings.GateOptions` (no ``joint_p``)."""

    name = "nn"
    takes_joint_p = False

    def __init__(self, **options: Unpack[GateOptions]) -> None:
        super().__init__(**options)

    def associate(self, ekf: EkfSlam, scan: Scan) -> AssociationResult:
        cfg = self.settings
        pred = predict_landmarks(ekf, cfg.fov, cfg.widen_sigma, scan.map_slots)
        dist = individual_compatibility(ekf, scan, pred)
        candidates = gated_pairs(dist, cfg.gate)
        used_obs: set[int] = set()
        used_col: set[int] = set()
        pairs: list[tuple[int, int]] = []
        for i, j in candidates:
            if i in used_obs or j in used_col:
                continue
            used_obs.add(i)
            used_col.add(j)
            pairs.append((i, int(pred.slots[j])))
        pairs.sort()
        new, discarded = classify_unpaired(dist, used_obs, cfg.augment_gate)
        diag = ScanDiagnostics(
            method=self.name,
            n_observations=scan.size,
            n_predicted=pred.size,
            n_candidates=len(candidates),
            joint_nis=joint_nis(ekf, scan, pairs),
        )
        return AssociationResult(pairs=pairs, new=new, discarded=discarded, diagnostics=diag)
