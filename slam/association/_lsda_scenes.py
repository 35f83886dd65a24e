"""One-shot association scenes (docs/slam_association.md section 8): a known map, a pose error,
one scan.

Used by the associator tests and ``benchmarks/bench_association.py``. A scene is a filter
whose map is the truth plus a small landmark error, whose pose estimate is the true pose plus
an error drawn from (or fixed against) the pose covariance the filter is told, and one scan of
range-bearing observations taken from the true pose: mapped landmarks, landmarks missing from
the map ("new") and optional clutter. What it does not model: motion, landmark-pose
cross-covariances (the map is independent of the pose), occlusion, missed detections.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from slam.association.base import AssociationResult, Scan
from slam.ekf import EkfSlam
from slam.geometry import wrap_angle
from slam.models.motion import BicycleModel
from slam.models.observation import RangeBearingModel, SensorFov

#: the paper's "low" sensor noise (docs/slam_association.md section 1): 0.1 m, 1 deg
DEFAULT_NOISE_COV = np.diag([0.1**2, math.radians(1.0) ** 2])
#: the scenes' sensor: Bailey's 30 m front half-disc
DEFAULT_FOV = SensorFov()


@dataclass(frozen=True)
class SceneTruth:
    """``slot_of_obs[i]``: the map slot observation ``i`` comes from, -1 if new or clutter."""

    pose: np.ndarray
    slot_of_obs: tuple[int, ...]

    @property
    def pairs(self) -> set[tuple[int, int]]:
        return {(i, s) for i, s in enumerate(self.slot_of_obs) if s >= 0}

    @property
    def n_mapped(self) -> int:
        return sum(1 for s in self.slot_of_obs if s >= 0)


@dataclass(frozen=True)
class SceneScore:
    """``ok`` (lenient): the pairs are exactly the true pairs (what becomes of the unpaired
    observations is not looked at). ``strict_ok``: every observation is right: each mapped one
    paired with its landmark, each unmapped (new or clutter) one declared new; a discarded
    observation is never right. ``discarded_new``: unmapped observations discarded (new
    landmarks lost); ``discarded_mapped``: mapped ones discarded; ``false_new``: mapped ones
    declared new (duplicates)."""

    ok: bool
    true_pairs: int
    false_pairs: int  # wrong landmark, or a landmark for a new or clutter observation
    missed: int  # mapped observations left unpaired
    mapped: int
    strict_ok: bool = False
    discarded_new: int = 0
    discarded_mapped: int = 0
    false_new: int = 0
    unmapped: int = 0


def score(result: AssociationResult, truth: SceneTruth) -> SceneScore:
    pairs = set(result.pairs)
    true = truth.pairs
    tp = len(pairs & true)
    fp = len(pairs - true)
    unmapped = {i for i, s in enumerate(truth.slot_of_obs) if s < 0}
    new, discarded = set(result.new), set(result.discarded)
    return SceneScore(
        ok=pairs == true,
        true_pairs=tp,
        false_pairs=fp,
        missed=truth.n_mapped - tp,
        mapped=truth.n_mapped,
        strict_ok=pairs == true and new == unmapped,
        discarded_new=len(discarded & unmapped),
        discarded_mapped=len(discarded - unmapped),
        false_new=len(new - unmapped),
        unmapped=len(unmapped),
    )


def random_landmarks(rng: np.random.Generator, n: int = 90, side_m: float = 120.0) -> np.ndarray:
    """``n`` landmarks uniform in a square of ``side_m`` centred on the origin."""
    return rng.uniform(-side_m / 2, side_m / 2, size=(n, 2))


def make_scene(
    rng: np.random.Generator,
    *,
    landmarks: np.ndarray | None = None,
    pose_sigma_m: float = 0.1,
    heading_sigma_rad: float = math.radians(1.0),
    pose_error: np.ndarray | None = None,
    unmapped_fraction: float = 0.2,
    n_clutter: int = 0,
    landmark_sigma_m: float = 0.05,
    noise_cov: np.ndarray = DEFAULT_NOISE_COV,
    fov: SensorFov = DEFAULT_FOV,
    true_pose: np.ndarray | None = None,
    max_observations: int | None = None,
) -> tuple[EkfSlam, Scan, SceneTruth]:
    """A filter, one scan (``true_ids=None``) and the truth.

    ``pose_error`` (3,) fixes estimate - truth; otherwise it is drawn from the pose covariance
    ``diag(pose_sigma_m^2, pose_sigma_m^2, heading_sigma_rad^2)`` that the filter is given.
    ``max_observations`` keeps the nearest visible landmarks only (before clutter).
    """
    lms = random_landmarks(rng) if landmarks is None else np.asarray(landmarks, dtype=float)
    pose = (
        np.array([0.0, 0.0, rng.uniform(-math.pi, math.pi)])
        if true_pose is None
        else (np.asarray(true_pose, dtype=float))
    )
    pose_cov = np.diag([pose_sigma_m**2, pose_sigma_m**2, heading_sigma_rad**2])
    if pose_error is None:
        error = rng.multivariate_normal(np.zeros(3), pose_cov)
    else:
        error = np.asarray(pose_error, dtype=float)
    estimate = pose + error
    estimate[2] = wrap_angle(float(estimate[2]))

    c, s = math.cos(pose[2]), math.sin(pose[2])
    d = lms - pose[:2]
    robot = np.column_stack((c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]))
    visible = np.flatnonzero(fov.contains(robot))
    if max_observations is not None and visible.size > max_observations:
        near = np.argsort(np.hypot(robot[visible, 0], robot[visible, 1]), kind="stable")
        visible = visible[np.sort(near[:max_observations])]
    mapped = rng.random(lms.shape[0]) >= unmapped_fraction
    map_ids = np.flatnonzero(mapped)
    slot_of_lm = {int(lm): slot for slot, lm in enumerate(map_ids)}

    model = RangeBearingModel()
    ekf = EkfSlam(estimate, pose_cov, BicycleModel(4.0), model)
    lm_est = lms[map_ids] + rng.normal(0.0, landmark_sigma_m, size=(map_ids.size, 2))
    n = 3 + 2 * map_ids.size
    p = np.zeros((n, n))
    p[:3, :3] = pose_cov
    p[3:, 3:] = np.eye(2 * map_ids.size) * landmark_sigma_m**2
    ekf.x = np.concatenate((estimate, lm_est.reshape(-1)))
    ekf.P = p
    ekf.reset_linearisation()  # the state was set by hand: linearise at it

    z_true, _, _ = (
        model.predict_batch(pose, lms[visible]) if visible.size else (np.zeros((0, 2)), None, None)
    )
    slots = [slot_of_lm.get(int(lm), -1) for lm in visible]
    if n_clutter:
        r_cl = fov.max_range_m * np.sqrt(rng.random(n_clutter))
        half = math.pi / 2 if fov.front_half_plane else math.pi
        b_cl = rng.uniform(-half, half, n_clutter)
        z_true = np.vstack((z_true, np.column_stack((r_cl, b_cl))))
        slots += [-1] * n_clutter
    z = z_true + rng.multivariate_normal(np.zeros(2), noise_cov, size=z_true.shape[0])
    z[:, 1] = wrap_angle(z[:, 1])
    perm = rng.permutation(z.shape[0])
    scan = Scan(z=z[perm], noise_cov=noise_cov.copy(), true_ids=None)
    truth = SceneTruth(pose=pose, slot_of_obs=tuple(int(slots[k]) for k in perm))
    return ekf, scan, truth
