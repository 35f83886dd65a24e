"""UTIAS MRCLAM (Leung et al., 2011) -> a replayable MCAP log of the project's topics.

One dataset directory and one robot N: ``RobotN_Odometry.dat`` (time, v, omega),
``RobotN_Measurement.dat`` (time, *barcode*, range, bearing: the header says "Subject #" but the
values are barcodes), ``RobotN_Groundtruth.dat`` (time, x, y, heading; Vicon),
``Landmark_Groundtruth.dat`` (subject, x, y, x sigma, y sigma) and ``Barcodes.dat`` (subject,
barcode). Subjects 1 to 5 are the robots: measurements of them are moving objects.

What is written (docs/datasets.md has the contract):

- ``/odometry/wheels`` (``hil.WheelOdometry``): one message per odometry line after the first;
  message k, stamped ``t[k]``, holds line k-1's (v, omega), which MRCLAM's robots apply from
  ``t[k-1]`` on, and the pose increment over ``(t[k-1], t[k]]`` integrated exactly along the arc,
  with the covariance of :class:`OdometryNoise`.
- ``/perception/landmarks`` (``hil.LandmarkObservations``): one message per measurement time;
  ``true_id`` = the subject, ``label`` = ``"barcode B"`` (``"robot S (barcode B)"``), ``moving``
  for robots; covariance from :class:`MeasurementNoise`.
- ``/groundtruth/pose`` (``foxglove.PoseInFrame``): every ground-truth line;
  ``/groundtruth/landmarks`` (``foxglove.SceneUpdate``, one entity ``landmark/<subject>`` per
  landmark) and :data:`POINTS_TOPIC` (``foxglove.PointCloud``: x, y, z, true_id), once, at the
  log's first time.
- metadata ``hil.recorder``: the dataset, input hashes, counts, skipped lines, noise model.

Every line is checked; a bad one is a :class:`DatasetLineError` naming file and line, or, with
``skip_bad_lines``, skipped and counted (metadata and :class:`ImportReport`). Times are parsed
from their decimal text to integer ns exactly (no float multiplication).
"""

from __future__ import annotations

import hashlib
import heapq
import math
import re
import struct
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from hil_mocks.datasets.errors import (
    DatasetError,
    DatasetFileError,
    DatasetLineError,
    NoiseEstimateError,
)
from hil_mocks.datasets.robust import OUTLIER_SIGMAS, RobustStats, robust_stats

#: MRCLAM's robots are subjects 1 to 5 (their barcodes are seen by the other robots)
ROBOT_SUBJECTS = range(1, 6)
BARCODES_FILE = "Barcodes.dat"
LANDMARKS_FILE = "Landmark_Groundtruth.dat"
ROBOT_FILES = ("Odometry", "Measurement", "Groundtruth")
#: the truth landmarks as a point cloud (Rerun converts PointCloud, not SceneUpdate); not in
#: logs.topics.TOPICS (unlisted topics are allowed)
POINTS_TOPIC = "/groundtruth/landmarks/points"
MAP_FRAME = "map"
#: a measurement or window end is compared with the truth only where the two ground-truth
#: samples around it are at most this far apart. Measured on Dataset6: the Vicon samples are
#: 16 ms apart (median), robot 1 has 9 gaps over 0.1 s (longest 0.33 s)
TRUTH_MAX_GAP_S = 0.1
#: window of the odometry residuals. Measured on Dataset6: 94 % (robot 1) and 99 % (robot 2)
#: of the intervals between measurement times are <= 1 s, the horizon a filter predicts over
DEFAULT_ODOMETRY_WINDOW_S = 1.0
#: fewest residuals a noise estimate is made from (else NoiseEstimateError)
MIN_MEASUREMENT_RESIDUALS = 20
MIN_ODOMETRY_WINDOWS = 10
#: at most this many skipped lines are listed one by one in the metadata (all are counted)
MAX_LISTED_SKIPS = 1000
#: what a measurement of a barcode not in Barcodes.dat becomes: a bad line (``error``: it stops
#: the import, or is skipped and counted with skip_bad_lines) or an unlabelled observation
#: (``unlabelled``: no true id, not moving, counted as ``observations.unlabelled``)
UNKNOWN_BARCODE_POLICIES = ("error", "unlabelled")
#: the subject of an unlabelled measurement
UNLABELLED = -1
SKIP_HINT = " (--skip-bad-lines skips and counts such lines)"
ODOMETRY_CONVENTION = ("message k (stamp t[k]) holds line k-1's (v, omega), applied over "
                       "(t[k-1], t[k]]; the increment is that arc, integrated exactly")
NOISE_METHOD = ("residuals of the measurements against the truth (pose interpolated at the "
                "measurement time, landmark truth); sigma = 1.4826 * MAD about the median; "
                f"outliers = residuals beyond {OUTLIER_SIGMAS:g} sigma")
ODOMETRY_NOISE_METHOD = ("relative pose over back-to-back windows (odometry integrated minus "
                         "truth, in the frame at the window start); q = sigma^2 / window; "
                         "message covariance diag(q_x, q_y, q_theta) * dt")
MOVING_CONTRACT = ("observations with moving=true are robots (subjects 1-5), not landmarks: "
                   "a SLAM runner keeps them out of the map unless asked")

_TIME = re.compile(r"(\d+)(?:\.(\d*))?\Z")
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?\Z")
_INT = re.compile(r"\d+\Z")
_NON_FINITE = {"nan", "inf", "infinity"}
_ROBOT_FILE = re.compile(r"Robot(\d+)_Odometry\.dat\Z")


