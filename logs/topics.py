"""Every topic of the stack with its schema, in one place (docs/logging.md lists them too).

All channels are protobuf: ``message_encoding="protobuf"``, schema encoding ``"protobuf"``,
schema data a serialized ``FileDescriptorSet``. Foxglove well-known types (``foxglove.*``) come
from ``foxglove_schemas_protobuf``; the project's own are ``hil.*`` (:mod:`logs.schemas`).
"""

from __future__ import annotations

from dataclasses import dataclass

MESSAGE_ENCODING = "protobuf"
SCHEMA_ENCODING = "protobuf"


@dataclass(frozen=True, slots=True)
class TopicSpec:
    topic: str
    schema_name: str
    description: str


_SPECS = (
    TopicSpec("/can/rx", "hil.CanFrame", "every raw CAN frame received"),
    TopicSpec("/can/tx", "hil.CanFrame", "every raw CAN frame sent"),
    TopicSpec("/ptz/serial/rx", "hil.SerialChunk", "bytes from the PTZ head"),
    TopicSpec("/ptz/serial/tx", "hil.SerialChunk", "bytes to the PTZ head"),
    TopicSpec("/ultrasound/serial/rx", "hil.SerialChunk", "raw rangefinder bytes"),
    TopicSpec("/ultrasound/serial/tx", "hil.SerialChunk", "bytes to the rangefinder"),
    TopicSpec("/camera/image", "foxglove.CompressedImage", "JPEG frames"),
    TopicSpec("/camera/calibration", "foxglove.CameraCalibration", "camera intrinsics"),
    TopicSpec("/odometry/wheels", "hil.WheelOdometry", "ticks, speeds, twist, pose increment"),
    TopicSpec("/ptz/state", "hil.PtzState", "pan, tilt (rad) and zoom"),
    TopicSpec("/ultrasound/range", "hil.UltrasoundRange", "range in metres and status"),
    TopicSpec("/perception/landmarks", "hil.LandmarkObservations", "range-bearing observations"),
    TopicSpec("/slam/pose", "foxglove.PoseInFrame", "pose estimate"),
    TopicSpec("/slam/pose_covariance", "hil.PoseCovariance", "covariance of /slam/pose"),
    TopicSpec("/slam/map", "foxglove.SceneUpdate", "landmarks with covariance ellipses"),
    TopicSpec("/slam/associations", "hil.SlamAssociations", "per scan: pairs, new, discarded"),
    TopicSpec("/slam/nis", "hil.SlamNis", "per scan: NIS of the update, bounds, windowed"),
    TopicSpec("/tf", "foxglove.FrameTransforms", "map -> odom -> base_link -> camera"),
    TopicSpec("/diagnostics", "foxglove.Log", "faults, counters, rates"),
    TopicSpec("/groundtruth/pose", "foxglove.PoseInFrame", "true pose (simulator, datasets)"),
    TopicSpec("/groundtruth/landmarks", "foxglove.SceneUpdate", "true landmarks"),
)

#: topic -> its spec
TOPICS: dict[str, TopicSpec] = {s.topic: s for s in _SPECS}
