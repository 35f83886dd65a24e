"""One SLAM run of one association method over one simulated run.

Timing (``time.perf_counter`` around ``associate()``) is measurement, not algorithm: it is kept
in ``RunResult.assoc_time_s`` apart from the estimates, which are bit-reproducible.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from slam.association import apply_association, make_associator
from slam.association.base import AssociationResult, Scan
from slam.association.prediction import CHI2_2_AUGMENT, CHI2_2_GATE
from slam.ekf import DEFAULT_JACOBIANS, EkfSlam, JacobianPolicy, UpdateForm
from slam.errors import SlamError
from slam.evaluation.consistency import PAIR_NIS_HIGH, PAIR_NIS_LOW
from slam.evaluation.ideal import TruthLinearisedMotion, TruthLinearisedObservation
from slam.evaluation.metrics import map_errors, pose_nees
from slam.evaluation.scoring import OUTCOMES, AssociationScorer
from slam.models.motion import BicycleModel
from slam.models.observation import RangeBearingModel, SensorFov
from slam.sim.simulate import SimRun


class AssociatorCrash(SlamError):
    """An associator raised an unexpected exception (recorded as the run's failure)."""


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

    def totals(self) -> dict[str, int]:
        return {name: int(self.outcomes[:, k].sum()) for k, name in enumerate(OUTCOMES)}

    def right_scans(self) -> int:
        """Scans whose observations were all tp or tn (among the scans done)."""
        o = self.outcomes[: self.scans_done]
        return int(np.sum((o[:, 1] == 0) & (o[:, 2] == 0) & (o[:, 3] == 0)))

    def map_error_m(self, true_landmarks: np.ndarray) -> np.ndarray:
        return map_errors(self.final_landmarks, self.slot_owner, true_landmarks)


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
    jacobians: JacobianPolicy | None = None,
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
    """
    cpu0 = time.process_time()
    if jacobians is None:
        jacobians = "standard" if ideal_ekf else DEFAULT_JACOBIANS
    if ideal_ekf and jacobians != "standard":
        raise SlamError("the ideal EKF linearises at the truth: it has no Jacobian policy "
                        f"{jacobians!r} (use 'standard')")
    vehicle = sim.vehicle
    noise = sim.noise
    fov = SensorFov(vehicle.max_range_m, vehicle.front_half_plane)
    assoc = make_associator(method, seed=seed, fov=fov, **(options or {}))
    motion: Any = BicycleModel(vehicle.wheelbase_m)
    observation: Any = RangeBearingModel()
    if ideal_ekf:
        motion = TruthLinearisedMotion(motion)
        observation = TruthLinearisedObservation(observation)
    ekf = EkfSlam(
        sim.initial_estimate,
        noise.initial_pose_cov,
        motion,
        observation,
        update_form=update_form,
        jacobians=jacobians,
    )
    k_scans = len(sim.scans)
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
    fallbacks: dict[str, int] = {}
    scorer = AssociationScorer()
    failure: str | None = None
    dt = vehicle.control_dt_s
    q = noise.control_cov
    step = 0
    done = 0
    try:
        for k, scan in enumerate(sim.scans):
            for t in range(step, int(sim.scan_steps[k])):
                if ideal_ekf:
                    motion.true_pose = sim.route.poses[t]
                    motion.true_control = sim.route.controls[t]
                ekf.predict(sim.controls[t], q, dt)
            step = int(sim.scan_steps[k])
            t0 = time.perf_counter()
            try:
                result = assoc.associate(ekf, scan)
            except Exception as exc:  # an associator is a plug-in: its bug ends this run only
                raise AssociatorCrash(
                    f"{method}.associate raised {type(exc).__name__}: {exc}"
                ) from exc
            times[k] = time.perf_counter() - t0
            result.diagnostics.time_s = float(times[k])
            if scan.true_ids is None:
                raise SlamError(f"scan {k} has no true ids: it cannot be scored")
            outcomes[k] = scorer.score(scan.true_ids, result)
            n_pred[k] = result.diagnostics.n_predicted
            for fb in result.diagnostics.fallbacks:
                fallbacks[fb] = fallbacks.get(fb, 0) + 1
            if ideal_ekf:
                observation.set_truth(
                    sim.route.poses[step],
                    sim.landmarks[[scorer.slot_owner[j] for _, j in result.pairs]],
                    sim.landmarks[[scan.true_ids[i] for i in result.new]],
                )
            apply_association(ekf, scan, result)
            if result.pairs and ekf.last_update is not None:
                st = ekf.last_update
                nis[k], nis_dof[k] = st.nis, st.dof
                pair_sum[k] = float(np.sum(st.pair_nis))
                pair_high[k] = int(np.sum(st.pair_nis > PAIR_NIS_HIGH))
                pair_low[k] = int(np.sum(st.pair_nis < PAIR_NIS_LOW))
                gate_counts[k] = (int(np.sum(st.pair_nis > CHI2_2_GATE)),
                                  int(np.sum(st.pair_nis > CHI2_2_AUGMENT)))
            if ideal_ekf:
                observation.clear()
            scorer.commit_new(scan.true_ids, result)
            est[k] = ekf.pose
            covs[k] = ekf.pose_cov
            done = k + 1
            if on_scan is not None:
                on_scan(k, ekf, scan, result)
            if done % FULL_CHECK_EVERY == 0 or done == k_scans:
                ekf.check_covariance()
    except (SlamError, ValueError) as exc:
        # a filter that lost positive definiteness, or an associator that broke its contract:
        # the run ends here and says why; the experiment goes on
        failure = f"scan {done}: {type(exc).__name__}: {exc}"
    true_poses = sim.route.poses[sim.scan_steps]
    nees = np.full(k_scans, np.nan)
    nees[:done] = pose_nees(true_poses[:done], est[:done], covs[:done])
    return RunResult(
        method=f"{method}+ideal" if ideal_ekf else method,
        noise=noise.name,
        run_index=run_index,
        seed=seed,
        est_poses=est,
        pose_covs=covs,
        true_poses=true_poses,
        nees=nees,
        outcomes=outcomes,
        n_predicted=n_pred,
        final_landmarks=ekf.landmarks.copy(),
        final_landmark_covs=np.array([ekf.landmark_cov(j) for j in range(ekf.n_landmarks)]).reshape(
            -1, 2, 2
        ),
        slot_owner=np.asarray(scorer.slot_owner, dtype=np.int64),
        duplicates=scorer.duplicates,
        fallbacks=fallbacks,
        failure=failure,
        scans_done=done,
        assoc_time_s=times,
        cpu_time_s=time.process_time() - cpu0,
        jacobians=jacobians,
        nis=nis,
        nis_dof=nis_dof,
        pair_nis_sum=pair_sum,
        pair_nis_high=pair_high,
        pair_nis_low=pair_low,
        gate_counts=gate_counts,
        nis_gate=None if method == "known" else CHI2_2_GATE,
    )