# ---- files ---------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class MrclamFiles:
    """The five files of one robot of one dataset directory."""

    directory: Path
    robot: int
    odometry: Path
    measurement: Path
    groundtruth: Path
    landmarks: Path
    barcodes: Path

    @property
    def all(self) -> tuple[Path, ...]:
        return (self.odometry, self.measurement, self.groundtruth, self.landmarks, self.barcodes)


def robots_in(directory: str | Path) -> list[int]:
    """The robot numbers N with a ``RobotN_Odometry.dat`` in ``directory``."""
    found = []
    for p in Path(directory).iterdir():
        m = _ROBOT_FILE.match(p.name)
        if m:
            found.append(int(m.group(1)))
    return sorted(found)


def find_files(directory: str | Path, robot: int) -> MrclamFiles:
    """The files of ``robot`` in ``directory``, all present, else :class:`DatasetFileError`."""
    d = Path(directory)
    if not d.exists():
        raise DatasetFileError(f"{d}: no such directory")
    if not d.is_dir():
        raise DatasetFileError(f"{d}: not a directory (an MRCLAM dataset directory is expected)")
    if robot not in ROBOT_SUBJECTS:
        raise DatasetFileError(f"robot {robot}: MRCLAM's robots are 1 to 5")
    per_robot = [d / f"Robot{robot}_{kind}.dat" for kind in ROBOT_FILES]
    if not any(p.exists() for p in per_robot):
        there = ", ".join(map(str, robots_in(d))) or "none"
        raise DatasetFileError(f"{d}: no robot {robot} (no Robot{robot}_*.dat; robots there: "
                               f"{there})")
    shared = [d / LANDMARKS_FILE, d / BARCODES_FILE]
    for p in (*per_robot, *shared):
        if not p.exists():
            raise DatasetFileError(f"{p}: missing (an MRCLAM dataset has {BARCODES_FILE}, "
                                   f"{LANDMARKS_FILE} and RobotN_{{Odometry,Measurement,"
                                   "Groundtruth}.dat)")
        if not p.is_file():
            raise DatasetFileError(f"{p}: not a file")
    return MrclamFiles(d, robot, *per_robot, *shared)


# ---- lines ---------------------------------------------------------------------------------
class _Bad(Exception):
    """A malformed field or line (internal: becomes a DatasetLineError or a skip)."""

    def __init__(self, reason: str) -> None:
        self.reason = reason


@dataclass(frozen=True, slots=True)
class SkippedLine:
    """A line left out with ``skip_bad_lines``: file name, 1-based line number, why."""

    file: str
    line: int
    reason: str

    def __str__(self) -> str:
        return f"{self.file}:{self.line}: {self.reason}"


def time_ns(text: str) -> int:
    """``"1248444187.156"`` -> 1248444187156000000: decimal seconds to integer ns, exactly."""
    m = _TIME.match(text)
    if m is None:
        if text.lower().lstrip("+-") in _NON_FINITE:
            raise _Bad(f"time {text!r} is not a finite number")
        raise _Bad(f"time {text!r} is not a number of seconds >= 0")
    frac = m.group(2) or ""
    if len(frac) > 9:
        raise _Bad(f"time {text} has more than 9 decimals (finer than 1 ns)")
    return int(m.group(1)) * 1_000_000_000 + int(frac.ljust(9, "0"))


def format_s(t_ns: int) -> str:
    """Integer ns as decimal seconds, exactly (trailing zeros dropped, at least ms)."""
    s, ns = divmod(int(t_ns), 1_000_000_000)
    frac = f"{ns:09d}".rstrip("0")
    return f"{s}.{frac.ljust(3, '0')}"


def _float(text: str, what: str) -> float:
    if _NUMBER.match(text) is None:
        if text.lower().lstrip("+-") in _NON_FINITE:
            raise _Bad(f"{what} {text!r} is not a finite number")
        raise _Bad(f"{what} {text!r} is not a number")
    value = float(text)
    if not math.isfinite(value):
        raise _Bad(f"{what} {text!r} is not a finite number")
    return value


def _int(text: str, what: str) -> int:
    if _INT.match(text) is None:
        raise _Bad(f"{what} {text!r} is not a whole number >= 0")
    return int(text)


def _read_text(path: Path) -> str:
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise DatasetFileError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if not raw.strip():
        raise DatasetFileError(f"{path}: empty file")
    try:
        return raw.decode("utf-8-sig")  # a byte-order mark (Windows editors) is no data
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        raise DatasetLineError(path, line, "not UTF-8 text") from None


@dataclass
class _Rows:
    rows: list[tuple[Any, ...]]
    lines: list[int]


