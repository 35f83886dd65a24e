"""The blob extractor on rendered coloured posts, and its settings."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil_mocks.render import ImageEffects, Post, RenderCamera, Renderer, RenderWorld
from perception.blobs import PALETTE, BlobExtractor, BlobSettings, ColourRange
from perception.camera import CameraModel
from perception.errors import FrameError, SettingsError

CAM = RenderCamera.tutorial()
MODEL = CameraModel(CAM.K, CAM.D, CAM.width_px, CAM.height_px)
WIDTH_M = 0.15


@pytest.mark.parametrize("colour", ["red", "yellow", "green", "blue"])
def test_rendered_posts(colour: str) -> None:
    """One untagged post at 2 to 8 m: one blob of its colour, range within 2 % and bearing
    within 3 mrad of the post's axis (seen: at most 1 % and 1.8 mrad), inside 3 predicted
    standard deviations of range."""
    ex = BlobExtractor(MODEL, BlobSettings(post_height_m=1.0, axis_offset_m=0.56 * WIDTH_M))
    for r in (2.0, 3.0, 4.0, 6.0, 8.0):
        post = Post(r, 0.4, None, colour=colour, width_m=WIDTH_M, yaw_rad=0.3)
        frame = Renderer(RenderWorld((post,)), seed=int(r)).render(
            0.0, 0.0, 0.0, math.atan2(0.4, r) - 0.1)
        res = ex.extract(frame.image)
        assert len(res.detections) == 1, (r, [g.reason for g in res.gated])
        d = res.detections[0]
        assert d.kind == "blob" and d.label == colour and d.true_id is None
        axis = frame.posts[0].axis_cam_m
        true_r, true_b = float(np.linalg.norm(axis)), math.atan2(-axis[0], axis[2])
        assert abs(d.range_m - true_r) < 0.02 * true_r
        assert abs(d.range_m - true_r) < 3 * math.sqrt(d.cov_range_bearing[0, 0])
        assert abs(d.bearing_rad - true_b) < 3e-3


def test_marker_post_is_also_a_blob() -> None:
    """A tagged post's colour surrounds its marker panel: the outer contour is the post."""
    frame = Renderer(RenderWorld((Post(4.0, 0.0, 12, colour="red"),))).render(0.0, 0.0, 0.0)
    res = BlobExtractor(MODEL).extract(frame.image)
    assert [d.label for d in res.detections] == ["red"]
    x0, y0, x1, y1 = frame.posts[0].bbox_px
    assert res.detections[0].size_px == pytest.approx(y1 - y0, abs=2.0)


def test_truncated_post_is_gated() -> None:
    frame = Renderer(RenderWorld((Post(1.2, 0.0, None, colour="blue"),))).render(0.0, 0.0, 0.0)
    res = BlobExtractor(MODEL).extract(frame.image)
    assert res.detections == () and [g.reason for g in res.gated] == ["truncated"]


def test_two_colours_two_labels_and_speckle_counted() -> None:
    world = RenderWorld((Post(3.0, 0.5, None, colour="green"),
                         Post(4.0, -0.6, None, colour="yellow")))
    frame = Renderer(world, effects=ImageEffects.clean()).render(0.0, 0.0, 0.0)
    img = frame.image.copy()
    img[10:14, 10:14] = (40, 40, 200)  # a 16 px red speck: below min_area_px, counted
    res = BlobExtractor(MODEL).extract(img)
    assert sorted(d.label for d in res.detections) == ["green", "yellow"]
    assert res.n_candidates_rejected >= 1


def test_red_hue_wraps() -> None:
    hsv = np.array([[[175, 200, 200], [3, 200, 200], [90, 200, 200], [5, 50, 200]]], np.uint8)
    assert PALETTE["red"].mask(hsv).ravel().tolist() == [255, 255, 0, 0]


@pytest.mark.parametrize(
    ("make", "key"),
    [
        (lambda: ColourRange("x", (0, 0, 0), (180, 255, 255)), "colours.x"),
        (lambda: ColourRange("x", (0, 200, 0), (10, 100, 255)), "colours.x"),
        (lambda: BlobSettings(colours=()), "colours"),
        (lambda: BlobSettings(post_height_m=0.0), "post_height_m"),
        (lambda: BlobSettings(open_px=-1), "open_px"),
        (lambda: BlobSettings.from_mapping({"colours": ["mauve"]}), "colours"),
        (lambda: BlobSettings.from_mapping({"post_hieght_m": 1.0}), "post_hieght_m"),
    ],
)
def test_bad_settings(make, key: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(SettingsError) as info:
        make()
    assert info.value.key == key


def test_settings_from_mapping() -> None:
    s = BlobSettings.from_mapping({"colours": ["red", {"name": "orange", "hsv_lo": [9, 150, 80],
                                                       "hsv_hi": [19, 255, 255],
                                                       "post_height_m": 0.5}],
                                   "post_height_m": 1.2})
    assert [c.name for c in s.colours] == ["red", "orange"]
    assert s.colours[1].post_height_m == 0.5 and s.post_height_m == 1.2


def test_grey_frame_is_refused() -> None:
    with pytest.raises(FrameError):
        BlobExtractor(MODEL).extract(np.zeros((480, 640), np.uint8))


def test_decimated_search_gives_the_full_resolution_blobs() -> None:
    """``search_decimation`` 2 and 3 give the contours of the full-frame search: the same
    detections (points, covariances, outlines, in the same order), gates and rejected
    candidates, on rendered posts of every colour at 1.5 to 9 m, with noise and blur, and a
    speck; 1 is the full-frame search itself."""
    rng = np.random.default_rng(7)
    compared = 0
    for k in range(12):
        posts = tuple(Post(float(rng.uniform(1.5, 9.0)), float(rng.uniform(-2.0, 2.0)), None,
                           colour=("red", "yellow", "green", "blue")[(k + j) % 4],
                           width_m=float(rng.uniform(0.08, 0.3))) for j in range(3))
        img = Renderer(RenderWorld(posts), seed=k).render(0.0, 0.0, 0.0, 0.0).image.copy()
        img[20:24, 30:34] = (40, 40, 200)
        full = BlobExtractor(MODEL, BlobSettings(search_decimation=1)).extract(img)
        for d in (2, 3):
            res = BlobExtractor(MODEL, BlobSettings(search_decimation=d)).extract(img)
            assert [(a.label, a.size_px) for a in res.detections] == [
                (b.label, b.size_px) for b in full.detections]
            for a, b in zip(res.detections, full.detections):
                assert np.array_equal(a.point_cam_m, b.point_cam_m)
                assert np.array_equal(a.cov_cam_m2, b.cov_cam_m2)
                assert np.array_equal(a.image_points_px, b.image_points_px)
            assert [(g.reason, g.detection.label) for g in res.gated] == [
                (g.reason, g.detection.label) for g in full.gated]
            assert res.n_candidates_rejected == full.n_candidates_rejected
            compared += len(full.detections) + len(full.gated)
    assert compared >= 20


def test_search_decimation_must_be_a_positive_integer() -> None:
    for bad in (0, -1, 1.5, True):
        with pytest.raises(SettingsError) as info:
            BlobSettings(search_decimation=bad)  # type: ignore[arg-type]
        assert info.value.key == "search_decimation"
