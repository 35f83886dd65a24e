"""Association over windows of poses (docs/slam.md, "Windows of poses").

A decision's observation set may span several poses: the observation sets of the last
``seconds``, the last ``observations``, or one sweep of the camera head (:class:`Window`).
Each set keeps the pose it was taken from. Two ways of relating a window's observations to
the filter (``compensation``):

- ``"clone"`` (stochastic cloning): when a set arrives, the pose it was taken from is cloned
  (its mean, its covariance with the whole state, with the earlier clones); a prediction moves
  each clone's cross-covariance with the pose (``B_c[:, :3] <- B_c[:, :3] F'``), nothing else.
  At the decision the associator sees the window in the frame of the *oldest* clone (a copy of
  the filter whose pose is that clone): each observation ``z`` from clone ``k`` is the point
  ``g(x_k, z)`` predicted from the oldest clone, its noise ``J E_k J' + H_l G_z R G_z' H_l'``
  with ``E_k`` the odometry noise between the two clones (independent of the oldest clone and
  of the map: no update happens inside a window), so each observation's individual
  compatibility is the cloned filter's; only the correlations between observations (shared
  odometry) are left out of the associator's joint tests. The update is exact: the
  measurement Jacobian of an observation is with respect to its clone, over the state with
  the clones appended (:func:`clone_update`); new landmarks are initialised from their clones;
  the clones are then marginalised (dropped).
- ``"odometry"`` (odometry compensation): no clones; each observation is moved into the
  *current* robot frame with the odometry since its set (the estimated relative pose), its
  covariance inflated by the odometry noise ``H_r E_k H_r'`` since then, and the window is one
  ordinary scan at the current pose, for the association and the update. Cheaper; it treats
  the odometry noise as independent of the current pose, which it is part of.

The window's observations are grouped into the points they are (:func:`group_points`: the same
landmark seen from several poses of the window; two observations of one set are two points)
and each group is one observation of the associator's scan (:func:`fuse_groups`), so that the
associators, unchanged, pair one point with one landmark and LSDA's tours run over the
window's points. A group's decision applies to each of its observations: with cloning each is
an update with respect to its own clone (a new group: its first observation initialises the
landmark, the others update it); with odometry compensation the fused observation is the
update.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import scipy.linalg

from slam.ekf import EkfSlam, noise_stack
from slam.errors import SlamError
from slam.geometry import wrap_angle
from slam.linalg import mahalanobis2, whitened_gain
from slam.models.observation import ObservationModel
from slam.sensor import FieldOfView, MountedObservation, compose

Compensation = Literal["clone", "odometry"]


class WindowSettingsError(SlamError, ValueError):
    """A window setting out of its range."""


@dataclass(frozen=True, kw_only=True)
class Window:
    """When a window of observation sets is decided, and how its poses are related.

    A window is decided as soon as one of the given rules holds (None / False: not used):
    ``observations``: its sets hold at least this many observations (moving ones not counted);
    ``points``: they are at least this many distinct points (:func:`group_points`: a landmark
    seen from several poses of the window is one point);
    ``seconds``: its first and last set are at least this far apart; ``sweep``: the sensor's
    yaw on the robot (``ObservationSet.sensor_pose``) turned back (the set that turned starts
    the next window); ``max_sets``: it holds this many sets (always on). No rule given: every
    set is decided alone (the per-scan runner). ``compensation``: ``"clone"`` (stochastic
    cloning, the default, chosen by measurement: docs/results.md, "The camera sensor") or
    ``"odometry"``. ``same_point_p``: two new observations of one window from different sets
    are one new landmark when their difference is inside chi2(2, same_point_p).
    """

    observations: int | None = None
    points: int | None = None
    seconds: float | None = None
    sweep: bool = False
    max_sets: int = 50
    compensation: Compensation = "clone"
    same_point_p: float = 0.99

    def __post_init__(self) -> None:
        for what in ("observations", "points"):
            v = getattr(self, what)
            if v is not None and v < 1:
                raise WindowSettingsError(f"{what} must be >= 1, got {v}")
        if self.seconds is not None and not (math.isfinite(self.seconds) and self.seconds > 0):
            raise WindowSettingsError(f"seconds must be finite and > 0, got {self.seconds}")
        if self.max_sets < 1:
            raise WindowSettingsError(f"max_sets must be >= 1, got {self.max_sets}")
        if self.compensation not in ("clone", "odometry"):
            raise WindowSettingsError(
                f"compensation must be 'clone' or 'odometry', got {self.compensation!r}"
            )
        if not 0.0 < self.same_point_p < 1.0:
            raise WindowSettingsError(f"same_point_p must be in (0, 1), got {self.same_point_p}")

    @property
    def per_set(self) -> bool:
        """True when every set is decided alone."""
        return (
            self.observations is None and self.points is None and self.seconds is None
            and not self.sweep
        ) or self.max_sets == 1


@dataclass
class WindowSet:
    """One set of the window: its pose estimate and mount when it arrived, its clone (an
    index into the clone stack), the odometry noise ``E`` between the oldest clone's pose
    and its own (clone frame), and ``since`` the odometry noise from its pose to the current
    one (propagated by every prediction)."""

    index: int  # in the window's pending sets
    pose: np.ndarray
    mount: np.ndarray
    clone: int
    e_from_first: np.ndarray
    since: np.ndarray
    has_obs: bool = True


@dataclass
class WindowState:
    """The clones and relative covariances of the pending window."""

    compensation: Compensation
    sets: list[WindowSet] = field(default_factory=list)
    means: list[np.ndarray] = field(default_factory=list)  # clone means (3,)
    cross: list[np.ndarray] = field(default_factory=list)  # clone x state (3, n)
    cov: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # clones (3c, 3c)
    motion_index: list[int] = field(default_factory=list)  # of each clone

    def clear(self) -> None:
        self.sets.clear()
        self.means.clear()
        self.cross.clear()
        self.motion_index.clear()
        self.cov = np.zeros((0, 0))

    @property
    def active(self) -> bool:
        return bool(self.sets)

    def add(
        self, ekf: EkfSlam, index: int, mount: np.ndarray, motion_index: int, size: int
    ) -> None:
        """Register a set of ``size`` observations taken at the current pose (a clone, unless
        it is empty or the last clone is of the same pose)."""
        pose = ekf.pose.copy()
        if self.compensation == "clone" and size and (
            not self.motion_index or self.motion_index[-1] != motion_index
        ):
            c = len(self.means)
            new_cross = ekf.P[:3, :].copy()
            cov = np.zeros((3 * (c + 1), 3 * (c + 1)))
            cov[: 3 * c, : 3 * c] = self.cov
            for j, b in enumerate(self.cross):  # Cov(clone j, pose now)
                cov[3 * j : 3 * j + 3, 3 * c :] = b[:, :3]
                cov[3 * c :, 3 * j : 3 * j + 3] = b[:, :3].T
            cov[3 * c :, 3 * c :] = ekf.P[:3, :3]
            self.cov = cov
            self.means.append(pose)
            self.cross.append(new_cross)
            self.motion_index.append(motion_index)
        first = next((s for s in self.sets if s.has_obs), None)
        first_since = first.since.copy() if first is not None else np.zeros((3, 3))
        self.sets.append(
            WindowSet(index, pose, mount, len(self.means) - 1 if size else -1, first_since,
                      np.zeros((3, 3)), size > 0)
        )

    def predict(self, f_pose: np.ndarray, noise: np.ndarray) -> None:
        """One prediction with pose Jacobian ``f_pose`` and added noise ``G Q G'``."""
        for b in self.cross:
            b[:, :3] = b[:, :3] @ f_pose.T
        for s in self.sets:
            s.since = f_pose @ s.since @ f_pose.T + noise


