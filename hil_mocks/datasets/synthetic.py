"""A synthetic MRCLAM-format dataset with known noise: the generated stand-in for the real one.

A robot drives piecewise-constant (v, omega) commands (changed every ``segment_s``) among 15
landmark posts; the truth is the exact arc integration of the commands. The odometry file
reports each command plus Gaussian noise (``odometry_v_sigma_mps`` / ``odometry_omega_sigma_radps``
per line), the measurement file the true range and bearing of every post within
``max_range_m`` and ``fov_rad`` plus Gaussian noise, and now and then another robot (subject 2,
a moving object). Times are exact milliseconds, as in MRCLAM. :func:`synthesize` gives the
arrays, :func:`write_mrclam` the five files.

Expected figures (what the importer should recover): range and bearing sigma = the noise
sigmas; odometry along-track rate q_x = v_sigma^2 * dt and heading rate q_theta =
omega_sigma^2 * dt (dt = the odometry period), since each line's error acts over one period.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hil_mocks.datasets.mrclam import (
    BARCODES_FILE,
    LANDMARKS_FILE,
    ROBOT_FILES,
    Landmark,
    MrclamData,
    MrclamFiles,
    arc_increment,
    wrap_angle,
)

#: subject -> barcode of Dataset6's Barcodes.dat (robots 1-5, landmarks 6-20)
BARCODES = {1: 5, 2: 14, 3: 41, 4: 32, 5: 23, 6: 63, 7: 81, 8: 7, 9: 70, 10: 45, 11: 27,
            12: 18, 13: 54, 14: 61, 15: 90, 16: 36, 17: 16, 18: 9, 19: 72, 20: 25}
HEADER = ("# UTIAS Multi-Robot Cooperative Localization and Mapping Dataset\n"
          "# synthetic (hil_mocks.datasets.synthetic)\n")


@dataclass(frozen=True)
class SyntheticConfig:
    duration_s: float = 120.0
    start_ms: int = 1_248_444_175_103
    odometry_period_ms: int = 10
    groundtruth_period_ms: int = 10
    groundtruth_offset_ms: int = 3
    measurement_period_ms: int = 200
    segment_s: float = 2.0
    speed_mps: float = 0.1
    max_turn_radps: float = 0.4
    arena_m: float = 2.0  # turn back towards the middle when this far from it
    max_range_m: float = 6.0
    fov_rad: float = 0.5
    range_sigma_m: float = 0.05
    bearing_sigma_rad: float = 0.02
    odometry_v_sigma_mps: float = 0.02
    odometry_omega_sigma_radps: float = 0.05
    robot_sighting_every: int = 7  # every Nth measurement time also sees robot 2
    seed: int = 0


@dataclass(frozen=True)
class Synthetic:
    """The generated data (times in integer ms since the epoch)."""

    config: SyntheticConfig
    landmarks: dict[int, tuple[float, float]]
    odo_t_ms: np.ndarray
    odo_v: np.ndarray  # reported (noisy)
    odo_w: np.ndarray
    gt_t_ms: np.ndarray
    gt_pose: np.ndarray  # (n, 3)
    meas_t_ms: np.ndarray
    meas_subject: np.ndarray
    meas_range: np.ndarray
    meas_bearing: np.ndarray

    @property
    def moving_measurements(self) -> int:
        return int(np.count_nonzero(self.meas_subject <= 5))


def _landmarks() -> dict[int, tuple[float, float]]:
    """15 posts on a 4.5 m square ring around the arena."""
    out = {}
    for i, subject in enumerate(range(6, 21)):
        a = 2 * math.pi * i / 15
        r = 3.2 if i % 2 else 3.8
        out[subject] = (round(r * math.cos(a), 8), round(r * math.sin(a), 8))
    return out


def synthesize(cfg: SyntheticConfig = SyntheticConfig()) -> Synthetic:
    rng = np.random.default_rng(cfg.seed)
    n = int(cfg.duration_s * 1000 // cfg.odometry_period_ms) + 1
    t_ms = cfg.start_ms + 12_000 + cfg.odometry_period_ms * np.arange(n, dtype=np.int64)
    per_seg = max(1, round(cfg.segment_s * 1000 / cfg.odometry_period_ms))
    dt = cfg.odometry_period_ms / 1000
    v_true = np.full(n, cfg.speed_mps)
    w_true = np.zeros(n)
    pose = np.zeros((n, 3))
    steps = np.arange(1, per_seg + 1)
    for k0 in range(0, n - 1, per_seg):  # one command per segment, integrated in closed form
        x, y, th = pose[k0]
        if math.hypot(x, y) > cfg.arena_m:  # turn towards the middle when far out
            to_mid = float(wrap_angle(np.array(math.atan2(-y, -x) - th)))
            w_seg = float(np.clip(to_mid / cfg.segment_s, -cfg.max_turn_radps,
                                  cfg.max_turn_radps))
        else:
            w_seg = float(rng.uniform(-cfg.max_turn_radps, cfg.max_turn_radps))
        k1 = min(k0 + per_seg, n - 1)
        w_true[k0:k1] = w_seg
        dx, dy, dth = arc_increment(v_true[k0], w_seg, steps[: k1 - k0] * dt)
        c, s = math.cos(th), math.sin(th)
        pose[k0 + 1:k1 + 1] = np.stack([x + c * dx - s * dy, y + s * dx + c * dy, th + dth],
                                       axis=1)
    v_rep = np.round(v_true + rng.normal(0, cfg.odometry_v_sigma_mps, n), 6)
    w_rep = np.round(w_true + rng.normal(0, cfg.odometry_omega_sigma_radps, n), 6)

    def true_pose(tq_ms: np.ndarray) -> np.ndarray:
        k = np.clip(np.searchsorted(t_ms, tq_ms, side="right") - 1, 0, n - 1)
        dx, dy, dth = arc_increment(v_true[k], w_true[k], (tq_ms - t_ms[k]) / 1000)
        c, s = np.cos(pose[k, 2]), np.sin(pose[k, 2])
        return np.stack([pose[k, 0] + c * dx - s * dy, pose[k, 1] + s * dx + c * dy,
                         wrap_angle(pose[k, 2] + dth)], axis=1)

    # the truth starts before and ends after the odometry, like MRCLAM's
    gt_t = np.arange(t_ms[0] - 500 + cfg.groundtruth_offset_ms, t_ms[-1] + 500,
                     cfg.groundtruth_period_ms, dtype=np.int64)
    gt_pose = np.round(true_pose(gt_t), 8)

    lms = _landmarks()
    subj = np.array(list(lms))
    lxy = np.array(list(lms.values()))
    m_t, m_s, m_r, m_b = [], [], [], []
    scan_t = np.arange(t_ms[0] + 200, t_ms[-1], cfg.measurement_period_ms, dtype=np.int64)
    poses = true_pose(scan_t)
    for j, (t, p) in enumerate(zip(scan_t, poses, strict=True)):
        d = lxy - p[:2]
        r = np.hypot(d[:, 0], d[:, 1])
        b = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - p[2])
        for i in np.flatnonzero((r <= cfg.max_range_m) & (np.abs(b) <= cfg.fov_rad)):
            m_t.append(t)
            m_s.append(int(subj[i]))
            m_r.append(r[i] + rng.normal(0, cfg.range_sigma_m))
            m_b.append(float(wrap_angle(np.array(b[i] + rng.normal(0, cfg.bearing_sigma_rad)))))
        if cfg.robot_sighting_every and j % cfg.robot_sighting_every == 0:
            m_t.append(t)
            m_s.append(2)
            m_r.append(float(rng.uniform(0.5, 4.0)))
            m_b.append(float(rng.uniform(-cfg.fov_rad, cfg.fov_rad)))
    return Synthetic(cfg, lms, t_ms, v_rep, w_rep, gt_t, gt_pose, np.array(m_t, dtype=np.int64),
                     np.array(m_s, dtype=np.int64), np.round(np.array(m_r), 6),
                     np.round(np.array(m_b), 6))


def _time(t_ms: int) -> str:
    return f"{t_ms // 1000}.{t_ms % 1000:03d}"


def write_mrclam(directory: str | Path, syn: Synthetic, robot: int = 1) -> Path:
    """Write the five files of ``robot`` into ``directory`` (created); returns it."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    (d / BARCODES_FILE).write_text(
        HEADER + "# Subject #    Barcode #\n"
        + "".join(f"{s:3d} \t {b:3d}\n" for s, b in BARCODES.items()))
    (d / LANDMARKS_FILE).write_text(
        HEADER + "# Subject #    x [m]    y [m]    x std-dev [m]    y std-dev [m]\n"
        + "".join(f"{s:3d} \t {x:.8f} \t {y:.8f} \t 0.00005000 \t 0.00020000\n"
                  for s, (x, y) in syn.landmarks.items()))
    (d / f"Robot{robot}_Odometry.dat").write_text(
        HEADER + "# Time [s]    forward velocity [m/s]    angular velocity[rad/s]\n"
        + "".join(f"{_time(int(t))} \t {v:.6f} \t {w:.6f}\n"
                  for t, v, w in zip(syn.odo_t_ms, syn.odo_v, syn.odo_w, strict=True)))
    (d / f"Robot{robot}_Groundtruth.dat").write_text(
        HEADER + "# Time [s]    x [m]    y [m]    orientation [rad]\n"
        + "".join(f"{_time(int(t))} \t {p[0]:.8f} \t {p[1]:.8f} \t {p[2]:.8f}\n"
                  for t, p in zip(syn.gt_t_ms, syn.gt_pose, strict=True)))
    (d / f"Robot{robot}_Measurement.dat").write_text(
        HEADER + "# Time [s]    Subject #    range [m]    bearing [rad]\n"
        + "".join(f"{_time(int(t))} \t {BARCODES[int(s)]:3d} \t {r:.6f} \t {b:.6f}\n"
                  for t, s, r, b in zip(syn.meas_t_ms, syn.meas_subject, syn.meas_range,
                                        syn.meas_bearing, strict=True)))
    return d