def _scan(
    path: Path,
    columns: tuple[str, ...],
    parse: Callable[[list[str]], tuple[Any, ...]],
    *,
    order: str | None,
    skipped: list[SkippedLine] | None,
) -> _Rows:
    """Parse every data line of ``path`` (``#`` comment lines and blank lines hold no data).
    ``order``: ``"nondecreasing"`` / ``"increasing"`` checks the time in column 0.
    ``skipped``: a list to collect bad lines in (tolerant), or None (strict: raise)."""
    text = _read_text(path)
    rows: list[tuple[Any, ...]] = []
    lines: list[int] = []
    last_t: int | None = None
    hint = SKIP_HINT if skipped is None and order is not None else ""
    for no, raw in enumerate(text.split("\n"), 1):
        s = raw.strip()
        if not s or s.startswith("#"):
            continue
        fields = s.split()
        try:
            if len(fields) != len(columns):
                raise _Bad(f"{len(fields)} fields, expected {len(columns)} "
                           f"({', '.join(columns)})")
            row = parse(fields)
            if order is not None and last_t is not None:
                t = row[0]
                if t < last_t:
                    raise _Bad(f"time goes backwards ({format_s(t)} s after "
                               f"{format_s(last_t)} s)")
                if order == "increasing" and t == last_t:
                    raise _Bad(f"time does not increase ({format_s(t)} s twice)")
        except _Bad as bad:
            if skipped is None:
                raise DatasetLineError(path, no, bad.reason, hint) from None
            skipped.append(SkippedLine(path.name, no, bad.reason))
            continue
        if order is not None:
            last_t = row[0]
        rows.append(row)
        lines.append(no)
    if not rows:
        raise DatasetFileError(f"{path}: no data lines")
    return _Rows(rows, lines)


# ---- the dataset in memory ---------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Landmark:
    subject: int
    x_m: float
    y_m: float
    x_sigma_m: float
    y_sigma_m: float


@dataclass
class MrclamData:
    """One robot's data, checked. Times are int64 ns since the epoch; ``*_lines`` are the
    1-based line numbers the rows came from."""

    files: MrclamFiles
    odo_t_ns: np.ndarray
    odo_v_mps: np.ndarray
    odo_omega_radps: np.ndarray
    gt_t_ns: np.ndarray
    gt_x_m: np.ndarray
    gt_y_m: np.ndarray
    gt_theta_rad: np.ndarray
    meas_t_ns: np.ndarray
    meas_barcode: np.ndarray
    meas_subject: np.ndarray
    meas_range_m: np.ndarray
    meas_bearing_rad: np.ndarray
    meas_lines: np.ndarray
    landmarks: dict[int, Landmark]
    barcode_subject: dict[int, int]
    skipped: list[SkippedLine] = field(default_factory=list)
    data_lines: dict[str, int] = field(default_factory=dict)

    @property
    def meas_moving(self) -> np.ndarray:
        return np.isin(self.meas_subject, list(ROBOT_SUBJECTS))

    @property
    def meas_unlabelled(self) -> np.ndarray:
        """Measurements of barcodes not in Barcodes.dat, kept (``unknown_barcodes``)."""
        return self.meas_subject == UNLABELLED


def _parse_barcodes(path: Path) -> dict[int, int]:
    rows = _scan(path, ("subject", "barcode"),
                 lambda f: (_int(f[0], "subject"), _int(f[1], "barcode")),
                 order=None, skipped=None)
    subjects: dict[int, int] = {}
    by_barcode: dict[int, int] = {}
    for (subject, barcode), no in zip(rows.rows, rows.lines, strict=True):
        if subject in subjects:
            raise DatasetLineError(path, no, f"subject {subject} listed twice")
        if barcode in by_barcode:
            raise DatasetLineError(path, no, f"barcode {barcode} listed twice (subjects "
                                   f"{by_barcode[barcode]} and {subject})")
        subjects[subject] = barcode
        by_barcode[barcode] = subject
    return by_barcode


def _parse_landmarks(path: Path) -> dict[int, Landmark]:
    def parse(f: list[str]) -> tuple[Any, ...]:
        subject = _int(f[0], "subject")
        if subject in ROBOT_SUBJECTS:
            raise _Bad(f"subject {subject} is a robot (1-5), not a landmark")
        x, y = _float(f[1], "x"), _float(f[2], "y")
        sx, sy = _float(f[3], "x std-dev"), _float(f[4], "y std-dev")
        if sx < 0 or sy < 0:
            raise _Bad("a standard deviation is negative")
        return subject, x, y, sx, sy

    rows = _scan(path, ("subject", "x", "y", "x std-dev", "y std-dev"), parse, order=None,
                 skipped=None)
    out: dict[int, Landmark] = {}
    for row, no in zip(rows.rows, rows.lines, strict=True):
        if row[0] in out:
            raise DatasetLineError(path, no, f"landmark {row[0]} listed twice")
        out[row[0]] = Landmark(*row)
    return dict(sorted(out.items()))