def sweep_turned(yaws: list[float]) -> bool:
    """True when the last yaw (the newest set's sensor yaw on the robot) moved the other way
    than the one before it: the sweep turned at the set before the newest."""
    if len(yaws) < 3:
        return False
    a, b = yaws[-2] - yaws[-3], yaws[-1] - yaws[-2]
    return a * b < 0.0


def window_full(
    window: Window, stamps_ns: list[int], sizes: list[int], points: int | None = None
) -> bool:
    """True when the pending sets (oldest first) are to be decided now; ``points``: their
    distinct points (needed by the ``points`` rule)."""
    n = len(stamps_ns)
    if n == 0:
        return False
    if window.per_set or n >= window.max_sets:
        return True
    if window.observations is not None and sum(sizes) >= window.observations:
        return True
    if window.points is not None and points is not None and points >= window.points:
        return True
    return window.seconds is not None and (stamps_ns[-1] - stamps_ns[0]) >= window.seconds * 1e9


class WindowFov:
    """The union of the window's sensor views, in the frame of the pose the window is
    predicted from: ``sensors`` are each set's sensor pose in that frame."""

    def __init__(self, fov: FieldOfView, sensors: list[np.ndarray]) -> None:
        self.fov = fov
        self.sensors = sensors

    def contains(self, points_robot: np.ndarray, margin_m: np.ndarray | float = 0.0) -> np.ndarray:
        pts = np.asarray(points_robot, dtype=float).reshape(-1, 2)
        mask = np.zeros(pts.shape[0], dtype=bool)
        for sx, sy, sth in self.sensors:
            c, s = math.cos(sth), math.sin(sth)
            d = pts - (sx, sy)
            local = np.column_stack((c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]))
            mask |= np.asarray(self.fov.contains(local, margin_m), dtype=bool)
        return mask


