"""Camera-frame detections -> robot-frame (range, bearing) observations for the 2-D SLAM.

The head geometry (the simulator in ``hil_mocks.render`` uses the same convention):

    p_robot = t_mount + Rz(yaw_mount + pan) Ry(-(tilt_mount + tilt)) C p_cam

Robot frame: x forward, y left, z up (metres), bearings counter-clockwise positive. The head's
pan axis is vertical through (``x_m``, ``y_m``) on the robot, its optical centre at height
``z_m``; ``yaw_rad`` is the head's zero-pan direction on the robot, ``tilt_rad`` a fixed tilt
added to the head's own (positive = looking up). ``C`` maps the optical frame (x right, y down,
z forward) to the head frame (x forward, y left, z up). Not modelled: an optical centre off the
pan and tilt axes, a roll of the head.

The observation is the horizontal projection: ``range_m = hypot(x, y)``, ``bearing_rad =
atan2(y, x)`` of ``p_robot``. Its covariance is first order in the detection's 3x3 covariance,
the pan's and the tilt's standard deviations (inputs: the PTZ state's uncertainty at the
frame's stamp, e.g. ``|pan rate| * stamp uncertainty`` plus the encoder resolution).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from perception.detection import Detection
from perception.errors import SettingsError

#: optical frame (x right, y down, z forward) -> head frame (x forward, y left, z up)
OPTICAL_TO_HEAD = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@dataclass(frozen=True)
class HeadMount:
    """Where the PTZ head sits on the robot (metres, radians; see the module docstring)."""

    x_m: float = 0.0
    y_m: float = 0.0
    z_m: float = 0.5
    yaw_rad: float = 0.0
    tilt_rad: float = 0.0

    def __post_init__(self) -> None:
        for name in ("x_m", "y_m", "z_m", "yaw_rad", "tilt_rad"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise SettingsError(f"must be a finite number, got {v!r}", key=name)

    @classmethod
    def from_mapping(cls, cfg: Mapping[str, Any]) -> HeadMount:
        """From a config table (``[camera.mount]``): keys ``x_m``, ``y_m``, ``z_m``,
        ``yaw_deg`` or ``yaw_rad``, ``tilt_deg`` or ``tilt_rad``."""
        known = {"x_m", "y_m", "z_m", "yaw_rad", "yaw_deg", "tilt_rad", "tilt_deg"}
        unknown = set(cfg) - known
        if unknown:
            raise SettingsError(f"unknown mount keys {sorted(unknown)}; known {sorted(known)}",
                                key=sorted(unknown)[0])
        kw: dict[str, float] = {}
        for k in ("x_m", "y_m", "z_m"):
            if k in cfg:
                kw[k] = _num(cfg[k], k)
        for ang in ("yaw", "tilt"):
            if f"{ang}_rad" in cfg and f"{ang}_deg" in cfg:
                raise SettingsError("give radians or degrees, not both", key=f"{ang}_deg")
            if f"{ang}_deg" in cfg:
                kw[f"{ang}_rad"] = math.radians(_num(cfg[f"{ang}_deg"], f"{ang}_deg"))
            elif f"{ang}_rad" in cfg:
                kw[f"{ang}_rad"] = _num(cfg[f"{ang}_rad"], f"{ang}_rad")
        return cls(**kw)

    def head_rotation(self, pan_rad: float, tilt_rad: float) -> np.ndarray:
        """(3, 3) optical frame -> robot frame at this pan and tilt."""
        return rot_z(self.yaw_rad + pan_rad) @ rot_y(-(self.tilt_rad + tilt_rad)) @ OPTICAL_TO_HEAD

    @property
    def translation_m(self) -> np.ndarray:
        return np.array([self.x_m, self.y_m, self.z_m])


def _num(v: object, key: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise SettingsError(f"must be a number, got {v!r}", key=key)
    return float(v)


@dataclass(frozen=True, eq=False)
class RobotObservation:
    """One landmark in the robot frame: ``range_m`` (horizontal), ``bearing_rad`` (CCW from
    the robot's x axis), ``covariance`` (2, 2) of (range_m, bearing_rad), ``point_robot_m``
    (3,), and the detection's ``label``, ``true_id`` (ground truth only) and ``kind``."""

    range_m: float
    bearing_rad: float
    covariance: np.ndarray
    point_robot_m: np.ndarray
    label: str
    true_id: int | None
    kind: str
    detection: Detection | None = field(default=None, repr=False)


def to_robot_frame(
    detections: Iterable[Detection],
    pan_rad: float,
    tilt_rad: float,
    mount: HeadMount,
    *,
    pan_std_rad: float = 0.0,
    tilt_std_rad: float = 0.0,
) -> list[RobotObservation]:
    """Detections (optical frame) -> observations in the robot frame (module docstring).

    A detection with a non-finite point, or less than 1 mm from the pan axis horizontally (no
    bearing), is skipped: callers count ``len(detections) - len(result)``."""
    for name, v in (("pan_rad", pan_rad), ("tilt_rad", tilt_rad),
                    ("pan_std_rad", pan_std_rad), ("tilt_std_rad", tilt_std_rad)):
        if not math.isfinite(v):
            raise SettingsError(f"must be finite, got {v}", key=name)
    if pan_std_rad < 0 or tilt_std_rad < 0:
        raise SettingsError("standard deviations must be >= 0", key="pan_std_rad")
    R = mount.head_rotation(pan_rad, tilt_rad)
    yaw = mount.yaw_rad + pan_rad
    dR_tilt = None
    if tilt_std_rad:  # d R / d tilt: Rz * d(Ry(-(t0 + t)))/dt * C
        c, s = math.cos(-(mount.tilt_rad + tilt_rad)), math.sin(-(mount.tilt_rad + tilt_rad))
        dRy = -np.array([[-s, 0.0, c], [0.0, 0.0, 0.0], [-c, 0.0, -s]])
        dR_tilt = rot_z(yaw) @ dRy @ OPTICAL_TO_HEAD
    t = mount.translation_m
    # the detections kept (a finite point), their points (n, 3) and covariances (n, 3, 3); the
    # steps below are the per-detection ones (tests/perception's reference) on stacks: numpy's
    # matmul multiplies each matrix of a stack as it multiplies a lone one (the same routine
    # with the same strides), the elementwise steps are the same operations
    finite = [(d, q) for d in detections
              if all(map(math.isfinite, (q := np.asarray(d.point_cam_m, dtype=np.float64))
                         .tolist()))]
    if not finite:
        return []
    kept = [d for d, _ in finite]
    pc = np.array([q for _, q in finite])[:, :, None]
    p_head = R @ pc  # (n, 3, 1) relative to the mount point
    p = t + p_head[:, :, 0]
    xs: list[float] = []
    ys: list[float] = []
    rngs: list[float] = []
    rows: list[list[list[float]]] = []
    idx: list[int] = []
    for k, (x, y, _) in enumerate(p.tolist()):
        rng = math.hypot(x, y)
        if rng < 1e-3:
            continue
        idx.append(k)
        xs.append(x)
        ys.append(y)
        rngs.append(rng)
        rows.append([[x / rng, y / rng, 0.0], [-y / rng**2, x / rng**2, 0.0]])
    if not idx:
        return []
    if len(idx) < len(kept):
        kept = [kept[k] for k in idx]
        pc, p_head, p = pc[idx], p_head[idx], p[idx]
    Jp = np.array(rows)  # (n, 2, 3)
    C = np.array([d.cov_cam_m2 for d in kept], dtype=np.float64)
    cov = Jp @ R @ C @ R.T @ Jp.transpose(0, 2, 1)
    if pan_std_rad:
        dp = np.zeros((len(kept), 3, 1))  # e_z x p_head
        dp[:, 0] = -p_head[:, 1]
        dp[:, 1] = p_head[:, 0]
        g = (Jp @ dp)[:, :, 0]
        cov = cov + g[:, :, None] * g[:, None, :] * pan_std_rad**2  # (the outer products)
    if dR_tilt is not None:
        g = (Jp @ (dR_tilt @ pc))[:, :, 0]
        cov = cov + g[:, :, None] * g[:, None, :] * tilt_std_rad**2
    sym = 0.5 * (cov + cov.transpose(0, 2, 1))
    return [
        RobotObservation(rng, math.atan2(y, x), sym[k], p[k], det.label, det.true_id, det.kind,
                         det)
        for k, (det, x, y, rng) in enumerate(zip(kept, xs, ys, rngs))
    ]


def to_scan(observations: Sequence[RobotObservation], stamp_ns: int) -> Any:
    """A :class:`slam.association.base.Scan` (z = (range_m, bearing_rad), per-observation
    covariance, ``true_ids`` as ground-truth labels: -1 for a landmark without an id; the
    ``known`` baseline would take all -1 for one landmark, so score blobs by position)."""
    from slam.association.base import Scan

    m = len(observations)
    z = np.array([[o.range_m, o.bearing_rad] for o in observations]).reshape(m, 2)
    cov = np.array([o.covariance for o in observations]).reshape(m, 2, 2)
    ids = tuple(-1 if o.true_id is None else int(o.true_id) for o in observations)
    return Scan(z=z, noise_cov=cov, true_ids=ids, stamp_ns=int(stamp_ns))
