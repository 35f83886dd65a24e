"""The blob extractor on rendered coloured posts, and its settings."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hil_mocks.render import ImageEffects, Post, RenderCamera, Renderer, RenderWorld
from perception.blobs import PALETTE, BlobExtractor, BlobSettings, ColourRange, PaletteMasks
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


@st.composite
def colour_ranges(draw: st.DrawFn) -> ColourRange:
    """Any valid HSV box, wrapped hues included."""
    h = sorted(draw(st.lists(st.integers(0, 179), min_size=2, max_size=2)))
    if draw(st.booleans()):
        h.reverse()  # lo > hi: wraps through 0
    s = sorted(draw(st.lists(st.integers(0, 255), min_size=2, max_size=2)))
    v = sorted(draw(st.lists(st.integers(0, 255), min_size=2, max_size=2)))
    return ColourRange("c", (h[0], s[0], v[0]), (h[1], s[1], v[1]))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(colours=st.lists(colour_ranges(), min_size=1, max_size=10), seed=st.integers(0, 2**31))
def test_palette_masks_equal_each_colours_inrange(colours: list[ColourRange], seed: int) -> None:
    """The one-pass masks are each colour's ``inRange`` mask, byte for byte: on every value of
    each channel (the other two held inside the box, and outside it), and on random images
    whose values include the hue 180..255 that 8-bit HSV never holds, or whose S (V) lies
    below every colour's."""
    pm = PaletteMasks(colours)
    rng = np.random.default_rng(seed)
    images = [rng.integers(0, 256, (17, 23, 3), dtype=np.uint8)]
    # below every colour's S (or V) floor: the empty masks' early return
    for ch in (1, 2):
        floor = min(c.hsv_lo[ch] for c in colours)
        if floor > 0:
            dull = rng.integers(0, 256, (9, 11, 3), dtype=np.uint8)
            dull[..., ch] = rng.integers(0, floor, (9, 11))
            images.append(dull)
            one = dull.copy()  # and one pixel inside the first colour's box
            one[4, 5] = [(lo + hi) // 2 for lo, hi in zip(colours[0].hsv_lo, colours[0].hsv_hi)]
            images.append(one)
    for c in colours:
        mid = [(lo + hi) // 2 for lo, hi in zip(c.hsv_lo, c.hsv_hi)]
        for ch in range(3):
            img = np.tile(np.array(mid, np.uint8), (256, 2, 1))
            img[:, 0, ch] = np.arange(256)
            img[:, 1, ch] = np.arange(256)
            img[:, 1, (ch + 1) % 3] = rng.integers(0, 256, 256)
            images.append(img)
    for img in images:
        got = pm.masks(img)
        assert len(got) == len(colours)
        for c, m in zip(colours, got):
            want = c.mask(img)
            assert m.dtype == want.dtype and m.shape == want.shape
            assert m.tobytes() == want.tobytes()


def test_extractor_masks_are_each_colours_opened_inrange() -> None:
    """Nine colours (no limit on their number), one blob: each mask is that colour's own
    ``inRange`` opened, and only colour c1's holds the blob."""
    many = tuple(ColourRange(f"c{k}", (k * 20, 100, 50), (k * 20 + 10, 255, 255))
                 for k in range(9))
    img = np.zeros((MODEL.height_px, MODEL.width_px, 3), np.uint8)
    img[100:220, 300:330] = (0, 200, 255)  # orange-yellow: hue 23, in c1's box (20..30)
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    masks = BlobExtractor(MODEL, BlobSettings(colours=many)).masks(img)
    assert list(masks) == [c.name for c in many]
    assert {k for k, m in masks.items() if m.any()} == {"c1"}
    assert int(masks["c1"].sum()) // 255 == 120 * 30
    for c in many:
        assert masks[c.name].tobytes() == cv2.morphologyEx(
            c.mask(hsv), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)).tobytes()
