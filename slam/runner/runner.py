"""The SLAM runner: one entry point for any time-ordered stream of motion steps and
observation sets, with any motion model, any observation model and any associator.

The runner owns the filter (made by ``filter_factory``), the associator, the buffer of pending
observation sets and the landmark bookkeeping. Per motion step it predicts; per observation
set it decides (associates, applies, manages the landmarks) and records a :class:`Decision`.
A decision covers a tuple of observation sets (today one: the buffer is decided as soon as a
set arrives), each of which keeps its own time and the index of the pose it was taken from,
so that association over windows of poses fits in without a change of the interface.

Timing (``time.perf_counter`` around ``associate()``) is measurement, not algorithm: it goes
to ``Decision.time_s``, apart from the estimates, which depend only on the stream.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from slam.association import apply_association, make_associator
from slam.association.base import (
    AssociationResult,
    Associator,
    Fallback,
    Scan,
    ScanDiagnostics,
    count_fallbacks,
)
from slam.association.prediction import chi2_gate
from slam.association.scoring import OUTCOMES, AssociationScorer, duplicates_of
from slam.ekf import EkfSlam
from slam.errors import CovarianceError, ModelError, SlamError, StreamError, StreamOrderError
from slam.linalg import mahalanobis2
from slam.models.motion import MotionModel
from slam.models.observation import ObservationModel
from slam.runner.management import LandmarkBook, LandmarkManagement
from slam.runner.steps import MotionStep, ObservationSet, Step, check_control_covariance
from slam.runner.window import (
    Window,
    WindowFov,
    WindowState,
    clone_update,
    compensate,
    fuse_groups,
    group_points,
    mounted,
    sensor_in_frame,
    sweep_turned,
    view_at_oldest_clone,
    window_full,
)
from slam.sensor import FieldOfView, MountedObservation, check_mount, sensor_points


class AssociatorCrash(SlamError):
    """An associator raised an unexpected exception (recorded as the run's failure)."""


@dataclass(frozen=True)
class PendingSet:
    """An observation set waiting for its decision: ``index`` in the stream's sets, and
    ``motion_index``, the number of motion steps applied before it (the pose it was taken
    from)."""

    index: int
    obs: ObservationSet
    motion_index: int


@dataclass(frozen=True)
class PlannedUpdate:
    """What a decision is about to apply (given to :meth:`RunnerHooks.before_apply`):
    ``pairs`` (scan index, slot), ``new`` scan indices, in the filter's current slots."""

    index: int
    scan: Scan
    pairs: list[tuple[int, int]]
    new: list[int]
    true_pose: np.ndarray | None


class RunnerHooks:
    """Callbacks around the filter steps, for diagnostics that need the truth (the ideal EKF
    of :mod:`slam.evaluation.ideal`). Every method is a no-op here."""

    def before_predict(self, runner: SlamRunner, step: MotionStep) -> None:
        """Before the prediction with ``step``."""

    def before_apply(self, runner: SlamRunner, update: PlannedUpdate) -> None:
        """After the association, before the update and augmentation."""

    def after_apply(self, runner: SlamRunner, update: PlannedUpdate) -> None:
        """Right after the update and augmentation (before landmark management)."""


@dataclass
class Decision:
    """One association decision and its update.

    ``sets``: the stream indices of the observation sets it covers; observations are named by
    ``(set position in sets, index in the set)`` in ``obs_refs`` and, for the usual one-set
    decision, by their index in the set in ``pairs`` / ``new`` / ``discarded``.
    ``scan`` and ``result``: the associator's input and answer (slots at decision time;
    moving objects left out). ``pairs``: (observation index in the set, landmark id) of every
    accepted pairing, tentative landmarks included; ``new`` / ``new_ids``: the observations
    that became landmarks and their ids; ``pair_nis`` (k,): each pairing's NIS (2 dof) and
    ``joint_nis`` with ``joint_dof`` (= 2k) of the joint update, before it was applied;
    ``outcomes`` (5,) in the order of :data:`OUTCOMES` when the set has true ids.
    """

    index: int
    stamp_ns: int
    sets: tuple[int, ...]
    motion_index: int
    scan: Scan
    result: AssociationResult
    obs_refs: tuple[tuple[int, int], ...]
    pairs: list[tuple[int, int]]
    new: list[int]
    new_ids: list[int]
    discarded: list[int]
    excluded_moving: int
    pose: np.ndarray
    pose_cov: np.ndarray
    pair_nis: np.ndarray
    joint_nis: float
    joint_dof: int
    true_pose: np.ndarray | None = None
    outcomes: np.ndarray | None = None
    tentative_pairs: int = 0
    confirmed_ids: list[int] = field(default_factory=list)
    removed: list[tuple[int, str]] = field(default_factory=list)
    merged: list[tuple[int, int]] = field(default_factory=list)
    time_s: float = 0.0
    #: measured time of the update of a window decision (the clones' update), else 0
    update_time_s: float = 0.0
    #: True for a decision over a window (``_decide_window``): then ``pairs`` / ``new`` /
    #: ``discarded`` index ``obs_refs`` (the window's observations), not one set
    windowed: bool = False

    @property
    def n_predicted(self) -> int:
        return self.result.diagnostics.n_predicted

    @property
    def fallbacks(self) -> list[Fallback]:
        return self.result.diagnostics.fallbacks


@dataclass
class RunLog:
    """What a run produced: every decision (unless the runner was told not to keep them), the
    map (confirmed landmarks: estimates, covariances, ids, the true id each was made from) and
    the counts of the run."""

    decisions: list[Decision]
    motion_steps: int
    landmarks: np.ndarray  # (N, 2) confirmed landmarks
    landmark_covs: np.ndarray  # (N, 2, 2)
    landmark_ids: np.ndarray  # (N,)
    landmark_owner: np.ndarray | None  # (N,) true id each was made from (-1 unlabelled)
    tentative: int
    fallbacks: dict[str, int]
    counts: dict[str, int]

    @property
    def duplicates(self) -> int | None:
        """Confirmed landmarks beyond one per true landmark (None without true ids)."""
        return None if self.landmark_owner is None else duplicates_of(self.landmark_owner)

    def stamps_ns(self) -> np.ndarray:
        return np.array([d.stamp_ns for d in self.decisions], dtype=np.int64)

    def poses(self) -> np.ndarray:
        return np.array([d.pose for d in self.decisions]).reshape(-1, 3)

    def pose_covs(self) -> np.ndarray:
        return np.array([d.pose_cov for d in self.decisions]).reshape(-1, 3, 3)

    def true_poses(self) -> np.ndarray | None:
        """(K, 3) when every decision carries a true pose, else None."""
        if not self.decisions or any(d.true_pose is None for d in self.decisions):
            return None
        return np.array([d.true_pose for d in self.decisions])

    def outcomes(self) -> np.ndarray | None:
        """(S, 5) of the S decisions that were scored (their sets had true ids), None if
        none was."""
        scored = [d.outcomes for d in self.decisions if d.outcomes is not None]
        return np.array(scored, dtype=np.int64) if scored else None


#: called after each decision with the decision and the filter (which it must not modify)
DecisionCallback = Callable[[Decision, EkfSlam], None]


class SlamRunner:
    """EKF-SLAM over a stream of :class:`MotionStep` and :class:`ObservationSet`.

    ``associator``: an :class:`~slam.association.base.Associator`, or a method name made with
    ``make_associator(name, seed=seed, fov=fov, **associator_options)``. ``fov``: the sensor's
    field of view in its own frame (None: none known; every landmark is predicted and the
    quality counter never removes one). ``control_cov``, ``noise_cov``, ``sensor_pose``: the
    defaults of the steps that give none (filterpy's per-call overrides: a step's own value
    wins). ``management``: :class:`LandmarkManagement` (None: every new landmark enters the
    map at once and stays). ``include_moving``: associate observations flagged moving too.
    ``start_ns``: the stream's start (steps before it are out of order; the first motion step
    integrates from it). ``filter_factory(pose, pose_cov, motion, observation,
    **filter_options)`` makes the filter (``EkfSlam`` by default; a Jacobian policy is one of
    its options). ``record_nis``: compute each decision's NIS. ``keep_decisions``: keep every
    :class:`Decision` in :attr:`decisions` (False: only ``on_decision`` sees them).
    ``full_check_every``: the full covariance check runs every this many decisions and at
    :meth:`finish`. ``require_true_ids``: a set without true ids is an error (the experiment).
    """

    def __init__(
        self,
        motion: MotionModel,
        observation: ObservationModel,
        associator: Associator | str,
        *,
        initial_pose: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 0.0),
        initial_pose_cov: np.ndarray | None = None,
        control_cov: np.ndarray | None = None,
        noise_cov: np.ndarray | None = None,
        sensor_pose: np.ndarray | tuple[float, float, float] | None = None,
        fov: FieldOfView | None = None,
        seed: int = 0,
        associator_options: dict[str, Any] | None = None,
        management: LandmarkManagement | None = None,
        include_moving: bool = False,
        start_ns: int | None = None,
        filter_factory: Callable[..., EkfSlam] = EkfSlam,
        filter_options: dict[str, Any] | None = None,
        record_nis: bool = True,
        keep_decisions: bool = True,
        full_check_every: int = 100,
        require_true_ids: bool = False,
        on_decision: DecisionCallback | None = None,
        hooks: RunnerHooks | None = None,
        window: Window | None = None,
    ) -> None:
        pose_cov = np.zeros((3, 3)) if initial_pose_cov is None else initial_pose_cov
        self.ekf = filter_factory(
            np.asarray(initial_pose, dtype=float), np.asarray(pose_cov, dtype=float),
            motion, observation, **(filter_options or {}),
        )
        self.observation = observation
        if isinstance(associator, str):
            associator = make_associator(
                associator, seed=seed, fov=fov, **(associator_options or {})
            )
        elif associator_options:
            raise StreamError("associator_options apply to an associator given by name only")
        self.associator: Associator = associator
        self.fov = fov
        self.control_cov = (
            None if control_cov is None
            else check_control_covariance(
                control_cov, np.asarray(control_cov).shape[0], "control_cov"
            )
        )
        self.noise_cov = None if noise_cov is None else np.asarray(noise_cov, dtype=float)
        if self.noise_cov is not None:
            if self.noise_cov.shape != (2, 2):
                raise StreamError(f"noise_cov must be (2, 2), got {self.noise_cov.shape}")
            Scan(np.zeros((0, 2)), self.noise_cov)  # the same checks as a scan's
        self.sensor_pose = (
            np.zeros(3) if sensor_pose is None else check_mount(sensor_pose, "sensor_pose")
        )
        self.management = management
        self.include_moving = bool(include_moving)
        if full_check_every < 1:
            raise StreamError(f"full_check_every must be >= 1, got {full_check_every}")
        self.full_check_every = int(full_check_every)
        self.record_nis = bool(record_nis)
        self.keep_decisions = bool(keep_decisions)
        self.require_true_ids = bool(require_true_ids)
        self.on_decision = on_decision
        self.hooks = hooks if hooks is not None else RunnerHooks()
        self.scorer = AssociationScorer()
        self.book = LandmarkBook()
        self.decisions: list[Decision] = []
        self.fallbacks: dict[str, int] = {}
        self.counts: dict[str, int] = {
            "observations": 0, "excluded_moving": 0, "tentative_created": 0, "confirmed": 0,
            "expired": 0, "removed_misses": 0, "merged": 0, "wrong_merges": 0,
            "tentative_matching": 0,
        }
        self._any_labels = False  # some set had true ids (the landmarks have owners)
        self._pending: list[PendingSet] = []
        self._n_sets = 0
        self._n_decisions = 0
        self.motion_steps = 0
        self._last_ns: int | None = None if start_ns is None else int(start_ns)
        self._last_motion_ns: int | None = self._last_ns
        #: association over windows of poses (None or a per-set window: every set alone)
        self.window = None if window is None or window.per_set else window
        self._wstate = WindowState("clone" if window is None else window.compensation)
        #: (pose, observation model) of each set of the window being managed
        self._views: list[tuple[np.ndarray, ObservationModel]] = []
        #: the pose estimate and covariance after each observation set (after its decision
        #: when it was decided then, else the prediction)
        self.set_estimates: list[tuple[np.ndarray, np.ndarray]] = []

    # ---- the stream ----------------------------------------------------------------------
    def run(self, steps: Iterable[Step]) -> RunLog:
        """Every step in order, then :meth:`finish`."""
        for s in steps:
            self.step(s)
        return self.finish()

    def step(self, s: Step) -> Decision | None:
        """One step: a prediction, or an observation set (and its decision, returned)."""
        if isinstance(s, MotionStep):
            self._predict(s)
            return None
        if isinstance(s, ObservationSet):
            return self._observe(s)
        raise StreamError(
            f"a step must be a MotionStep or an ObservationSet, got {type(s).__name__}"
        )

    def predict(
        self,
        control: Any,
        control_cov: Any = None,
        *,
        stamp_ns: int,
        dt_s: float | None = None,
    ) -> None:
        """One motion step (``control_cov=None``: the runner's default)."""
        self._predict(MotionStep(stamp_ns, control, control_cov, dt_s))

    def observe(
        self,
        z: Any,
        noise_cov: Any = None,
        *,
        stamp_ns: int,
        sensor_pose: Any = None,
        true_ids: Any = None,
        moving: Any = None,
        true_pose: Any = None,
    ) -> Decision | None:
        """One observation set (``noise_cov=None``, ``sensor_pose=None``: the defaults);
        returns its decision."""
        return self._observe(
            ObservationSet(stamp_ns, z, noise_cov, sensor_pose, true_ids, moving, true_pose)
        )

    def finish(self) -> RunLog:
        """Decide what is pending, run the full covariance check and return the log."""
        if self._pending:
            self._decide_pending()
        self.ekf.check_covariance()
        return self.log()

    def log(self) -> RunLog:
        """The log so far (also after a failure)."""
        slots = self.book.confirmed_slots()
        ekf = self.ekf
        covs = np.array([ekf.landmark_cov(int(j)) for j in slots]).reshape(-1, 2, 2)
        owner = None
        if self._any_labels:
            owner = np.asarray([self.scorer.owner(int(j)) for j in slots], dtype=np.int64)
        return RunLog(
            decisions=self.decisions,
            motion_steps=self.motion_steps,
            landmarks=ekf.landmarks[slots].copy(),
            landmark_covs=covs,
            landmark_ids=self.book.ids[slots].copy(),
            landmark_owner=owner,
            tentative=int(self.book.tentative_slots().size),
            fallbacks=dict(self.fallbacks),
            counts=dict(self.counts),
        )

    @property
    def n_decisions(self) -> int:
        return self._n_decisions

    # ---- steps ---------------------------------------------------------------------------
    def _check_time(self, stamp_ns: int, what: str) -> None:
        if self._last_ns is not None and stamp_ns < self._last_ns:
            raise StreamOrderError(
                f"{what} at {stamp_ns} ns is earlier than the step before it ({self._last_ns} ns)"
            )

    def _predict(self, s: MotionStep) -> None:
        self._check_time(s.stamp_ns, "motion step")
        q = s.control_cov if s.control_cov is not None else self.control_cov
        if q is None:
            raise StreamError(
                f"motion step at {s.stamp_ns} ns has no control_cov and the runner no default"
            )
        if q.shape != (s.control.size, s.control.size):
            raise StreamError(
                f"control_cov {q.shape} does not fit the control of {s.control.size} values"
            )
        dt = s.dt_s
        if dt is None and getattr(self.ekf.motion, "needs_dt_s", True):
            if self._last_motion_ns is None:
                raise StreamError(
                    "the first motion step needs dt_s (or give the runner start_ns): "
                    f"{type(self.ekf.motion).__name__} integrates over time"
                )
            dt = (s.stamp_ns - self._last_motion_ns) / 1e9
        self._last_ns = self._last_motion_ns = s.stamp_ns
        self.hooks.before_predict(self, s)
        if self._wstate.active:
            _, f_pose, f_control = self.ekf.propagate(s.control, 0.0 if dt is None else dt)
            self._wstate.predict(f_pose, f_control @ q @ f_control.T)
        self.ekf.predict(s.control, q, dt)
        self.motion_steps += 1

    def _observe(self, s: ObservationSet) -> Decision | None:
        self._check_time(s.stamp_ns, "observation set")
        if s.noise_cov is None and self.noise_cov is None:
            raise StreamError(
                f"observation set at {s.stamp_ns} ns has no noise_cov and the runner no default"
            )
        self._last_ns = s.stamp_ns
        pending_set = PendingSet(self._n_sets, s, self.motion_steps)
        self._n_sets += 1
        if self.window is None:  # one set per decision
            alone = self._decide([pending_set])
            self._record_set()
            return alone
        decision: Decision | None = None
        mount = s.sensor_pose if s.sensor_pose is not None else self.sensor_pose
        if self.window.sweep and self._pending:
            yaws = [float(self._mount(p.obs)[2]) for p in self._pending] + [float(mount[2])]
            if sweep_turned(yaws):
                decision = self._decide_pending()
        self._pending.append(pending_set)
        self._wstate.add(self.ekf, len(self._pending) - 1, mount, self.motion_steps,
                         self._kept_size(s))
        sizes = [self._kept_size(p.obs) for p in self._pending]
        points = None
        if self.window.points is not None and sum(sizes) >= self.window.points:
            points = len(self._window_groups(self._pending))
        if window_full(self.window, [p.obs.stamp_ns for p in self._pending], sizes, points):
            decision = self._decide_pending()
        self._record_set()
        return decision

    def _window_groups(self, pending: list[PendingSet]) -> list[list[int]]:
        """The distinct points of the pending sets (as the decision will group them)."""
        st, base = self._wstate, self.observation
        clone = st.compensation == "clone" and bool(st.means)
        frame = st.means[0] if clone else self.ekf.pose.copy()
        zs, rs, set_of = [], [], []
        for pos, (p, ws) in enumerate(zip(pending, st.sets, strict=True)):
            obs = p.obs
            keep = np.arange(obs.size)
            if obs.moving is not None and not self.include_moving:
                keep = np.flatnonzero(~np.asarray(obs.moving, dtype=bool))
            if keep.size == 0:
                continue
            r = obs.noise_cov if obs.noise_cov is not None else self.noise_cov
            assert r is not None
            rk = np.broadcast_to(r, (obs.size, 2, 2))[keep] if r.ndim == 2 else r[keep]
            e = ws.e_from_first if clone else ws.since
            zc, rc = compensate(base, mounted(base, ws.mount), ws.pose, frame, obs.z[keep], rk,
                                e, clone)
            zs.append(zc)
            rs.append(rc)
            set_of += [pos] * keep.size
        if not zs:
            return []
        assert self.window is not None
        return group_points(base, np.concatenate(zs), np.concatenate(rs), set_of,
                            chi2_gate(2, self.window.same_point_p))

    def _record_set(self) -> None:
        self.set_estimates.append((self.ekf.pose.copy(), self.ekf.pose_cov.copy()))

    def _mount(self, obs: ObservationSet) -> np.ndarray:
        return obs.sensor_pose if obs.sensor_pose is not None else self.sensor_pose

    def _kept_size(self, obs: ObservationSet) -> int:
        if obs.moving is None or self.include_moving:
            return obs.size
        return int(obs.size - sum(obs.moving))

    def _decide_pending(self) -> Decision:
        pending, self._pending = self._pending, []
        try:
            if self.window is None or (
                len(pending) == 1 and pending[0].motion_index == self.motion_steps
            ):
                return self._decide(pending)
            return self._decide_window(pending)
        finally:
            self._wstate.clear()

    # ---- one decision --------------------------------------------------------------------
    def _gather(self, pending: list[PendingSet]) -> tuple[Scan, tuple[tuple[int, int], ...], int]:
        """The associator's scan over the pending sets (moving objects left out unless
        included), the reference (set position, index in set) of each of its observations,
        and how many were left out."""
        if len(pending) != 1:
            raise SlamError("a decision over several observation sets needs stochastic cloning")
        obs = pending[0].obs
        r = obs.noise_cov if obs.noise_cov is not None else self.noise_cov
        assert r is not None  # checked in _observe
        keep = np.arange(obs.size)
        if obs.moving is not None and not self.include_moving:
            keep = np.flatnonzero(~np.asarray(obs.moving, dtype=bool))
        excluded = obs.size - keep.size
        map_slots = None
        if self.management is not None and not bool(np.all(self.book.confirmed)):
            map_slots = self.book.confirmed_slots()
        # the set's values were checked when it was made (and the runner's default noise in
        # __init__): the scan of them, or of some of their rows, is not checked again
        if excluded == 0:
            scan = Scan.prechecked(obs.z, r, obs.true_ids, obs.stamp_ns, map_slots)
        else:
            rk = r if r.ndim == 2 else r[keep]
            ids = None if obs.true_ids is None else tuple(obs.true_ids[i] for i in keep)
            scan = Scan.prechecked(obs.z[keep], rk, ids, obs.stamp_ns, map_slots)
        refs = tuple((0, int(i)) for i in keep)
        return scan, refs, excluded

    def _observation_model(self, pending: list[PendingSet]) -> ObservationModel:
        mount = pending[0].obs.sensor_pose
        mount = self.sensor_pose if mount is None else mount
        if not np.asarray(mount).any():
            return self.observation
        return MountedObservation(self.observation, mount)

    def _decide(self, pending: list[PendingSet]) -> Decision:
        k = self._n_decisions
        ekf = self.ekf
        scan, refs, excluded = self._gather(pending)
        obs = pending[0].obs
        ekf.observation = self._observation_model(pending)
        try:
            result, final, tentative_pairs, elapsed = self._associate(ekf, scan, f"scan {k}")
            outcomes = None
            if scan.true_ids is not None:
                outcomes = self.scorer.score(scan.true_ids, final)
                self._any_labels = True
            count_fallbacks(result.diagnostics.fallbacks, self.fallbacks)
            plan = PlannedUpdate(k, scan, final.pairs, final.new, obs.true_pose)
            self.hooks.before_apply(self, plan)
            paired_slots = np.array([j for _, j in final.pairs], dtype=np.intp)
            ekf.last_update = None
            new_slots = apply_association(ekf, scan, final)
            self.hooks.after_apply(self, plan)
            pair_nis, joint_nis = np.zeros(0), 0.0
            if ekf.last_update is not None and self.record_nis:
                pair_nis, joint_nis = ekf.last_update.pair_nis(), ekf.last_update.nis
            if scan.true_ids is not None:
                self.scorer.commit_new(scan.true_ids, final)
            else:
                self.scorer.commit_owners([-1] * len(final.new))
            new_ids = self._register_new(scan, result, final, new_slots, k, scan.size, excluded)
            # ids before management renumbers the slots
            pairs_out = [(refs[i][1], int(self.book.ids[j])) for i, j in final.pairs]
            decision = Decision(
                index=k, stamp_ns=obs.stamp_ns, sets=tuple(p.index for p in pending),
                motion_index=pending[0].motion_index, scan=scan, result=result, obs_refs=refs,
                pairs=pairs_out, new=[refs[i][1] for i in final.new], new_ids=new_ids,
                discarded=[refs[i][1] for i in final.discarded], excluded_moving=excluded,
                pose=ekf.pose.copy(), pose_cov=ekf.pose_cov.copy(), pair_nis=pair_nis,
                joint_nis=joint_nis, joint_dof=2 * len(final.pairs), true_pose=obs.true_pose,
                outcomes=outcomes, tentative_pairs=tentative_pairs, time_s=float(elapsed),
            )
            self._manage_decision(decision, paired_slots)
        finally:
            ekf.observation = self.observation
        return self._close_decision(decision)

    def _decide_window(self, pending: list[PendingSet]) -> Decision:
        """One decision over the window's sets (slam/runner/window.py): the associator sees
        the window in one frame (the oldest clone's, or the current pose's with odometry
        compensation), the same prediction, gates and new-landmark rule for every method."""
        k = self._n_decisions
        ekf, st, base = self.ekf, self._wstate, self.observation
        clone = st.compensation == "clone"
        if clone and not st.means:  # no set with observations: nothing to associate
            clone = False
        frame = st.means[0] if clone else ekf.pose.copy()
        zs, rs, zraw, rraw, ids, refs, set_of = [], [], [], [], [], [], []
        excluded, labelled = 0, True
        sensors: list[np.ndarray] = []
        views: list[tuple[np.ndarray, ObservationModel]] = []
        for pos, (p, ws) in enumerate(zip(pending, st.sets, strict=True)):
            obs = p.obs
            r = obs.noise_cov if obs.noise_cov is not None else self.noise_cov
            assert r is not None  # checked in _observe
            keep = np.arange(obs.size)
            if obs.moving is not None and not self.include_moving:
                keep = np.flatnonzero(~np.asarray(obs.moving, dtype=bool))
            excluded += obs.size - keep.size
            model = mounted(base, ws.mount)
            views.append((ws.pose, model))
            if obs.true_ids is None:
                labelled = labelled and keep.size == 0
            if keep.size == 0:
                continue
            sensors.append(sensor_in_frame(frame, ws.pose, ws.mount))
            rk = np.broadcast_to(r, (obs.size, 2, 2))[keep] if r.ndim == 2 else r[keep]
            e = ws.e_from_first if clone else ws.since
            zc, rc = compensate(base, model, ws.pose, frame, obs.z[keep], rk, e, clone)
            zs.append(zc)
            rs.append(rc)
            zraw.append(obs.z[keep])
            rraw.append(rk)
            set_of += [pos] * keep.size
            refs += [(pos, int(i)) for i in keep]
            if obs.true_ids is not None:
                ids += [obs.true_ids[i] for i in keep]
        models_by_set = [mounted(base, ws.mount) for ws in st.sets]
        m = len(refs)
        z_c = np.concatenate(zs) if zs else np.zeros((0, 2))
        r_c = np.concatenate(rs) if rs else np.zeros((0, 2, 2))
        z_raw = np.concatenate(zraw) if zraw else np.zeros((0, 2))
        r_raw = np.concatenate(rraw) if rraw else np.zeros((0, 2, 2))
        gate = chi2_gate(2, self.window.same_point_p if self.window else 0.99)
        groups = group_points(base, z_c, r_c, set_of, gate)
        z_g, r_g = fuse_groups(base, z_c, r_c, groups)
        map_slots = None
        if self.management is not None and not bool(np.all(self.book.confirmed)):
            map_slots = self.book.confirmed_slots()
        raw_ids = tuple(ids) if labelled else None
        group_ids = None if raw_ids is None else tuple(raw_ids[g[0]] for g in groups)
        last = pending[-1].obs
        scan = Scan(z_g, r_g if groups else np.eye(2), group_ids, last.stamp_ns, map_slots)
        view = view_at_oldest_clone(ekf, st, base) if clone else ekf
        settings: Any = getattr(self.associator, "settings", None)
        swap = settings is not None and getattr(settings, "fov", None) is not None and m > 0
        if swap:
            self.associator.settings = dataclasses.replace(  # type: ignore[attr-defined]
                settings, fov=WindowFov(settings.fov, sensors)
            )
        ekf.observation = base
        try:
            result, final, tentative_pairs, elapsed = self._associate(view, scan,
                                                                      f"decision {k}")
        finally:
            if swap:
                self.associator.settings = settings  # type: ignore[attr-defined]
        # a group's decision for each of its observations
        pairs = sorted((i, j) for g, j in final.pairs for i in groups[g])
        heads = [groups[g][0] for g in final.new]
        followers = {i: groups[g][0] for g in final.new for i in groups[g][1:]}
        discarded = sorted(i for g in final.discarded for i in groups[g])
        applied = AssociationResult(
            pairs=pairs, new=heads, discarded=discarded + sorted(followers),
            diagnostics=final.diagnostics,
        )
        outcomes = None
        if raw_ids is not None:
            outcomes = self.scorer.score(raw_ids, applied)
            outcomes[3] -= sum(1 for i in followers if raw_ids[i] >= 0)  # scored below
            self._any_labels = True
        count_fallbacks(result.diagnostics.fallbacks, self.fallbacks)
        paired = [j for _, j in final.pairs]
        ekf.last_update = None
        try:
            t1 = time.perf_counter()
            if clone:
                cu = clone_update(
                    ekf, st, base, models_by_set, z_raw, r_raw, set_of, pairs, heads, followers
                )
                new_slots, joint_nis, pair_nis = cu.new_slots, cu.joint_nis, cu.pair_nis
            else:
                new_slots = apply_association(ekf, scan, final)
                pair_nis, joint_nis = np.zeros(0), 0.0
                if ekf.last_update is not None:
                    pair_nis, joint_nis = ekf.last_update.pair_nis(), ekf.last_update.nis
            update_s = time.perf_counter() - t1
        finally:
            ekf.observation = self.observation
        if not self.record_nis:
            pair_nis, joint_nis = np.zeros(0), 0.0
        head_slot = dict(zip(heads, new_slots, strict=True))
        if raw_ids is not None:
            self.scorer.commit_new(raw_ids, applied)
            assert outcomes is not None
            for i, h in followers.items():  # an update of the window's own new landmark
                if raw_ids[i] >= 0 and raw_ids[h] >= 0:
                    outcomes[0 if raw_ids[i] == raw_ids[h] else 1] += 1
            # scoring only: observations grouped with another landmark's (their pairings
            # were decided for the point they were grouped into)
            wrong = sum(
                1 for g in groups for i in g[1:]
                if raw_ids[i] >= 0 and raw_ids[g[0]] >= 0 and raw_ids[i] != raw_ids[g[0]]
            )
            self.counts["window_grouped_wrong"] = self.counts.get("window_grouped_wrong", 0) + wrong
        else:
            self.scorer.commit_owners([-1] * len(heads))
        new_ids = self._register_new(scan, result, final, new_slots, k, m, excluded)
        self.counts["window_followers"] = self.counts.get("window_followers", 0) + len(followers)
        self.counts["window_points"] = self.counts.get("window_points", 0) + len(groups)
        ids_of = self.book.ids
        pairs_out = [(i, int(ids_of[j])) for i, j in pairs]  # each observation of a group
        pairs_out += [(i, int(ids_of[head_slot[h]])) for i, h in sorted(followers.items())]
        decision = Decision(
            index=k, stamp_ns=last.stamp_ns, sets=tuple(p.index for p in pending),
            motion_index=pending[0].motion_index, scan=scan, result=result,
            obs_refs=tuple(refs), pairs=sorted(pairs_out), new=list(heads), new_ids=new_ids,
            discarded=discarded, excluded_moving=excluded, pose=ekf.pose.copy(),
            pose_cov=ekf.pose_cov.copy(), pair_nis=pair_nis, joint_nis=joint_nis,
            joint_dof=2 * (len(pairs) if clone else len(final.pairs)), true_pose=last.true_pose,
            outcomes=outcomes, tentative_pairs=tentative_pairs, time_s=float(elapsed),
            update_time_s=float(update_s), windowed=True,
        )
        if self.management is not None:
            self._views = views
            try:
                followed = [head_slot[h] for h in followers.values()]
                self._manage_decision(
                    decision, np.array(sorted(set(paired + followed)), dtype=np.intp))
            finally:
                self._views = []
        return self._close_decision(decision)

    def _associate(self, ekf: EkfSlam, scan: Scan, what: str
                   ) -> tuple[AssociationResult, AssociationResult, int, float]:
        """The associator on ``scan`` (a crash in it is :class:`AssociatorCrash`), its result
        checked, then the tentative landmarks' second pass (:meth:`_match_tentative`):
        ``(result, final, tentative_pairs, seconds of both)``; ``what`` names the decision in
        the error of a scan without true ids when they are required."""
        result, elapsed = self._call_associator(ekf, scan)
        result.diagnostics.time_s = float(elapsed)
        result.check(scan.size)
        if self.require_true_ids and scan.true_ids is None:
            raise SlamError(f"{what} has no true ids: it cannot be scored")
        final, tentative_pairs, elapsed_tentative = self._match_tentative(scan, result, ekf)
        return result, final, tentative_pairs, elapsed + elapsed_tentative

    def _call_associator(self, ekf: EkfSlam, scan: Scan) -> tuple[AssociationResult, float]:
        """``associate(ekf, scan)`` and its time in s; an exception in it (a plug-in's bug)
        is :class:`AssociatorCrash`, which ends this run only."""
        t0 = time.perf_counter()
        try:
            result = self.associator.associate(ekf, scan)
        except Exception as exc:
            raise AssociatorCrash(
                f"{self.associator.name}.associate raised {type(exc).__name__}: {exc}"
            ) from exc
        return result, time.perf_counter() - t0

    def _register_new(self, scan: Scan, result: AssociationResult, final: AssociationResult,
                      new_slots: list[int], k: int, n_observations: int,
                      excluded: int) -> list[int]:
        """The book entries of the landmarks decision ``k`` added (confirmed at once without
        management), the associator told where its new observations went, the counts; the new
        landmarks' ids."""
        confirmed_at_once = self.management is None or self.management.confirm_hits == 1
        new_ids: list[int] = self.book.add(len(new_slots), k, confirmed_at_once).tolist()
        on_applied = getattr(self.associator, "on_applied", None)
        if on_applied is not None:
            on_applied(scan, result, self._slots_of_new(result, final, new_slots))
        self.counts["observations"] += n_observations
        self.counts["excluded_moving"] += excluded
        if not confirmed_at_once:
            self.counts["tentative_created"] += len(new_slots)
        return new_ids

    def _manage_decision(self, decision: Decision, updated_slots: np.ndarray) -> None:
        """Landmark management after ``decision`` (none without it); the decision's pose is
        the one after it."""
        if self.management is None:
            return
        self._manage(decision, updated_slots)
        decision.pose = self.ekf.pose.copy()
        decision.pose_cov = self.ekf.pose_cov.copy()

    def _close_decision(self, decision: Decision) -> Decision:
        """Count, keep and hand out ``decision``; the periodic full covariance check."""
        self._n_decisions = decision.index + 1
        if self.keep_decisions:
            self.decisions.append(decision)
        if self.on_decision is not None:
            self.on_decision(decision, self.ekf)
        if self._n_decisions % self.full_check_every == 0:
            self.ekf.check_covariance()
        return decision

    @staticmethod
    def _slots_of_new(
        result: AssociationResult, final: AssociationResult, new_slots: list[int]
    ) -> list[int]:
        """The slot each of the associator's new observations ended in (-1: none)."""
        where = dict(zip(final.new, new_slots, strict=True))
        where.update({i: j for i, j in final.pairs})
        return [where.get(i, -1) for i in result.new]

    # ---- landmark management -------------------------------------------------------------
    def _match_tentative(
        self, scan: Scan, result: AssociationResult, ekf: EkfSlam | None = None
    ) -> tuple[AssociationResult, int, float]:
        """The associator's new observations associated again, by the same associator, against
        the tentative landmarks only (``Scan.map_slots`` = the tentative slots): paired ones
        go to their tentative landmark, discarded ones (ambiguous against a tentative landmark)
        are discarded, the rest stays new. Returns the final result, the number of tentative
        pairings and the measured time of the second call."""
        mgmt = self.management
        tentative = self.book.tentative_slots() if mgmt is not None else np.zeros(0, np.intp)
        if mgmt is None or tentative.size == 0 or not result.new:
            return result, 0, 0.0
        new = list(result.new)
        sub = Scan(
            scan.z[new],
            scan.noise_cov if scan.noise_cov.ndim == 2 else scan.noise_cov[new],
            None if scan.true_ids is None else tuple(scan.true_ids[i] for i in new),
            scan.stamp_ns, tentative,
        )
        again, elapsed = self._call_associator(self.ekf if ekf is None else ekf, sub)
        again.check(sub.size)
        if any(j not in set(tentative.tolist()) for _, j in again.pairs):
            raise ValueError(f"{self.associator.name} paired outside Scan.map_slots")
        self.counts["tentative_matching"] += 1
        if not again.pairs and not again.discarded:
            return result, 0, elapsed
        diag = result.diagnostics
        final = AssociationResult(
            pairs=sorted(list(result.pairs) + [(new[a], j) for a, j in again.pairs]),
            new=[new[a] for a in again.new],
            discarded=sorted(list(result.discarded) + [new[a] for a in again.discarded]),
            diagnostics=ScanDiagnostics(
                method=diag.method, n_observations=diag.n_observations,
                n_predicted=diag.n_predicted, n_candidates=diag.n_candidates,
                joint_nis=diag.joint_nis, fallbacks=diag.fallbacks, time_s=diag.time_s,
                extra=diag.extra,
            ),
        )
        return final, len(again.pairs), elapsed

    def _view_mask(self, slots: np.ndarray, sigmas: float) -> np.ndarray:
        """Which of the landmarks ``slots`` are inside the field of view shrunk (sigmas > 0) or
        widened (sigmas < 0) by that many sigmas of the landmark's position relative to the
        sensor; all False without a field of view."""
        if self.fov is None or slots.size == 0:
            return np.zeros(slots.size, dtype=bool)
        if self._views:  # a window: inside the view of any of its sets
            mask = np.zeros(slots.size, dtype=bool)
            for pose, model in self._views:
                mask |= self._view_mask_at(slots, sigmas, pose, model)
            return mask
        return self._view_mask_at(slots, sigmas, self.ekf.pose, self.ekf.observation)

    def _view_mask_at(
        self, slots: np.ndarray, sigmas: float, pose: np.ndarray, model: ObservationModel
    ) -> np.ndarray:
        assert self.fov is not None
        ekf = self.ekf
        p = ekf.P
        rows = ekf.landmark_rows(slots)
        lms = ekf.x[np.stack((rows, rows + 1), axis=1)]
        c, s = math.cos(pose[2]), math.sin(pose[2])
        d = lms - pose[:2]
        pts = np.column_stack((c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]))
        lm_trace = p[rows, rows] + p[rows + 1, rows + 1]
        pos_var = float(np.linalg.eigvalsh(p[:2, :2])[-1])
        rho2 = np.einsum("ij,ij->i", pts, pts)
        margin = -sigmas * np.sqrt(np.maximum(pos_var + rho2 * p[2, 2] + lm_trace, 0.0))
        return np.asarray(self.fov.contains(sensor_points(model, pts), margin))

    def _manage(self, decision: Decision, paired_slots: np.ndarray) -> None:
        mgmt = self.management
        assert mgmt is not None
        book = self.book
        k = decision.index
        paired = np.zeros(len(book), dtype=bool)
        paired[paired_slots] = True
        # tentative landmarks: a sighting each time one is paired; confirm at confirm_hits
        seen_tentative = paired & ~book.confirmed
        book.hits[seen_tentative] += 1
        confirm = seen_tentative & (book.hits >= mgmt.confirm_hits)
        if confirm.any():
            book.confirmed[confirm] = True
            decision.confirmed_ids = book.ids[confirm].tolist()
            self.counts["confirmed"] += int(confirm.sum())
        expired = ~book.confirmed & (k - book.first_decision >= mgmt.confirm_window - 1)
        # the quality counter: confirmed, clearly in view, not paired
        confirmed = book.confirmed_slots()
        in_view = np.zeros(len(book), dtype=bool)
        in_view[confirmed] = self._view_mask(confirmed, mgmt.visible_margin_sigma)
        book.misses[paired] = 0
        missed = in_view & ~paired & book.confirmed
        book.misses[missed] += 1
        lost = book.confirmed & (book.misses >= mgmt.remove_misses) if mgmt.remove_misses else (
            np.zeros(len(book), dtype=bool)
        )
        drop = np.flatnonzero(expired | lost)
        if drop.size:
            decision.removed += [(int(book.ids[j]), "expired") for j in np.flatnonzero(expired)]
            decision.removed += [(int(book.ids[j]), "misses") for j in np.flatnonzero(lost)]
            self.counts["expired"] += int(expired.sum())
            self.counts["removed_misses"] += int(lost.sum())
            paired = paired[self._remove(drop) >= 0]
        if mgmt.merge_p is not None:
            self._merge_duplicates(decision, paired, mgmt)

    def _remove(self, slots: np.ndarray) -> np.ndarray:
        mapping = self.ekf.remove_landmarks(slots)
        self._follow(mapping)
        return mapping

    def _follow(self, mapping: np.ndarray) -> None:
        self.book.keep(mapping)
        self.scorer.keep(mapping)
        moved = getattr(self.associator, "on_slots_moved", None)
        if moved is not None:
            moved(mapping)

    def _difference_distances(
        self, a: np.ndarray, b: np.ndarray, max_sigma_m: float = math.inf
    ) -> np.ndarray:
        """``d' C^-1 d`` (len a, len b) of every landmark of ``a`` against every one of ``b``
        (:meth:`EkfSlam.landmark_difference`, vectorised); inf where the largest standard
        deviation of the difference, ``sqrt(lambda_max(C))``, exceeds ``max_sigma_m``."""
        ekf = self.ekf
        ra, rb = ekf.landmark_rows(a), ekf.landmark_rows(b)
        xa = ekf.x[np.stack((ra, ra + 1), axis=1)]
        xb = ekf.x[np.stack((rb, rb + 1), axis=1)]
        p = ekf.P
        ia = np.stack((ra, ra + 1), axis=1)  # (na, 2)
        ib = np.stack((rb, rb + 1), axis=1)
        paa = p[ia[:, :, None], ia[:, None, :]]  # (na, 2, 2)
        pbb = p[ib[:, :, None], ib[:, None, :]]
        pab = p[ia[:, None, :, None], ib[None, :, None, :]]  # (na, nb, 2, 2)
        c = paa[:, None] + pbb[None, :] - pab - np.swapaxes(pab, -1, -2)
        c = 0.5 * (c + np.swapaxes(c, -1, -2))
        dist = mahalanobis2(xa[:, None, :] - xb[None, :, :], c)
        # lambda_max of a symmetric 2 x 2: mean + sqrt(((a - d) / 2)^2 + b^2)
        half = 0.5 * (c[..., 0, 0] - c[..., 1, 1])
        lam = 0.5 * (c[..., 0, 0] + c[..., 1, 1]) + np.sqrt(half**2 + c[..., 0, 1] ** 2)
        dist[lam > max_sigma_m**2] = np.inf
        return dist

    def _merge_duplicates(
        self, decision: Decision, paired: np.ndarray, mgmt: LandmarkManagement
    ) -> None:
        """Merge each paired confirmed landmark with a confirmed landmark in view that is
        jointly compatible with it as one point and was not paired with it (nearest first)."""
        assert mgmt.merge_p is not None
        gate = chi2_gate(2, mgmt.merge_p)
        while True:
            book = self.book
            confirmed = book.confirmed_slots()
            if confirmed.size < 2:
                return
            if self.fov is None:
                near = confirmed
            else:
                near = confirmed[self._view_mask(confirmed, -3.0)]
            seen = near[paired[near]]
            others = near[~paired[near]]
            if seen.size == 0 or others.size == 0:
                return
            dist = self._difference_distances(seen, others, mgmt.merge_max_sigma_m)
            flat = int(np.argmin(dist))
            ia, ib = divmod(flat, others.size)
            if not dist[ia, ib] < gate:
                return
            a, b = int(seen[ia]), int(others[ib])
            keep, drop = (a, b) if book.ids[a] < book.ids[b] else (b, a)
            decision.merged.append((int(book.ids[keep]), int(book.ids[drop])))
            self.counts["merged"] += 1
            owner_k, owner_d = self.scorer.owner(keep), self.scorer.owner(drop)
            if owner_k >= 0 and owner_d >= 0 and owner_k != owner_d:
                self.counts["wrong_merges"] += 1
            book.hits[keep] += book.hits[drop]
            book.misses[keep] = 0
            try:
                mapping = self.ekf.merge_landmarks(keep, drop)
            except (ModelError, CovarianceError):
                return
            paired[keep] = True
            self._follow(mapping)
            paired = paired[mapping >= 0]


__all__ = [
    "OUTCOMES",
    "AssociatorCrash",
    "Decision",
    "DecisionCallback",
    "PendingSet",
    "PlannedUpdate",
    "RunLog",
    "RunnerHooks",
    "SlamRunner",
]