def relative_pose(frame: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """``pose`` in the robot frame of ``frame`` (3,)."""
    c, s = math.cos(frame[2]), math.sin(frame[2])
    d = pose[:2] - frame[:2]
    return np.array(
        [c * d[0] + s * d[1], -s * d[0] + c * d[1], wrap_angle(float(pose[2] - frame[2]))]
    )


def mounted(model: ObservationModel, mount: np.ndarray) -> ObservationModel:
    return model if not np.any(mount) else MountedObservation(model, mount)


def compensate(
    base: ObservationModel,
    set_model: ObservationModel,
    set_pose: np.ndarray,
    frame_pose: np.ndarray,
    z: np.ndarray,
    r: np.ndarray,
    e_cov: np.ndarray,
    frame_is_older: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """Observations ``z`` (m, 2) of one set (model ``set_model`` at ``set_pose``) as seen by
    ``base`` from ``frame_pose``, and their covariances (m, 2, 2): the set's noise carried
    through the point, plus the odometry noise ``e_cov`` (3, 3, world-error form) between the
    two poses: through the point's dependence on the set's pose when the frame is older (the
    oldest clone), through the frame pose when it is newer (the current pose)."""
    m = z.shape[0]
    out = np.empty((m, 2))
    cov = np.empty((m, 2, 2))
    rs = noise_stack(r, m)
    for i in range(m):
        lm, g_pose, g_z = set_model.inverse(set_pose, z[i])
        zf, h_pose, h_lm = base.predict(frame_pose, lm)
        j = h_lm @ g_pose if frame_is_older else h_pose
        jz = h_lm @ g_z
        out[i] = zf
        c = j @ e_cov @ j.T + jz @ rs[i] @ jz.T
        cov[i] = 0.5 * (c + c.T)
    return out, cov


def group_points(
    base: ObservationModel, z: np.ndarray, cov: np.ndarray, set_of: list[int], gate: float
) -> list[list[int]]:
    """The window's observations (``z``, ``cov`` in one frame) grouped into the points they
    are: an observation joins the nearest earlier group within ``d' (C_i + C_g)^-1 d < gate``
    that has no observation of its set yet (two observations of one set are two points), else
    starts a group. Groups in order of their first observation."""
    groups: list[list[int]] = []
    sets: list[set[int]] = []
    for i in range(z.shape[0]):
        best, best_d = -1, gate
        for g, members in enumerate(groups):
            if set_of[i] in sets[g]:
                continue
            h = members[0]
            d = float(mahalanobis2(base.residual(z[i], z[h])[None], (cov[i] + cov[h])[None])[0])
            if d < best_d:
                best, best_d = g, d
        if best < 0:
            groups.append([i])
            sets.append({set_of[i]})
        else:
            groups[best].append(i)
            sets[best].add(set_of[i])
    return groups


def fuse_groups(
    base: ObservationModel, z: np.ndarray, cov: np.ndarray, groups: list[list[int]]
) -> tuple[np.ndarray, np.ndarray]:
    """One observation per group (g, 2) and its covariance (g, 2, 2): the information-weighted
    mean of its members about the first (residuals wrapped), covariance ``(sum C_i^-1)^-1``
    (the members' shared odometry noise is not modelled)."""
    out = np.empty((len(groups), 2))
    out_cov = np.empty((len(groups), 2, 2))
    for g, members in enumerate(groups):
        h = members[0]
        if len(members) == 1:
            out[g], out_cov[g] = z[h], cov[h]
            continue
        info = np.zeros((2, 2))
        vec = np.zeros(2)
        for i in members:
            a = np.linalg.inv(cov[i])
            info += a
            vec += a @ base.residual(z[i], z[h])
        c = np.linalg.inv(info)
        out[g] = base.residual(z[h] + c @ vec, np.zeros(2))  # the angle wrapped
        out_cov[g] = 0.5 * (c + c.T)
    return out, out_cov


@dataclass(frozen=True)
class CloneUpdate:
    """What :func:`clone_update` did: the new slots of the heads (in order), the joint NIS
    and each pairing's NIS of the update with the map pairs."""

    new_slots: list[int]
    joint_nis: float
    pair_nis: np.ndarray


def _update(
    x: np.ndarray, p: np.ndarray, rows: list[np.ndarray], z: np.ndarray, zhat: np.ndarray,
    h_pose: np.ndarray, h_lm: np.ndarray, lm_rows: np.ndarray, r: np.ndarray,
    base: ObservationModel,
) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """One batch EKF update of (x, p) with k observations: observation i depends on the pose
    rows ``rows[i]`` (3,) and the landmark rows ``lm_rows[i]``, ``lm_rows[i] + 1``."""
    k = z.shape[0]
    idx = np.unique(np.concatenate([np.concatenate(rows), lm_rows, lm_rows + 1]))
    where = {int(v): a for a, v in enumerate(idx)}
    h = np.zeros((2 * k, idx.size))
    for i in range(k):
        for col in range(3):
            h[2 * i : 2 * i + 2, where[int(rows[i][col])]] += h_pose[i][:, col]
        h[2 * i : 2 * i + 2, where[int(lm_rows[i])]] += h_lm[i][:, 0]
        h[2 * i : 2 * i + 2, where[int(lm_rows[i]) + 1]] += h_lm[i][:, 1]
    nu = base.residual(z, zhat).reshape(-1)
    pht = p[:, idx] @ h.T
    rb = scipy.linalg.block_diag(*noise_stack(r, k))
    s = h @ pht[idx, :] + rb
    s = 0.5 * (s + s.T)
    _, w1, y = whitened_gain(
        s, pht, nu, f"window innovation covariance S ({2 * k}x{2 * k}) is not positive definite")
    x = x + w1 @ y
    p = p - w1 @ w1.T
    blocks = s.reshape(k, 2, k, 2)[np.arange(k), :, np.arange(k), :]
    return x, 0.5 * (p + p.T), float(y @ y), mahalanobis2(nu.reshape(k, 2), blocks)


def clone_update(
    ekf: EkfSlam,
    state: WindowState,
    base: ObservationModel,
    models: list[ObservationModel],
    z: np.ndarray,
    r: np.ndarray,
    set_of: list[int],
    pairs: list[tuple[int, int]],
    heads: list[int],
    followers: dict[int, int],
) -> CloneUpdate:
    """The window's update over the state with the clones appended: the map ``pairs`` (scan
    index, slot), then the new landmarks ``heads`` initialised from their clones, then the
    ``followers`` (scan index -> head) as updates of their heads; the clones are then
    marginalised and the filter takes the result (:meth:`EkfSlam.replace_state`). ``z``, ``r``
    are the window's raw observations (each in its set's sensor model, ``models[set]``)."""
    n = ekf.x.shape[0]
    c = len(state.means)
    x = np.concatenate([ekf.x] + state.means)
    p = np.empty((n + 3 * c, n + 3 * c))
    p[:n, :n] = ekf.P
    if c:
        b = np.vstack(state.cross)  # (3c, n)
        p[n:, :n] = b
        p[:n, n:] = b.T
        p[n:, n:] = state.cov
    rs = noise_stack(r, z.shape[0])

    def clone_rows(i: int) -> np.ndarray:
        return n + 3 * state.sets[set_of[i]].clone + np.arange(3)

    def predict(obs: list[int], lm_rows: np.ndarray, xs: np.ndarray) -> tuple[np.ndarray, ...]:
        zh = np.empty((len(obs), 2))
        hp = np.empty((len(obs), 2, 3))
        hl = np.empty((len(obs), 2, 2))
        for a, i in enumerate(obs):
            pose = xs[clone_rows(i)]
            zz, hh, ll = models[set_of[i]].predict(pose, xs[lm_rows[a] : lm_rows[a] + 2])
            zh[a], hp[a], hl[a] = zz, hh, ll
        return zh, hp, hl

    joint, pair_nis = 0.0, np.zeros(0)
    if pairs:
        obs = [i for i, _ in pairs]
        lm_rows = ekf.landmark_rows(np.array([j for _, j in pairs]))
        zh, hp, hl = predict(obs, lm_rows, x)
        x, p, joint, pair_nis = _update(
            x, p, [clone_rows(i) for i in obs], z[obs], zh, hp, hl, lm_rows, rs[obs], base
        )
    head_rows: dict[int, int] = {}
    for i in heads:  # augmentation from the clone, all cross-covariances
        cr = clone_rows(i)
        lm, g_pose, g_z = models[set_of[i]].inverse(x[cr], z[i])
        m = x.shape[0]
        cross = g_pose @ p[cr, :]  # (2, m)
        own = g_pose @ p[np.ix_(cr, cr)] @ g_pose.T + g_z @ rs[i] @ g_z.T
        grown = np.empty((m + 2, m + 2))
        grown[:m, :m] = p
        grown[m:, :m] = cross
        grown[:m, m:] = cross.T
        grown[m:, m:] = 0.5 * (own + own.T)
        p = grown
        x = np.concatenate((x, lm))
        head_rows[i] = m
    if followers:
        obs = sorted(followers)
        lm_rows = np.array([head_rows[followers[i]] for i in obs], dtype=np.intp)
        zh, hp, hl = predict(obs, lm_rows, x)
        x, p, _, _ = _update(
            x, p, [clone_rows(i) for i in obs], z[obs], zh, hp, hl, lm_rows, rs[obs], base
        )
    keep = np.concatenate((np.arange(n), np.arange(n + 3 * c, x.shape[0]))).astype(np.intp)
    new_slots = ekf.replace_state(x[keep], p[np.ix_(keep, keep)], appended=len(heads))
    return CloneUpdate(new_slots, joint, pair_nis)


def view_at_oldest_clone(ekf: EkfSlam, state: WindowState, base: ObservationModel) -> EkfSlam:
    """A copy of the filter whose pose is the window's oldest clone (its covariance with the
    map and itself), observed by ``base`` (no mount): the frame the associator sees the
    window in. Its Jacobians are at the clone (a Jacobian policy's linearisation records are
    reset on the copy when it has them)."""
    view = ekf.copy()
    b = state.cross[0]
    view.x[:3] = state.means[0]
    view.P[:3, :] = b
    view.P[:, :3] = b.T
    view.P[:3, :3] = state.cov[:3, :3]
    view.observation = base
    if hasattr(view, "jacobians"):  # the FEJ policy (slam/ekf.py of the fej branch)
        view.jacobians = "standard"  # type: ignore[attr-defined]
    return view


def sensor_in_frame(frame_pose: np.ndarray, set_pose: np.ndarray, mount: np.ndarray) -> np.ndarray:
    """The sensor pose of a set (its robot pose (+) its mount) in the robot frame of
    ``frame_pose``."""
    sensor, _ = compose(set_pose, mount)
    return relative_pose(frame_pose, sensor)


__all__ = [
    "CloneUpdate",
    "Compensation",
    "Window",
    "WindowFov",
    "WindowSet",
    "WindowSettingsError",
    "WindowState",
    "clone_update",
    "compensate",
    "fuse_groups",
    "group_points",
    "sweep_turned",
    "window_full",
    "view_at_oldest_clone",
]