def as_data(syn: Synthetic, robot: int = 1) -> MrclamData:
    """The same data as :func:`write_mrclam` then :func:`read_mrclam` give, without files
    (the paths are names only): for estimator tests on long runs."""
    d = Path("synthetic")
    odo, meas, gt = (d / f"Robot{robot}_{k}.dat" for k in ROBOT_FILES)
    files = MrclamFiles(d, robot, odo, meas, gt, d / LANDMARKS_FILE, d / BARCODES_FILE)
    ns = 1_000_000
    return MrclamData(
        files=files, odo_t_ns=syn.odo_t_ms * ns, odo_v_mps=syn.odo_v, odo_omega_radps=syn.odo_w,
        gt_t_ns=syn.gt_t_ms * ns, gt_x_m=syn.gt_pose[:, 0], gt_y_m=syn.gt_pose[:, 1],
        gt_theta_rad=syn.gt_pose[:, 2], meas_t_ns=syn.meas_t_ms * ns,
        meas_barcode=np.array([BARCODES[int(s)] for s in syn.meas_subject], dtype=np.int64),
        meas_subject=syn.meas_subject, meas_range_m=syn.meas_range,
        meas_bearing_rad=syn.meas_bearing,
        meas_lines=np.arange(syn.meas_t_ms.size, dtype=np.int64) + 4,
        landmarks={s: Landmark(s, x, y, 5e-5, 2e-4) for s, (x, y) in syn.landmarks.items()},
        barcode_subject={b: s for s, b in BARCODES.items()})
