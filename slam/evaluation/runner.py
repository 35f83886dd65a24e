"""One SLAM run of one association method over one simulated run: the simulator's stream
(:func:`slam.sim.stream.sim_steps`) through the runner (:class:`slam.runner.SlamRunner`).

Timing (``time.perf_counter`` around ``associate()``) is measurement, not algorithm: it is kept
in ``RunResult.assoc_time_s`` apart from the estimates, which are bit-reproducible.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from slam.association import make_associator
from slam.association.base import AssociationResult, Scan
from slam.association.prediction import CHI2_2_AUGMENT, CHI2_2_GATE
from slam.association.scoring import OUTCOMES
from slam.ekf import DEFAULT_JACOBIANS, EkfSlam, JacobianPolicy, UpdateForm
from slam.errors import SlamError
from slam.evaluation.consistency import PAIR_NIS_HIGH, PAIR_NIS_LOW
from slam.evaluation.ideal import TruthLinearisedMotion, TruthLinearisedObservation
from slam.evaluation.metrics import map_errors, pose_nees
from slam.models.motion import BicycleModel
from slam.models.observation import RangeBearingModel, SensorFov
from slam.runner import (
    AssociatorCrash,
    LandmarkManagement,
    MotionStep,
    PlannedUpdate,
    RunnerHooks,
    SlamRunner,
)
from slam.runner.window import Window
from slam.sensor import SectorFov
from slam.sim.simulate import SimRun
from slam.sim.stream import sim_steps

__all__ = ["FULL_CHECK_EVERY", "AssociatorCrash", "RunResult", "ScanCallback", "run_method"]

#: called after each scan's update with (scan index, filter, scan, association result)
ScanCallback = Callable[[int, EkfSlam, Scan, AssociationResult], None]

#: the full covariance check (a Cholesky of P) runs every this many scans and at the end
FULL_CHECK_EVERY = 100


@dataclass
class RunResult:
    """Everything one run produced. Arrays are per scan (K scans) unless said otherwise."""

    method: str
    noise: str
    run_index: int
    seed: int
    est_poses: np.ndarray  # (K, 3) after each scan's update
    pose_covs: np.ndarray  # (K, 3, 3)
    true_poses: np.ndarray  # (K, 3)
    nees: np.ndarray  # (K,), NaN after a failure
    outcomes: np.ndarray  # (K, 5) counts in the order of OUTCOMES
    n_predicted: np.ndarray  # (K,)
    final_landmarks: np.ndarray  # (N, 2)
    final_landmark_covs: np.ndarray  # (N, 2, 2)
    slot_owner: np.ndarray  # (N,) true id each slot was created from
    duplicates: int
    fallbacks: dict[str, int] = field(default_factory=dict)
    failure: str | None = None
    scans_done: int = 0
    assoc_time_s: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (K,), not reproducible
    cpu_time_s: float = 0.0  # process CPU time of the whole run, not reproducible
    jacobians: str = "standard"  # the filter's Jacobian policy (slam.ekf.JACOBIAN_POLICIES)
    # innovation statistics per scan (slam.evaluation.consistency), no truth needed:
    nis: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (K,) joint NIS, NaN if none
    nis_dof: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # (K,) 2 x pairs
    pair_nis_sum: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (K,) sum over pairs
    pair_nis_high: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # (K,)
    pair_nis_low: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # (K,)
    # pairings whose own NIS is above the pairing gate chi2(2, 0.99) / the new-landmark gate
    # chi2(2, 0.999): for `known` (every true match paired) the true matches that a gated
    # associator could not have paired / would have added again
    gate_counts: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))  # (K, 2)
    nis_gate: float | None = None  # the individual gate the pairings passed (None: known)
    counts: dict[str, int] = field(default_factory=dict)  # the runner's counts (management)

    def totals(self) -> dict[str, int]:
        return {name: int(self.outcomes[:, k].sum()) for k, name in enumerate(OUTCOMES)}

    def right_scans(self) -> int:
        """Scans whose observations were all tp or tn (among the scans done)."""
        o = self.outcomes[: self.scans_done]
        return int(np.sum((o[:, 1] == 0) & (o[:, 2] == 0) & (o[:, 3] == 0)))

    def map_error_m(self, true_landmarks: np.ndarray) -> np.ndarray:
        return map_errors(self.final_landmarks, self.slot_owner, true_landmarks)


class IdealEkfHooks(RunnerHooks):
    """Feeds the truth of ``sim`` to the truth-linearised models (the ideal EKF): the true
    pose and control of each control step, the true pose and landmarks of each update."""

    def __init__(
        self, sim: SimRun, motion: TruthLinearisedMotion, observation: TruthLinearisedObservation
    ) -> None:
        self.sim, self.motion, self.observation = sim, motion, observation

    def before_predict(self, runner: SlamRunner, step: MotionStep) -> None:
        t = runner.motion_steps
        self.motion.true_pose = self.sim.route.poses[t]
        self.motion.true_control = self.sim.route.controls[t]

    def before_apply(self, runner: SlamRunner, update: PlannedUpdate) -> None:
        ids = update.scan.true_ids
        assert ids is not None and update.true_pose is not None  # the simulator gives both
        lms = self.sim.landmarks
        self.observation.set_truth(
            update.true_pose,
            lms[[runner.scorer.owner(j) for _, j in update.pairs]],
            lms[[ids[i] for i in update.new]],
        )

    def after_apply(self, runner: SlamRunner, update: PlannedUpdate) -> None:
        self.observation.clear()


def run_method(
    sim: SimRun,
    method: str,
    *,
    seed: int = 0,
    run_index: int = 0,
    options: dict[str, Any] | None = None,
    update_form: UpdateForm = "cholesky",
    ideal_ekf: bool = False,
    on_scan: ScanCallback | None = None,
    management: LandmarkManagement | None = None,
    jacobians: JacobianPolicy | None = None,
    window: Window | None = None,
) -> RunResult:
    """Run EKF-SLAM with association ``method`` over ``sim``. A :class:`SlamError` (e.g. a
    :class:`CovarianceError`) or a broken association contract (``ValueError`` from
    ``AssociationResult.check``) or any exception from ``associate()`` (an
    :class:`AssociatorCrash`) ends the run early; it is recorded in ``failure`` and the
    remaining NEES are NaN.

    ``ideal_ekf``: linearise at the true state (:mod:`slam.evaluation.ideal`), a diagnostic;
    the result's method is then ``"<method>+ideal"``.

    ``jacobians``: the filter's Jacobian policy (:data:`slam.ekf.JACOBIAN_POLICIES`); None is
    the library default, or ``"standard"`` with ``ideal_ekf`` (whose Jacobians are the
    truth's: it cannot be combined with ``"fej"``).

    ``on_scan(k, ekf, scan, result)`` is called after scan ``k``'s update (for logging a run:
    it must not modify the filter); ``result.diagnostics.time_s`` is set by then.
    ``management``: landmark management (:class:`slam.runner.LandmarkManagement`; None: off).
    ``window``: association over windows of poses (:class:`slam.runner.window.Window`; None:
    per scan). With a camera (``sim.camera``) the field of view is its sector, in the frame of
    each scan's sensor pose.
    """
    cpu0 = time.process_time()
    if jacobians is None:
        jacobians = "standard" if ideal_ekf else DEFAULT_JACOBIANS
    if ideal_ekf and jacobians != "standard":
        raise SlamError("the ideal EKF linearises at the truth: it has no Jacobian policy "
                        f"{jacobians!r} (use 'standard')")
    vehicle, noise = sim.vehicle, sim.noise
    fov: Any = SensorFov(vehicle.max_range_m, vehicle.front_half_plane)
    if sim.camera is not None:
        fov = SectorFov(sim.camera.max_range_m, sim.camera.half_fov_rad)
    motion: Any = BicycleModel(vehicle.wheelbase_m)
    observation: Any = RangeBearingModel()
    hooks = None
    if ideal_ekf:
        motion = TruthLinearisedMotion(motion)
        observation = TruthLinearisedObservation(observation)
        hooks = IdealEkfHooks(sim, motion, observation)
    runner = SlamRunner(
        motion, observation, make_associator(method, seed=seed, fov=fov, **(options or {})),
        initial_pose=sim.initial_estimate, initial_pose_cov=noise.initial_pose_cov,
        control_cov=noise.control_cov, fov=fov,
        filter_options={"update_form": update_form, "jacobians": jacobians},
        full_check_every=FULL_CHECK_EVERY, require_true_ids=True, hooks=hooks,
        management=management, window=window,
        on_decision=None if on_scan is None
        else lambda d, ekf: on_scan(d.index, ekf, d.scan, d.result),
    )
    failure: str | None = None
    try:
        runner.run(sim_steps(sim))
    except (SlamError, ValueError) as exc:
        # a filter that lost positive definiteness, or an associator that broke its contract:
        # the run ends here and says why; the experiment goes on
        failure = f"scan {runner.n_decisions}: {type(exc).__name__}: {exc}"
    result = _run_result(sim, runner, f"{method}+ideal" if ideal_ekf else method, run_index,
                         seed, failure, time.process_time() - cpu0)
    result.jacobians = jacobians
    result.nis_gate = None if method == "known" else CHI2_2_GATE
    return result


def _run_result(
    sim: SimRun, runner: SlamRunner, method: str, run_index: int, seed: int,
    failure: str | None, cpu_s: float,
) -> RunResult:
    """The runner's log as per-scan arrays over all of ``sim``'s scans (NaN / 0 after a
    failure)."""
    log = runner.log()
    k_scans, done = len(sim.scans), runner.n_decisions
    est = np.full((k_scans, 3), np.nan)
    covs = np.full((k_scans, 3, 3), np.nan)
    outcomes = np.zeros((k_scans, len(OUTCOMES)), dtype=np.int64)
    n_pred = np.zeros(k_scans, dtype=np.int64)
    times = np.zeros(k_scans)
    nis = np.full(k_scans, np.nan)
    nis_dof = np.zeros(k_scans, dtype=np.int64)
    pair_sum = np.zeros(k_scans)
    pair_high = np.zeros(k_scans, dtype=np.int64)
    pair_low = np.zeros(k_scans, dtype=np.int64)
    gate_counts = np.zeros((k_scans, 2), dtype=np.int64)
    counts = dict(log.counts)
    if runner.window is not None:  # windows: the estimate after every scan
        done = len(runner.set_estimates)
        for k, (pose, cov) in enumerate(runner.set_estimates):
            est[k], covs[k] = pose, cov
        counts["update_time_us"] = int(round(1e6 * sum(d.update_time_s for d in log.decisions)))
    for i, d in enumerate(log.decisions):
        # per scan: decision i is scan i; windows: a decision's figures at its last scan
        k = i if runner.window is None else d.sets[-1]
        if runner.window is None:
            est[k], covs[k] = d.pose, d.pose_cov
        assert d.outcomes is not None  # require_true_ids
        outcomes[k], n_pred[k], times[k] = d.outcomes, d.n_predicted, d.time_s
        if d.joint_dof:
            pn = d.pair_nis
            nis[k], nis_dof[k] = d.joint_nis, d.joint_dof
            pair_sum[k] = float(np.sum(pn))
            pair_high[k] = int(np.sum(pn > PAIR_NIS_HIGH))
            pair_low[k] = int(np.sum(pn < PAIR_NIS_LOW))
            gate_counts[k] = (int(np.sum(pn > CHI2_2_GATE)), int(np.sum(pn > CHI2_2_AUGMENT)))
    # how often the associator ran its own method: decisions with observations and no fallback
    counts["decisions"] = len(log.decisions)
    # ... among the decisions with something to decide (an individually compatible pair)
    counts["decisions_with_observations"] = sum(
        1 for d in log.decisions if d.result.diagnostics.n_candidates
    )
    counts["decisions_own_method"] = sum(
        1 for d in log.decisions if d.result.diagnostics.n_candidates and not d.fallbacks
    )
    true_poses = sim.route.poses[sim.scan_steps]
    nees = np.full(k_scans, np.nan)
    nees[:done] = pose_nees(true_poses[:done], est[:done], covs[:done])
    owner = log.landmark_owner if log.landmark_owner is not None else np.zeros(0, np.int64)
    return RunResult(
        method=method, noise=sim.noise.name, run_index=run_index, seed=seed, est_poses=est,
        pose_covs=covs, true_poses=true_poses, nees=nees, outcomes=outcomes,
        n_predicted=n_pred, final_landmarks=log.landmarks, final_landmark_covs=log.landmark_covs,
        slot_owner=owner, duplicates=log.duplicates or 0, fallbacks=log.fallbacks,
        failure=failure, scans_done=done, assoc_time_s=times, cpu_time_s=cpu_s,
        counts=counts, nis=nis, nis_dof=nis_dof, pair_nis_sum=pair_sum,
        pair_nis_high=pair_high, pair_nis_low=pair_low, gate_counts=gate_counts,
    )