def read_mrclam(directory: str | Path, robot: int, *, skip_bad_lines: bool = False,
                unknown_barcodes: str = "error") -> MrclamData:
    """Read and check one robot of an MRCLAM dataset directory (nothing is written).
    ``unknown_barcodes``: one of :data:`UNKNOWN_BARCODE_POLICIES`."""
    if unknown_barcodes not in UNKNOWN_BARCODE_POLICIES:
        raise ValueError(f"unknown_barcodes={unknown_barcodes!r}: one of "
                         f"{', '.join(UNKNOWN_BARCODE_POLICIES)}")
    files = find_files(directory, robot)
    barcode_subject = _parse_barcodes(files.barcodes)
    landmarks = _parse_landmarks(files.landmarks)
    for subject in landmarks:
        if subject not in barcode_subject.values():
            raise DatasetFileError(f"{files.landmarks}: landmark {subject} has no barcode in "
                                   f"{files.barcodes}")
    skipped: list[SkippedLine] | None = [] if skip_bad_lines else None

    odo = _scan(files.odometry, ("time", "v", "omega"),
                lambda f: (time_ns(f[0]), _float(f[1], "forward velocity"),
                           _float(f[2], "angular velocity")),
                order="nondecreasing", skipped=skipped)

    def parse_gt(f: list[str]) -> tuple[Any, ...]:
        return (time_ns(f[0]), _float(f[1], "x"), _float(f[2], "y"),
                _float(f[3], "orientation"))

    gt = _scan(files.groundtruth, ("time", "x", "y", "orientation"), parse_gt,
               order="increasing", skipped=skipped)

    def parse_meas(f: list[str]) -> tuple[Any, ...]:
        t = time_ns(f[0])
        barcode = _int(f[1], "barcode")
        subject = barcode_subject.get(barcode)
        if subject is None and unknown_barcodes == "unlabelled":
            subject = UNLABELLED
        if subject is None:
            raise _Bad(f"unknown barcode {barcode} (not in {BARCODES_FILE})")
        if subject != UNLABELLED and subject not in landmarks and subject not in ROBOT_SUBJECTS:
            raise _Bad(f"barcode {barcode} is subject {subject}: neither a robot (1-5) nor a "
                       f"landmark of {LANDMARKS_FILE}")
        r = _float(f[2], "range")
        if r < 0:
            raise _Bad(f"range {f[2]} is negative")
        b = _float(f[3], "bearing")
        if abs(b) > math.pi + 1e-9:
            raise _Bad(f"bearing {f[3]} is outside [-pi, pi]")
        return t, barcode, subject, r, b

    meas = _scan(files.measurement, ("time", "barcode", "range", "bearing"), parse_meas,
                 order="nondecreasing", skipped=skipped)

    def col(rows: _Rows, i: int, dtype: Any) -> np.ndarray:
        return np.array([r[i] for r in rows.rows], dtype=dtype)

    return MrclamData(
        files=files,
        odo_t_ns=col(odo, 0, np.int64), odo_v_mps=col(odo, 1, float),
        odo_omega_radps=col(odo, 2, float),
        gt_t_ns=col(gt, 0, np.int64), gt_x_m=col(gt, 1, float), gt_y_m=col(gt, 2, float),
        gt_theta_rad=col(gt, 3, float),
        meas_t_ns=col(meas, 0, np.int64), meas_barcode=col(meas, 1, np.int64),
        meas_subject=col(meas, 2, np.int64), meas_range_m=col(meas, 3, float),
        meas_bearing_rad=col(meas, 4, float), meas_lines=np.array(meas.lines, dtype=np.int64),
        landmarks=landmarks, barcode_subject=barcode_subject,
        skipped=list(skipped or ()),
        data_lines={files.odometry.name: len(odo.rows), files.groundtruth.name: len(gt.rows),
                    files.measurement.name: len(meas.rows)},
    )


# ---- geometry ------------------------------------------------------------------------------
def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles to [-pi, pi)."""
    return np.asarray((np.asarray(a) + math.pi) % (2 * math.pi) - math.pi)


def arc_increment(v_mps: ArrayLike, omega_radps: ArrayLike, dt_s: ArrayLike
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pose increment (dx, dy, dtheta) in the frame of the start pose after driving
    ``v``, ``omega`` for ``dt``: exact along the arc (the series near omega * dt = 0)."""
    v, w, dt = (np.asarray(a, dtype=float) for a in (v_mps, omega_radps, dt_s))
    dth = w * dt
    s = v * dt
    small = np.abs(dth) < 1e-6
    safe = np.where(small, 1.0, dth)
    sinc = np.where(small, 1.0 - dth * dth / 6.0, np.sin(dth) / safe)
    cosc = np.where(small, dth / 2.0 - dth**3 / 24.0, (1.0 - np.cos(dth)) / safe)
    return s * sinc, s * cosc, dth


def truth_at(data: MrclamData, t_ns: np.ndarray) -> tuple[np.ndarray, ...]:
    """The ground-truth pose at ``t_ns`` (linear in x, y, heading along the shorter turn) and
    ``ok``: inside the truth's span, the samples around it at most :data:`TRUTH_MAX_GAP_S`
    apart."""
    tg = data.gt_t_ns
    t = np.asarray(t_ns, dtype=np.int64)
    if tg.size < 2:
        nan = np.full(t.shape, np.nan)
        return nan, nan, nan, np.zeros(t.shape, dtype=bool)
    b = np.clip(np.searchsorted(tg, t, side="right"), 1, tg.size - 1)
    a = b - 1
    gap = tg[b] - tg[a]
    f = (t - tg[a]) / gap
    x = data.gt_x_m[a] + f * (data.gt_x_m[b] - data.gt_x_m[a])
    y = data.gt_y_m[a] + f * (data.gt_y_m[b] - data.gt_y_m[a])
    th = wrap_angle(data.gt_theta_rad[a] + f * wrap_angle(data.gt_theta_rad[b]
                                                          - data.gt_theta_rad[a]))
    ok = (t >= tg[0]) & (t <= tg[-1]) & (gap <= round(TRUTH_MAX_GAP_S * 1e9))
    return x, y, th, ok


# ---- noise ---------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class MeasurementNoise:
    """Range and bearing residual statistics of the landmark measurements that have truth
    (``no_truth``: landmark measurements without; ``moving``: robot measurements, not used)."""

    range_m: RobustStats
    bearing_rad: RobustStats
    no_truth: int
    moving: int

    @property
    def covariance(self) -> tuple[float, float, float, float]:
        """The 2x2 covariance of (range, bearing), row-major, every observation gets."""
        return (self.range_m.sigma**2, 0.0, 0.0, self.bearing_rad.sigma**2)


