"""``nn``: gated nearest neighbour with Bailey's two gates, one-to-one.

Pairs are taken greedily by increasing Mahalanobis distance among those below
``CHI2_2_GATE`` (each observation and each landmark at most once); an unpaired observation
is new when it is farther than ``CHI2_2_AUGMENT`` from every predicted landmark, otherwise
it is discarded as ambiguous (Bailey's ``data_associate.m``: accept gate, augment gate).
"""

from __future__ import annotations

from slam.association.base import AssociationResult, Scan, ScanDiagnostics
from slam.association.prediction import (
    CHI2_2_AUGMENT,
    CHI2_2_GATE,
    classify_unpaired,
    gated_pairs,
    individual_compatibility,
    joint_nis,
    predict_landmarks,
)
from slam.ekf import EkfSlam
from slam.models.observation import SensorFov


class NearestNeighbourAssociator:
    name = "nn"

    def __init__(
        self,
        *,
        seed: int = 0,
        fov: SensorFov | None = None,
        gate: float = CHI2_2_GATE,
        augment_gate: float = CHI2_2_AUGMENT,
        widen_sigma: float = 3.0,
    ) -> None:
        self.seed = seed
        self.fov = SensorFov() if fov is None else fov
        self.gate = gate
        self.augment_gate = augment_gate
        self.widen_sigma = widen_sigma

    def associate(self, ekf: EkfSlam, scan: Scan) -> AssociationResult:
        pred = predict_landmarks(ekf, self.fov, self.widen_sigma)
        dist = individual_compatibility(ekf, scan, pred)
        candidates = gated_pairs(dist, self.gate)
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
        new, discarded = classify_unpaired(dist, used_obs, self.augment_gate)
        diag = ScanDiagnostics(
            method=self.name,
            n_observations=scan.size,
            n_predicted=pred.size,
            n_candidates=len(candidates),
            joint_nis=joint_nis(ekf, scan, pairs),
        )
        return AssociationResult(pairs=pairs, new=new, discarded=discarded, diagnostics=diag)
