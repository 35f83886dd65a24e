"""The replay stages' JPEG decode: straight to grey when only markers run (the same markers
as from the colour frame), colour when blob colours are set, a bad JPEG counted."""

from __future__ import annotations

from collections import Counter

import cv2
import numpy as np
import pytest

from drivers.camera.source import Frame, FrameDecodeError
from hil.pipeline.frames import FramePerception
from hil.pipeline.stages import Settings
from hil_mocks.render import HeadMount as SimMount
from hil_mocks.render import Post, RenderCamera, Renderer, RenderWorld
from perception import CameraModel, MarkerExtractor, MarkerSettings


def _perception(blobs: dict | None) -> FramePerception:
    s = Settings(blobs=blobs)
    return FramePerception(s, poll_period_ns=100_000_000, has_head=False, labelled=False)


def test_grey_decode_for_markers_only_colour_for_blobs() -> None:
    cam = RenderCamera.tutorial()
    frame = Renderer(RenderWorld((Post(3.0, 0.4, 23), Post(5.0, -0.8, 40))),
                     mount=SimMount(z_m=0.5)).render(0.0, 0.0, 0.0, pan_rad=0.0)
    ok, jpeg = cv2.imencode(".jpg", frame.image, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    data = jpeg.tobytes()
    grey = _perception(None)._decode(Frame(1, data=data, format="jpeg"))
    colour = _perception({"colours": ["red"]})._decode(Frame(1, data=data, format="jpeg"))
    assert grey.ndim == 2 and colour.shape == grey.shape + (3,)
    model = CameraModel(cam.K, cam.D, cam.width_px, cam.height_px)
    ex = MarkerExtractor(model, MarkerSettings(marker_side_m=0.2))
    a, b = ex.extract(grey).detections, ex.extract(colour).detections
    assert sorted(d.true_id for d in a) == sorted(d.true_id for d in b) == [23, 40]
    for da, db in zip(sorted(a, key=lambda d: d.true_id), sorted(b, key=lambda d: d.true_id)):
        assert np.abs(da.image_points_px - db.image_points_px).max() < 0.05
        assert abs(da.range_m - db.range_m) < 0.1 * np.sqrt(db.cov_range_bearing[0, 0])


def test_a_bad_jpeg_is_counted_on_the_grey_path() -> None:
    counted = Counter[str]()
    bad = Frame(1, data=b"\xff\xd8 not a jpeg", format="jpeg",
                on_decode_error=lambda: counted.update(["bad"]))
    with pytest.raises(FrameDecodeError):
        _perception(None)._decode(bad)
    assert counted == {"bad": 1}