@dataclass(frozen=True, slots=True)
class OdometryNoise:
    """Residuals of the odometry over ``windows`` back-to-back windows of ``window_s`` against
    the truth, in the frame at each window's start: along (x), across (y), heading."""

    window_s: float
    windows: int
    x_m: RobustStats
    y_m: RobustStats
    theta_rad: RobustStats

    @property
    def rates(self) -> tuple[float, float, float]:
        """Diffusion rates q = sigma^2 / window (m^2/s, m^2/s, rad^2/s)."""
        return (self.x_m.sigma**2 / self.window_s, self.y_m.sigma**2 / self.window_s,
                self.theta_rad.sigma**2 / self.window_s)

    def covariance(self, dt_s: float) -> tuple[float, ...]:
        """The 3x3 covariance of one increment over ``dt_s`` (row-major):
        diag(q_x, q_y, q_theta) * dt."""
        qx, qy, qt = self.rates
        return (qx * dt_s, 0.0, 0.0, 0.0, qy * dt_s, 0.0, 0.0, 0.0, qt * dt_s)


def measurement_residuals(data: MrclamData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(range residual, bearing residual, usable) per measurement: measured minus predicted
    from the interpolated truth pose and the landmark's truth; usable = a landmark with truth."""
    x, y, th, ok = truth_at(data, data.meas_t_ns)
    n = data.meas_subject.size
    lx = np.full(n, np.nan)
    ly = np.full(n, np.nan)
    is_lm = np.zeros(n, dtype=bool)
    for subject, lm in data.landmarks.items():
        sel = data.meas_subject == subject
        lx[sel], ly[sel] = lm.x_m, lm.y_m
        is_lm |= sel
    with np.errstate(invalid="ignore"):
        r_hat = np.hypot(lx - x, ly - y)
        b_hat = wrap_angle(np.arctan2(ly - y, lx - x) - th)
        er = data.meas_range_m - r_hat
        eb = wrap_angle(data.meas_bearing_rad - b_hat)
    return er, eb, is_lm & ok


def estimate_measurement_noise(data: MrclamData) -> MeasurementNoise:
    er, eb, use = measurement_residuals(data)
    moving = int(np.count_nonzero(data.meas_moving))
    landmark = int(np.count_nonzero(np.isin(data.meas_subject, list(data.landmarks))))
    used = int(np.count_nonzero(use))
    if used < MIN_MEASUREMENT_RESIDUALS:
        raise NoiseEstimateError(
            f"{data.files.measurement}: only {used} of {landmark} landmark measurements have "
            f"ground truth within {TRUTH_MAX_GAP_S:g} s: cannot estimate the range and bearing "
            f"noise (needs {MIN_MEASUREMENT_RESIDUALS})")
    return MeasurementNoise(robust_stats(er[use]), robust_stats(eb[use]), landmark - used,
                            moving)


def _dead_reckoning(data: MrclamData) -> tuple[np.ndarray, ...]:
    """Odometry poses at each odometry time, from (0, 0, 0) at the first (heading unwrapped)."""
    dt = np.diff(data.odo_t_ns) / 1e9
    dx, dy, dth = arc_increment(data.odo_v_mps[:-1], data.odo_omega_radps[:-1], dt)
    th = np.concatenate([[0.0], np.cumsum(dth)])
    c, s = np.cos(th[:-1]), np.sin(th[:-1])
    x = np.concatenate([[0.0], np.cumsum(c * dx - s * dy)])
    y = np.concatenate([[0.0], np.cumsum(s * dx + c * dy)])
    return x, y, th


def _odometry_pose_at(data: MrclamData, dr: tuple[np.ndarray, ...], t_ns: np.ndarray
                      ) -> tuple[np.ndarray, ...]:
    to = data.odo_t_ns
    k = np.clip(np.searchsorted(to, t_ns, side="right") - 1, 0, to.size - 1)
    dx, dy, dth = arc_increment(data.odo_v_mps[k], data.odo_omega_radps[k],
                                (t_ns - to[k]) / 1e9)
    x, y, th = dr
    c, s = np.cos(th[k]), np.sin(th[k])
    return x[k] + c * dx - s * dy, y[k] + s * dx + c * dy, th[k] + dth


def _relative(a: tuple[np.ndarray, ...], b: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
    """Pose b in the frame of pose a (x forward along a's heading)."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    c, s = np.cos(a[2]), np.sin(a[2])
    return c * dx + s * dy, -s * dx + c * dy, b[2] - a[2]


def odometry_residuals(data: MrclamData, window_s: float) -> tuple[np.ndarray, ...]:
    """(along, across, heading) residuals of the odometry's relative pose over back-to-back
    windows of ``window_s`` against the truth's, for windows whose two ends have truth."""
    if not window_s > 0:
        raise DatasetError(f"odometry window must be > 0 s, got {window_s}")
    w_ns = round(window_s * 1e9)
    lo = max(int(data.odo_t_ns[0]), int(data.gt_t_ns[0]))
    hi = min(int(data.odo_t_ns[-1]), int(data.gt_t_ns[-1]))
    if data.odo_t_ns.size < 2 or hi - lo < w_ns:
        empty = np.zeros(0)
        return empty, empty, empty
    starts = lo + w_ns * np.arange((hi - lo) // w_ns, dtype=np.int64)
    ends = starts + w_ns
    ga, gb = truth_at(data, starts), truth_at(data, ends)
    ok = ga[3] & gb[3]
    dr = _dead_reckoning(data)
    ro = _relative(_odometry_pose_at(data, dr, starts[ok]), _odometry_pose_at(data, dr, ends[ok]))
    rt = _relative(tuple(g[ok] for g in ga[:3]), tuple(g[ok] for g in gb[:3]))
    return ro[0] - rt[0], ro[1] - rt[1], wrap_angle(ro[2] - rt[2])


def estimate_odometry_noise(data: MrclamData, window_s: float = DEFAULT_ODOMETRY_WINDOW_S
                            ) -> OdometryNoise:
    ex, ey, et = odometry_residuals(data, window_s)
    if ex.size < MIN_ODOMETRY_WINDOWS:
        raise NoiseEstimateError(
            f"{data.files.odometry}: only {ex.size} windows of {window_s:g} s have odometry "
            f"and ground truth: cannot estimate the odometry noise (needs "
            f"{MIN_ODOMETRY_WINDOWS})")
    return OdometryNoise(window_s, int(ex.size), robust_stats(ex), robust_stats(ey),
                         robust_stats(et))


# ---- messages ------------------------------------------------------------------------------
def _timestamp(t_ns: int) -> Any:
    from google.protobuf.timestamp_pb2 import Timestamp

    return Timestamp(seconds=t_ns // 1_000_000_000, nanos=t_ns % 1_000_000_000)


def _pose(x: float, y: float, theta: float) -> Any:
    from foxglove_schemas_protobuf.Pose_pb2 import Pose
    from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

    return Pose(position=Vector3(x=x, y=y, z=0.0),
                orientation=Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2),
                                       w=math.cos(theta / 2)))


def _odometry_messages(data: MrclamData, noise: OdometryNoise) -> Iterator[tuple[int, Any]]:
    from logs.schemas import WheelOdometry

    t = data.odo_t_ns
    dt = np.diff(t) / 1e9
    v, w = data.odo_v_mps[:-1], data.odo_omega_radps[:-1]
    dx, dy, dth = arc_increment(v, w, dt)
    for k in range(dt.size):
        stamp = int(t[k + 1])
        yield stamp, WheelOdometry(
            stamp_ns=stamp, v_mps=float(v[k]), omega_radps=float(w[k]), dx_m=float(dx[k]),
            dy_m=float(dy[k]), dtheta_rad=float(dth[k]),
            covariance=noise.covariance(float(dt[k])), frame_counter=-1)


def observation_label(barcode: int, subject: int) -> str:
    if subject == UNLABELLED:
        return f"barcode {barcode} (unknown)"
    if subject in ROBOT_SUBJECTS:
        return f"robot {subject} (barcode {barcode})"
    return f"barcode {barcode}"


def _observation_messages(data: MrclamData, noise: MeasurementNoise
                          ) -> Iterator[tuple[int, Any]]:
    from logs.schemas import LandmarkObservation, LandmarkObservations

    cov = noise.covariance
    t = data.meas_t_ns
    n = t.size
    i = 0
    while i < n:
        j = i
        while j < n and t[j] == t[i]:
            j += 1
        obs = []
        for k in range(i, j):
            subject = int(data.meas_subject[k])
            obs.append(LandmarkObservation(
                range_m=float(data.meas_range_m[k]), bearing_rad=float(data.meas_bearing_rad[k]),
                covariance=cov, label=observation_label(int(data.meas_barcode[k]), subject),
                true_id=None if subject == UNLABELLED else subject,
                moving=subject in ROBOT_SUBJECTS))
        stamp = int(t[i])
        yield stamp, LandmarkObservations(stamp_ns=stamp, observations=tuple(obs))
        i = j


def _pose_messages(data: MrclamData) -> Iterator[tuple[int, Any]]:
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame

    for t, x, y, th in zip(data.gt_t_ns.tolist(), data.gt_x_m.tolist(), data.gt_y_m.tolist(),
                           data.gt_theta_rad.tolist(), strict=True):
        yield t, PoseInFrame(timestamp=_timestamp(t), frame_id=MAP_FRAME, pose=_pose(x, y, th))


#: size of the truth landmarks' spheres (display only: the posts' own size is not in the data)
LANDMARK_DISPLAY_SIZE_M = 0.15


def landmark_scene(landmarks: dict[int, Landmark], t_ns: int) -> Any:
    """The truth landmarks as a ``foxglove.SceneUpdate``: entity ``landmark/<subject>`` with a
    sphere, a text label and metadata ``true_id``, ``x_sigma_m``, ``y_sigma_m``."""
    from foxglove_schemas_protobuf.Color_pb2 import Color
    from foxglove_schemas_protobuf.KeyValuePair_pb2 import KeyValuePair
    from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from foxglove_schemas_protobuf.SpherePrimitive_pb2 import SpherePrimitive
    from foxglove_schemas_protobuf.TextPrimitive_pb2 import TextPrimitive
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

    color = Color(r=0.2, g=0.8, b=0.2, a=0.9)
    size = LANDMARK_DISPLAY_SIZE_M
    entities = []
    for subject, lm in landmarks.items():
        entities.append(SceneEntity(
            timestamp=_timestamp(t_ns), frame_id=MAP_FRAME, id=f"landmark/{subject}",
            spheres=[SpherePrimitive(pose=_pose(lm.x_m, lm.y_m, 0.0),
                                     size=Vector3(x=size, y=size, z=size), color=color)],
            texts=[TextPrimitive(pose=_pose(lm.x_m, lm.y_m + size, 0.0), billboard=True,
                                 font_size=12.0, scale_invariant=True, color=color,
                                 text=str(subject))],
            metadata=[KeyValuePair(key="true_id", value=str(subject)),
                      KeyValuePair(key="x_sigma_m", value=repr(lm.x_sigma_m)),
                      KeyValuePair(key="y_sigma_m", value=repr(lm.y_sigma_m))]))
    return SceneUpdate(entities=entities)


#: fields of the point cloud: x, y, z float32 and true_id uint32 (16 bytes a point)
_POINT = struct.Struct("<fffI")


def landmark_points(landmarks: dict[int, Landmark], t_ns: int) -> Any:
    """The truth landmarks as a ``foxglove.PointCloud`` in subject order."""
    from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField as F
    from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud

    fields = [F(name="x", offset=0, type=F.FLOAT32), F(name="y", offset=4, type=F.FLOAT32),
              F(name="z", offset=8, type=F.FLOAT32), F(name="true_id", offset=12, type=F.UINT32)]
    data = b"".join(_POINT.pack(lm.x_m, lm.y_m, 0.0, s) for s, lm in landmarks.items())
    return PointCloud(timestamp=_timestamp(t_ns), frame_id=MAP_FRAME, pose=_pose(0.0, 0.0, 0.0),
                      point_stride=_POINT.size, fields=fields, data=data)


# ---- import --------------------------------------------------------------------------------
TOPIC_ORDER = ("/groundtruth/landmarks", POINTS_TOPIC, "/groundtruth/pose", "/odometry/wheels",
               "/perception/landmarks")


@dataclass(frozen=True)
class ImportReport:
    """What :func:`import_mrclam` wrote and measured."""

    output: Path
    dataset: str
    robot: int
    counts: dict[str, int]
    landmarks: int
    observations: int
    moving_by_subject: dict[int, int]
    start_ns: int
    end_ns: int
    truth_start_ns: int
    truth_end_ns: int
    measurement_noise: MeasurementNoise
    odometry_noise: OdometryNoise
    skipped: list[SkippedLine]
    metadata: dict[str, str]
    unlabelled: int = 0

    @property
    def moving(self) -> int:
        return sum(self.moving_by_subject.values())


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _stats_meta(prefix: str, unit: str, s: RobustStats) -> dict[str, str]:
    return {f"{prefix}.sigma_{unit}": repr(s.sigma), f"{prefix}.median_{unit}": repr(s.median),
            f"{prefix}.std_{unit}": repr(s.std), f"{prefix}.n": str(s.n),
            f"{prefix}.outliers": str(s.outliers)}


def _metadata(data: MrclamData, mn: MeasurementNoise, on: OdometryNoise, counts: dict[str, int],
              moving_by_subject: dict[int, int]) -> dict[str, str]:
    f = data.files
    meta: dict[str, str] = {
        "source": "mrclam",
        "mrclam.dataset": f.directory.resolve().name,
        "mrclam.robot": str(f.robot),
    }
    for p in f.all:
        meta[f"mrclam.sha256.{p.name}"] = _sha256(p)
    for name, n in data.data_lines.items():
        meta[f"mrclam.data_lines.{name}"] = str(n)
    for topic, n in counts.items():
        meta[f"count.{topic}"] = str(n)
    meta["observations.total"] = str(data.meas_subject.size)
    meta["observations.moving"] = str(sum(moving_by_subject.values()))
    meta["observations.unlabelled"] = str(int(np.count_nonzero(data.meas_unlabelled)))
    meta["observations.moving_by_subject"] = ",".join(
        f"{s}:{n}" for s, n in sorted(moving_by_subject.items()))
    meta["contract.moving"] = MOVING_CONTRACT
    meta["odometry.convention"] = ODOMETRY_CONVENTION
    meta["skipped_lines"] = str(len(data.skipped))
    for i, s in enumerate(data.skipped[:MAX_LISTED_SKIPS]):
        meta[f"skipped.{i}"] = str(s)
    meta["noise.method"] = NOISE_METHOD
    meta["noise.truth_max_gap_s"] = repr(TRUTH_MAX_GAP_S)
    meta.update(_stats_meta("noise.range", "m", mn.range_m))
    meta.update(_stats_meta("noise.bearing", "rad", mn.bearing_rad))
    meta["noise.measurements_without_truth"] = str(mn.no_truth)
    meta["noise.odometry.method"] = ODOMETRY_NOISE_METHOD
    meta["noise.odometry.window_s"] = repr(on.window_s)
    meta["noise.odometry.windows"] = str(on.windows)
    meta.update(_stats_meta("noise.odometry.x", "m", on.x_m))
    meta.update(_stats_meta("noise.odometry.y", "m", on.y_m))
    meta.update(_stats_meta("noise.odometry.theta", "rad", on.theta_rad))
    qx, qy, qt = on.rates
    meta["noise.odometry.q_x_m2_per_s"] = repr(qx)
    meta["noise.odometry.q_y_m2_per_s"] = repr(qy)
    meta["noise.odometry.q_theta_rad2_per_s"] = repr(qt)
    meta["topic.points"] = POINTS_TOPIC
    return meta


def import_mrclam(
    directory: str | Path,
    robot: int,
    output: str | Path,
    *,
    skip_bad_lines: bool = False,
    odometry_window_s: float = DEFAULT_ODOMETRY_WINDOW_S,
    duration_s: float | None = None,
    unknown_barcodes: str = "error",
) -> ImportReport:
    """Read, check and estimate the noise of one robot of an MRCLAM dataset, then write the log
    to ``output`` (a new file: :class:`logs.Recorder` in offline mode, byte-reproducible).
    ``duration_s``: write only the first ``duration_s`` seconds (from the earliest time of the
    three files); the noise model is still estimated over the whole recording.
    ``unknown_barcodes="unlabelled"`` keeps a measurement of a barcode not in Barcodes.dat as
    an observation without a true id (counted; default: a bad line)."""
    from logs import Recorder

    data = read_mrclam(directory, robot, skip_bad_lines=skip_bad_lines,
                       unknown_barcodes=unknown_barcodes)
    mnoise = estimate_measurement_noise(data)
    onoise = estimate_odometry_noise(data, odometry_window_s)
    if duration_s is not None:
        data = first_seconds(data, duration_s)
    n_scans = int(np.unique(data.meas_t_ns).size)
    counts = {"/groundtruth/landmarks": 1, POINTS_TOPIC: 1,
              "/groundtruth/pose": int(data.gt_t_ns.size),
              "/odometry/wheels": int(data.odo_t_ns.size - 1),
              "/perception/landmarks": n_scans}
    moving = data.meas_moving
    moving_by_subject = dict(sorted(Counter(data.meas_subject[moving].tolist()).items()))
    start = int(min(data.odo_t_ns[0], data.gt_t_ns[0], data.meas_t_ns[0]))
    end = int(max(data.odo_t_ns[-1], data.gt_t_ns[-1], data.meas_t_ns[-1]))
    meta = _metadata(data, mnoise, onoise, counts, moving_by_subject)
    meta["mrclam.duration_s"] = "all" if duration_s is None else repr(float(duration_s))

    def tagged(topic: str, it: Iterator[tuple[int, Any]]) -> Iterator[tuple[int, int, str, Any]]:
        rank = TOPIC_ORDER.index(topic)
        for t, msg in it:
            yield t, rank, topic, msg

    streams = [
        tagged("/groundtruth/landmarks", iter([(start, landmark_scene(data.landmarks, start))])),
        tagged(POINTS_TOPIC, iter([(start, landmark_points(data.landmarks, start))])),
        tagged("/groundtruth/pose", _pose_messages(data)),
        tagged("/odometry/wheels", _odometry_messages(data, onoise)),
        tagged("/perception/landmarks", _observation_messages(data, mnoise)),
    ]
    out = Path(output)
    with Recorder(out, mode="offline", metadata=meta) as rec:
        for t, _rank, topic, msg in heapq.merge(*streams, key=lambda m: (m[0], m[1])):
            rec.write(topic, msg, log_time_ns=t)
    return ImportReport(
        output=out, dataset=meta["mrclam.dataset"], robot=robot, counts=counts,
        landmarks=len(data.landmarks), observations=int(data.meas_subject.size),
        moving_by_subject=moving_by_subject,
        start_ns=start, end_ns=end, truth_start_ns=int(data.gt_t_ns[0]),
        truth_end_ns=int(data.gt_t_ns[-1]), measurement_noise=mnoise, odometry_noise=onoise,
        skipped=list(data.skipped), metadata=meta,
        unlabelled=int(np.count_nonzero(data.meas_unlabelled)))


def first_seconds(data: MrclamData, duration_s: float) -> MrclamData:
    """The rows of ``data`` before ``start + duration_s`` (start: the earliest time of the three
    files); :class:`DatasetError` when the cut leaves no odometry interval, truth or
    measurement."""
    import dataclasses

    if not (math.isfinite(duration_s) and duration_s > 0):
        raise DatasetError(f"duration {duration_s!r} s: must be a positive number of seconds")
    start = int(min(data.odo_t_ns[0], data.gt_t_ns[0], data.meas_t_ns[0]))
    end = start + int(round(duration_s * 1e9))
    odo, gt, meas = data.odo_t_ns < end, data.gt_t_ns < end, data.meas_t_ns < end
    if odo.sum() < 2 or not gt.any() or not meas.any():
        raise DatasetError(f"{data.files.directory}: robot {data.files.robot}: the first "
                           f"{duration_s:g} s hold {int(odo.sum())} odometry lines, "
                           f"{int(gt.sum())} true poses and {int(meas.sum())} measurements "
                           "(at least 2, 1 and 1 are needed)")
    return dataclasses.replace(
        data, odo_t_ns=data.odo_t_ns[odo], odo_v_mps=data.odo_v_mps[odo],
        odo_omega_radps=data.odo_omega_radps[odo], gt_t_ns=data.gt_t_ns[gt],
        gt_x_m=data.gt_x_m[gt], gt_y_m=data.gt_y_m[gt], gt_theta_rad=data.gt_theta_rad[gt],
        meas_t_ns=data.meas_t_ns[meas], meas_barcode=data.meas_barcode[meas],
        meas_subject=data.meas_subject[meas], meas_range_m=data.meas_range_m[meas],
        meas_bearing_rad=data.meas_bearing_rad[meas], meas_lines=data.meas_lines[meas])


def read_import_metadata(path: str | Path) -> dict[str, str]:
    """The ``hil.recorder`` metadata an import wrote into ``path`` (empty if none)."""
    from logs.reader import LogRecord, McapFile

    with McapFile(path) as f:
        for item in f.iter_file_order():  # the metadata record comes before the chunks
            if isinstance(item, LogRecord):
                break
            if item.name == "hil.recorder" and hasattr(item, "metadata"):
                return dict(item.metadata)
    return {}
