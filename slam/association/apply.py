"""Apply an association to the filter: batch update with the pairs, then augment the new."""

from __future__ import annotations

import numpy as np

from slam.association.base import AssociationResult, Scan
from slam.association.prediction import scan_noise
from slam.ekf import EkfSlam


def apply_association(ekf: EkfSlam, scan: Scan, result: AssociationResult) -> list[int]:
    """Update ``ekf`` with ``result.pairs``, then add ``result.new`` in that order.

    Returns the slots of the new landmarks: ``n_landmarks`` before the call, plus 0, 1, ...
    in the order of ``result.new`` (associators such as ``known`` rely on this order).
    """
    result.check(scan.size)
    z = np.asarray(scan.z, dtype=float)
    r = scan_noise(scan)
    if result.pairs:
        obs = [i for i, _ in result.pairs]
        ekf.update(z[obs], r[obs], [j for _, j in result.pairs])
    if not result.new:
        return []
    return ekf.augment(z[list(result.new)], r[list(result.new)])
