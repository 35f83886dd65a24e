"""drivers.camera.jpeg: the fast JPEG decode gives exactly OpenCV's ``IMREAD_UNCHANGED`` array
on every frame it takes, and leaves every frame it cannot vouch for (damaged, other codings,
other colour spaces) to OpenCV."""

from __future__ import annotations

import functools
import importlib
import struct
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.camera import jpeg
from drivers.camera.source import Frame, FrameDecodeError
from logs import RawFallback, read_messages

GOLDEN = Path(__file__).resolve().parents[1] / "data" / "golden" / "field_golden.mcap"
sj = pytest.importorskip("simplejpeg")


def opencv(data: bytes) -> np.ndarray | None:
    """The reference: what Frame.image decoded with before the fast path."""
    buf = np.frombuffer(data, dtype=np.uint8)
    return cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None


def same(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return a.dtype == b.dtype and a.shape == b.shape and bool(np.array_equal(a, b))


def golden_frames() -> list[bytes]:
    fallback = RawFallback()
    out = []
    for rec in read_messages([GOLDEN], topics=["/camera/image"]):
        msg = rec.decode(fallback=fallback)
        if not isinstance(msg, bytes):
            out.append(bytes(msg.data))
    return out


def picture(h: int, w: int, channels: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:h, :w]
    planes = [((xx * (k + 1) + yy * 3 + rng.integers(0, 60, (h, w))) % 256).astype(np.uint8)
              for k in range(channels)]
    return planes[0] if channels == 1 else np.dstack(planes)


def cv_jpeg(image: np.ndarray, *params: int) -> bytes:
    ok, buf = cv2.imencode(".jpg", image, list(params))
    assert ok
    return bytes(buf.tobytes())


SIZES = [(480, 640), (17, 23), (1, 1), (8, 9), (33, 100)]
SAMPLING = {name: getattr(cv2, f"IMWRITE_JPEG_SAMPLING_FACTOR_{name}")
            for name in ("411", "420", "422", "440", "444")}


def synthetic() -> list[tuple[str, bytes]]:
    """JPEGs of every kind the fast path takes: each subsampling (OpenCV's and simplejpeg's
    encoders), grey, progressive, restart markers, optimised tables, odd sizes, 1 x 1."""
    out = []
    for h, w in SIZES:
        for q in (30, 95):
            for ch in (1, 3):
                im = picture(h, w, ch, seed=h * w + q)
                tag = f"{h}x{w}x{ch} q{q}"
                out.append((f"baseline {tag}", cv_jpeg(im, cv2.IMWRITE_JPEG_QUALITY, q)))
                out.append((f"progressive {tag}", cv_jpeg(
                    im, cv2.IMWRITE_JPEG_PROGRESSIVE, 1, cv2.IMWRITE_JPEG_QUALITY, q)))
                out.append((f"restarts {tag}", cv_jpeg(
                    im, cv2.IMWRITE_JPEG_RST_INTERVAL, 2, cv2.IMWRITE_JPEG_QUALITY, q)))
                out.append((f"optimised {tag}", cv_jpeg(im, cv2.IMWRITE_JPEG_OPTIMIZE, 1)))
                if ch == 1:
                    out.append((f"simplejpeg grey {tag}", sj.encode_jpeg(
                        np.ascontiguousarray(im[..., None]), quality=q, colorspace="GRAY")))
                    continue
                for name, factor in SAMPLING.items():
                    out.append((f"opencv {name} {tag}", cv_jpeg(
                        im, cv2.IMWRITE_JPEG_SAMPLING_FACTOR, factor,
                        cv2.IMWRITE_JPEG_QUALITY, q)))
                    out.append((f"simplejpeg {name} {tag}", sj.encode_jpeg(
                        im, quality=q, colorspace="BGR", colorsubsampling=name)))
    return out


SYNTHETIC = synthetic()


def with_exif_orientation(data: bytes, orientation: int) -> bytes:
    """``data`` with an APP1 Exif segment (orientation tag) after its SOI."""
    tiff = b"MM\x00*" + struct.pack(">I", 8) + struct.pack(">H", 1) + struct.pack(
        ">HHIHH", 0x0112, 3, 1, orientation, 0) + struct.pack(">I", 0)
    body = b"Exif\x00\x00" + tiff
    return data[:2] + b"\xff\xe1" + struct.pack(">H", len(body) + 2) + body + data[2:]


def frame_header_at(data: bytes) -> int:
    """The offset of the first SOFn marker (walking the segments)."""
    pos = 2
    while data[pos + 1] not in jpeg._FRAME_MARKERS:
        pos += 2 + int.from_bytes(data[pos + 2:pos + 4], "big")
    return pos


# ------------------------------------------------------------------ taken, and equal
def test_every_golden_frame_decodes_as_opencv_does() -> None:
    frames = golden_frames()
    assert len(frames) == 41
    fast = [jpeg.decode_fast(b) for b in frames]
    assert sum(f is not None for f in fast) == 39  # the 2 corrupt frames go to OpenCV
    for b, f in zip(frames, fast):
        ref = opencv(b)
        if f is not None:
            assert same(f, ref) and f.shape == (240, 320, 3)
            assert f.flags.c_contiguous and f.flags.writeable
        assert same(jpeg.decode_unchanged(b), ref)


@pytest.mark.parametrize("name,data", SYNTHETIC, ids=[n for n, _ in SYNTHETIC])
def test_synthetic_jpegs_take_the_fast_path_and_equal_opencv(name: str, data: bytes) -> None:
    fast = jpeg.decode_fast(data)
    assert fast is not None, name
    assert same(fast, opencv(data)), name
    assert same(jpeg.decode_unchanged(data), opencv(data))


def test_the_real_photos_equal_opencv(third_party_data: Path) -> None:
    photos = sorted((third_party_data / "images" / "aruco").glob("*.jpg"))
    assert len(photos) == 6
    for p in photos:
        data = p.read_bytes()
        fast = jpeg.decode_fast(data)
        assert fast is not None and same(fast, opencv(data)), p.name


@pytest.mark.parametrize("orientation", [1, 3, 6, 8])
def test_exif_orientation_is_ignored_as_opencv_unchanged_does(orientation: int) -> None:
    data = with_exif_orientation(cv_jpeg(picture(24, 40, 3)), orientation)
    fast = jpeg.decode_fast(data)
    assert fast is not None and fast.shape == (24, 40, 3)
    assert same(fast, opencv(data))


# ------------------------------------------------------------------ left to OpenCV
def test_cut_frames_give_what_opencv_gives() -> None:
    data = golden_frames()[0]
    for cut in [*range(0, len(data), 97), len(data) - 2, len(data) - 1]:
        part = data[:cut]
        assert same(jpeg.decode_unchanged(part), opencv(part)), cut


@functools.cache
def flip_sources() -> tuple[bytes, ...]:
    named = dict(SYNTHETIC)
    return (named["baseline 480x640x3 q95"], named["progressive 480x640x3 q30"],
            named["restarts 480x640x1 q95"], golden_frames()[3])


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_bit_flipped_frames_give_what_opencv_gives(data: st.DataObject) -> None:
    src = bytearray(data.draw(st.sampled_from(flip_sources())))
    for _ in range(data.draw(st.integers(1, 3))):
        pos = data.draw(st.integers(0, len(src) - 1))
        src[pos] ^= 1 << data.draw(st.integers(0, 7))
    flipped = bytes(src)
    assert same(jpeg.decode_unchanged(flipped), opencv(flipped))


def test_other_codings_and_precisions_are_left_to_opencv() -> None:
    data = cv_jpeg(picture(16, 16, 3))
    at = frame_header_at(data)
    assert jpeg.huffman_8bit(data) and data[at + 1] == 0xC0
    for marker in (0xC3, 0xC5, 0xC9, 0xCA, 0xCB, 0xCD, 0xCF):  # lossless, hierarchical, arithmetic
        other = data[:at + 1] + bytes([marker]) + data[at + 2:]
        assert not jpeg.huffman_8bit(other) and jpeg.decode_fast(other) is None
        assert same(jpeg.decode_unchanged(other), opencv(other))
    twelve = data[:at + 4] + bytes([12]) + data[at + 5:]
    assert not jpeg.huffman_8bit(twelve) and jpeg.decode_fast(twelve) is None
    progressive = data[:at + 1] + bytes([0xC2]) + data[at + 2:]
    assert jpeg.huffman_8bit(progressive)


def test_not_jpeg_and_broken_framing_are_left_to_opencv() -> None:
    data = cv_jpeg(picture(16, 16, 3))
    ok, png = cv2.imencode(".png", picture(16, 16, 3))
    cases = {
        "png": bytes(png.tobytes()),
        "empty": b"",
        "soi only": data[:2],
        "no third ff": data[:2] + b"\x00" + data[3:],
        "garbage before the frame header": data[:2] + b"\x00\x00" + data[2:],
        "scan first": data[:2] + b"\xff\xda\x00\x02" + data[2:],
        "second soi": data[:2] + b"\xff\xd8" + data[2:],
        "cut in the header": data[:frame_header_at(data) + 3],
    }
    for name, b in cases.items():
        assert not jpeg.huffman_8bit(b), name
        assert jpeg.decode_fast(b) is None, name
        assert same(jpeg.decode_unchanged(b), opencv(b)), name
    filled = data[:2] + b"\xff" + data[2:]  # a fill byte before a marker is allowed
    assert jpeg.huffman_8bit(filled)
    assert same(jpeg.decode_unchanged(filled), opencv(filled))


def test_colour_spaces_and_subsamplings_outside_the_list_are_left_to_opencv(
        monkeypatch: pytest.MonkeyPatch) -> None:
    data = cv_jpeg(picture(16, 16, 3))
    real = sj.decode_jpeg_header

    for header in [(16, 16, "CMYK", "444"), (16, 16, "YCCK", "420"), (16, 16, "RGB", "444"),
                   (16, 16, "YCbCr", "unknown"), (16, 16, "YCbCr", "Gray"),
                   (16, 16, "Gray", "420"), (1 << 13, 1 << 14, "YCbCr", "420")]:
        monkeypatch.setattr(jpeg._FAST, "decode_jpeg_header",
                            lambda d, h=header, **kw: h)
        assert jpeg.decode_fast(data) is None, header
    monkeypatch.setattr(jpeg._FAST, "decode_jpeg_header", real)
    assert jpeg.decode_fast(data) is not None


def test_a_header_that_disagrees_with_the_pixels_is_left_to_opencv(
        monkeypatch: pytest.MonkeyPatch) -> None:
    data = cv_jpeg(picture(16, 20, 3))
    monkeypatch.setattr(jpeg._FAST, "decode_jpeg_header", lambda d, **kw: (20, 16, "YCbCr", "420"))
    assert jpeg.decode_fast(data) is None


def test_without_simplejpeg_opencv_decodes_everything(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(jpeg, "_FAST", None)
    for b in golden_frames()[:5]:
        assert jpeg.decode_fast(b) is None
        assert same(jpeg.decode_unchanged(b), opencv(b))


def test_a_missing_simplejpeg_leaves_every_frame_to_opencv(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "simplejpeg", None)  # import raises ImportError
    fresh = importlib.reload(jpeg)
    try:
        assert fresh._simplejpeg is None and fresh._FAST is None
        for b in golden_frames()[:3]:
            assert fresh.decode_fast(b) is None
            assert same(fresh.decode_unchanged(b), opencv(b))
    finally:
        monkeypatch.undo()
        importlib.reload(jpeg)
    assert jpeg._FAST is not None


def test_the_fast_path_needs_opencv_on_libjpeg_turbo(monkeypatch: pytest.MonkeyPatch) -> None:
    def info(jpeg_line: str) -> str:
        return f"General\n  Media I/O:\n    ZLib: build\n    JPEG: {jpeg_line}\n    PNG: build\n"

    assert jpeg.turbo_build(info("build-libjpeg-turbo (ver 3.1.2-70)"))
    assert jpeg.turbo_build(info("libjpeg-turbo (ver 2.1.5-62)"))
    assert not jpeg.turbo_build(info("build-libjpeg-turbo (ver 1.5.3-62)"))
    assert not jpeg.turbo_build(info("/usr/lib/x86_64-linux-gnu/libjpeg.so (ver 80)"))
    assert not jpeg.turbo_build(info("build (ver 90)"))  # IJG libjpeg 9
    assert not jpeg.turbo_build(info("NO"))
    assert not jpeg.turbo_build("General\n  Media I/O:\n    PNG: build\n")
    assert jpeg.turbo_build(cv2.getBuildInformation())  # this installation's wheel
    monkeypatch.setattr(cv2, "getBuildInformation", lambda: info("build (ver 90)"))
    fresh = importlib.reload(jpeg)
    try:
        assert fresh._FAST is None
        b = golden_frames()[0]
        assert fresh.decode_fast(b) is None and same(fresh.decode_unchanged(b), opencv(b))
    finally:
        monkeypatch.undo()
        importlib.reload(jpeg)
    assert jpeg._FAST is not None


def test_opencv_size_limits_in_the_environment_turn_the_fast_path_off(
        monkeypatch: pytest.MonkeyPatch) -> None:
    for name in jpeg._OPENCV_LIMITS:
        monkeypatch.delenv(name, raising=False)
    assert not jpeg._limits_set()
    monkeypatch.setenv("OPENCV_IO_MAX_IMAGE_PIXELS", "100")
    assert jpeg._limits_set()
    fresh = importlib.reload(jpeg)
    try:
        assert fresh._FAST is None
        b = golden_frames()[0]  # 320 x 240: more than OpenCV now allows
        assert fresh.decode_fast(b) is None and same(fresh.decode_unchanged(b), opencv(b))
    finally:
        monkeypatch.undo()
        importlib.reload(jpeg)
    assert jpeg._FAST is not None


def test_frame_image_decodes_with_it_and_counts_a_bad_frame_once() -> None:
    good = golden_frames()[0]
    f = Frame(1, data=good, format="jpeg")
    assert same(f.image, opencv(good))
    assert f.image is f.image  # kept
    calls = []
    bad = Frame(2, data=good[:100], format="jpeg", on_decode_error=lambda: calls.append(1))
    for _ in range(2):
        with pytest.raises(FrameDecodeError):
            _ = bad.image
    assert calls == [1]
    with pytest.raises(FrameDecodeError):
        _ = Frame(3, data=b"", format="jpeg").image
