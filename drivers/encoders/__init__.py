"""Wheel-encoder driver: board codec (``encoder_board.dbc``), user-DBC mapping, odometry, driver.

Import from the submodules: :mod:`.codec`, :mod:`.mapping`, :mod:`.odometry`, :mod:`.driver`,
:mod:`.samples`. The names re-exported here are the stable public API.
"""

from drivers.encoders.codec import (
    DBC_PATH,
    ENCODER_STATUS_ID,
    ENCODER_TICKS_ID,
    BoardFrameDecoder,
    EncoderStatus,
    EncoderTicks,
    board_database,
    decode_board_frame,
)
from drivers.encoders.driver import EncoderDriver, EncoderDriverConfig, EncoderHealth
from drivers.encoders.mapping import DbcWheelDecoder, WheelSignalMapping
from drivers.encoders.odometry import (
    DiffDriveGeometry,
    DiffDriveOdometry,
    OdometryEvent,
    WheelNoise,
    arc_increment,
    compose_pose,
    increment_covariance,
)
from drivers.encoders.samples import WheelSample

__all__ = [
    "DBC_PATH", "ENCODER_STATUS_ID", "ENCODER_TICKS_ID", "BoardFrameDecoder", "DbcWheelDecoder",
    "DiffDriveGeometry", "DiffDriveOdometry", "EncoderDriver", "EncoderDriverConfig",
    "EncoderHealth", "EncoderStatus", "EncoderTicks", "OdometryEvent", "WheelNoise",
    "WheelSample", "WheelSignalMapping", "arc_increment", "board_database", "compose_pose",
    "decode_board_frame", "increment_covariance",
]
