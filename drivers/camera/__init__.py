"""Camera frames: the :class:`~drivers.camera.source.FrameSource` protocol and its back ends
(OpenCV ``VideoCapture`` in :mod:`.opencv`, a test pattern in :mod:`.pattern`; the log
replay is ``hil_mocks.camera_replay``), and the reconnecting reader :mod:`.driver`.
See docs/drivers.md, "Camera".
"""

from drivers.camera.driver import CameraConfig, CameraDriver, CameraHealth
from drivers.camera.source import (
    CameraInfo,
    Frame,
    FrameDecodeError,
    FrameSource,
    FrameSourceError,
    SourceCounters,
)

__all__ = ["CameraConfig", "CameraDriver", "CameraHealth", "CameraInfo", "Frame",
           "FrameDecodeError", "FrameSource", "FrameSourceError", "SourceCounters"]
