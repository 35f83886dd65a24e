"""The project's own message types: frozen dataclasses, each a protobuf message ``hil.<Type>``.

The protobuf descriptors are built at runtime from these classes (:mod:`logs.pbcodec`); the
schema data written to MCAP is a serialized ``FileDescriptorSet`` holding ``hil/schemas.proto``.
Field numbers follow the field order below: append new fields, never reorder.

Times are integer nanoseconds since the Unix epoch (``*_ns``); every other quantity is SI with
its unit in the name. Covariances are flattened row-major.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from hil_base.frozen import fast_init
from logs.errors import SchemaError
from logs.pbcodec import DataclassCodec

DIRECTIONS = ("rx", "tx")


def _check_direction(direction: str) -> None:
    if direction not in DIRECTIONS:
        raise SchemaError(f"direction must be 'rx' or 'tx', not {direction!r}")


def _check_len(name: str, values: tuple[Any, ...], n: int) -> None:
    if len(values) != n:
        raise SchemaError(f"{name} needs {n} values, got {len(values)}")


@fast_init
@dataclass(frozen=True, slots=True)
class CanFrame:
    """One raw CAN (or CAN FD) frame as it crossed the bus, either direction.

    ``dlc`` is the data length in bytes (python-can's meaning, 0..64 for FD); ``stamp_ns`` is
    the interface's own timestamp converted by ``drivers.transport.can_timestamp_ns``
    (0 when the interface gave none).
    """

    arbitration_id: int
    data: bytes = b""
    is_extended_id: bool = False
    is_remote_frame: bool = False
    is_error_frame: bool = False
    is_fd: bool = False
    bitrate_switch: bool = False
    error_state_indicator: bool = False
    dlc: int = 0
    channel: str = ""
    direction: str = "rx"
    stamp_ns: int = 0

    def __post_init__(self) -> None:
        _check_direction(self.direction)
        if not 0 <= self.arbitration_id <= 0x1FFFFFFF:
            raise SchemaError(f"arbitration_id {self.arbitration_id:#x} outside 29 bits")
        if not 0 <= self.dlc <= 64 or len(self.data) > 64:
            raise SchemaError(f"dlc {self.dlc} / {len(self.data)} data bytes outside 0..64")


@fast_init
@dataclass(frozen=True, slots=True)
class SerialChunk:
    """Bytes read from or written to a serial port in one call (no framing applied)."""

    data: bytes
    direction: str = "rx"
    port: str = ""

    def __post_init__(self) -> None:
        _check_direction(self.direction)


def _zeros(n: int) -> Any:
    return field(default_factory=lambda: (0.0,) * n)


@fast_init
@dataclass(frozen=True, slots=True)
class WheelOdometry:
    """Wheel encoders decoded: ticks, speeds, body twist and the pose increment since the last
    report, in the robot frame at the previous pose. ``covariance`` is the 3x3 covariance of
    (dx_m, dy_m, dtheta_rad), row-major. ``status_flags`` is the device's status word;
    ``frame_counter`` is the closing frame's rolling counter (-1: the frame has none);
    ``error_count`` the driver's count of checksum failures, decode errors and counter gaps.
    ``bridged_gap_s`` > 0: this increment spans an outage of that many seconds, bridged from
    the absolute tick counters (covariance inflated); ``unbridged_gap_s`` > 0: an outage of that
    many seconds just before this increment could not be bridged (its travel is missing)."""

    stamp_ns: int
    left_ticks: int = 0
    right_ticks: int = 0
    left_speed_mps: float = 0.0
    right_speed_mps: float = 0.0
    v_mps: float = 0.0
    omega_radps: float = 0.0
    dx_m: float = 0.0
    dy_m: float = 0.0
    dtheta_rad: float = 0.0
    covariance: tuple[float, ...] = _zeros(9)
    status_flags: int = 0
    frame_counter: int = 0
    error_count: int = 0
    bridged_gap_s: float = 0.0
    unbridged_gap_s: float = 0.0

    def __post_init__(self) -> None:
        _check_len("WheelOdometry.covariance", self.covariance, 9)


@fast_init
@dataclass(frozen=True, slots=True)
class UltrasoundRange:
    """One rangefinder reading. ``status`` 0 = valid; other codes are the driver's."""

    stamp_ns: int
    range_m: float = math.nan
    status: int = 0


@fast_init
@dataclass(frozen=True, slots=True)
class PtzState:
    """Pan-tilt head position in radians and the zoom ratio (1.0 = widest)."""

    stamp_ns: int
    pan_rad: float = 0.0
    tilt_rad: float = 0.0
    zoom: float = 1.0


@fast_init
@dataclass(frozen=True, slots=True)
class LandmarkObservation:
    """One landmark seen from the robot: range, bearing (robot frame, CCW positive) and the 2x2
    covariance of (range_m, bearing_rad) row-major; ``label`` / ``true_id`` when known.
    ``moving``: the object seen is known to move (another robot in a dataset, docs/datasets.md):
    kept in the log for study, kept out of the map by default (old files decode as False)."""

    range_m: float
    bearing_rad: float
    covariance: tuple[float, ...] = _zeros(4)
    label: str | None = None
    true_id: int | None = None
    moving: bool = False

    def __post_init__(self) -> None:
        _check_len("LandmarkObservation.covariance", self.covariance, 4)


@fast_init
@dataclass(frozen=True, slots=True)
class LandmarkObservations:
    """All landmarks extracted from one scan / frame."""

    stamp_ns: int
    observations: tuple[LandmarkObservation, ...] = ()


@fast_init
@dataclass(frozen=True, slots=True)
class AssociationPair:
    """Observation ``observation_index`` (into the scan) matched to map landmark ``landmark_id``."""

    observation_index: int
    landmark_id: int


@fast_init
@dataclass(frozen=True, slots=True)
class SlamAssociations:
    """The data association of one scan: matched pairs, observation indices added as new
    landmarks and discarded, the method name, its measured run time (``time_s``; 0.0 when not
    recorded: offline writers such as ``hil simulate`` leave it out so that their files are
    reproducible), the joint NIS of the accepted hypothesis (None when not computed) and a
    fallback note ("" when none)."""

    stamp_ns: int
    method: str = ""
    pairs: tuple[AssociationPair, ...] = ()
    new: tuple[int, ...] = ()
    discarded: tuple[int, ...] = ()
    time_s: float = 0.0
    joint_nis: float | None = None
    fallback: str = ""


@fast_init
@dataclass(frozen=True, slots=True)
class PoseCovariance:
    """The 3x3 covariance of a planar pose (x_m, y_m, theta_rad), row-major (sibling of
    /slam/pose, which has no covariance in foxglove.PoseInFrame)."""

    stamp_ns: int
    frame_id: str = ""
    covariance: tuple[float, ...] = _zeros(9)

    def __post_init__(self) -> None:
        _check_len("PoseCovariance.covariance", self.covariance, 9)


@fast_init
@dataclass(frozen=True, slots=True)
class SlamNis:
    """The innovation consistency of one scan's update, which needs no ground truth: the joint
    NIS ``nu' S^-1 nu`` of the update (None when nothing was paired) with its degrees of
    freedom (2 per pairing) and its 95 % chi-square interval ``lower``/``upper`` (of the NIS
    itself, not per dof); each pairing's own NIS (2 dof) and landmark id; the NIS per dof
    over the last ``window_s`` seconds with its 95 % bounds (consistent: inside them, near 1,
    or 0.953 for pairings gated at chi2(2, 0.99), which ``gated`` says); the filter's Jacobian
    policy."""

    stamp_ns: int
    nis: float | None = None
    dof: int = 0
    lower: float | None = None
    upper: float | None = None
    pair_nis: tuple[float, ...] = ()
    pair_landmark_ids: tuple[int, ...] = ()
    window_s: float = 0.0
    window_nis_per_dof: float | None = None
    window_lower: float | None = None
    window_upper: float | None = None
    gated: bool = False
    jacobians: str = ""


#: the top-level schema types, each registered as ``hil.<Type>``
SCHEMA_TYPES: tuple[type, ...] = (
    CanFrame,
    SerialChunk,
    WheelOdometry,
    UltrasoundRange,
    PtzState,
    LandmarkObservations,
    SlamAssociations,
    PoseCovariance,
    SlamNis,
)

CODEC = DataclassCodec(SCHEMA_TYPES, package="hil", file_name="hil/schemas.proto")


def schema_name(cls: type) -> str:
    """``hil.<Type>`` for a project dataclass."""
    return CODEC.schema_name(cls)


def encode(obj: Any) -> bytes:
    """Serialize a project dataclass to protobuf bytes."""
    return CODEC.encode(obj)


def decode(name: str, data: bytes) -> Any:
    """Parse protobuf bytes of schema ``name`` (``hil.<Type>``) back into the dataclass."""
    return CODEC.decode(name, data)
