"""Compressed frames to pixels, exactly as ``cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)`` gives
them, faster for the JPEGs where another decoder is known to give the same array.

:func:`decode_unchanged` is what :attr:`drivers.camera.source.Frame.image` calls. With the
``simplejpeg`` package (a dependency, wheels bundling libjpeg-turbo 3, as OpenCV's own JPEG
decoder; without it OpenCV decodes everything), a JPEG is decoded by it when every one of
these holds, else by OpenCV:

- the bytes open with the JPEG markers ``FF D8 FF`` and their first frame header is a Huffman
  one (baseline, extended sequential or progressive: ``SOF0``-``SOF2``) of 8-bit samples (no
  arithmetic coding, lossless or 12-bit JPEG, which OpenCV may decode otherwise or not at all);
- libjpeg reads the colour space as grey (one channel) or YCbCr (three) with a chroma
  subsampling of :data:`FAST_SUBSAMPLINGS` (the ones the tests compare with OpenCV's decode;
  no RGB, CMYK or YCCK JPEG);
- the image has at most :data:`FAST_MAX_PIXELS` pixels and none of OpenCV's image size limits
  is set in the environment (``OPENCV_IO_MAX_IMAGE_*``: OpenCV refuses larger images);
- OpenCV's own JPEG codec is libjpeg-turbo 2 or later (:func:`turbo_build`: the
  opencv-python wheels build it in), whose decode simplejpeg's libjpeg-turbo repeats;
- libjpeg reports nothing while decoding (``strict``: a warning, such as corrupt data,
  extraneous bytes or a premature end, is an error there): a frame libjpeg finds damaged is
  decoded by OpenCV, which then decodes it partly or not at all, as it always did.

The result is then the same array as OpenCV's (BGR ``uint8`` H x W x 3, or H x W for grey;
C-contiguous, writeable; tests/drivers/test_camera_jpeg.py compares both on the golden log's
frames, on synthetic JPEGs of every subsampling, grey, progressive, with restart markers, an
EXIF orientation, and on cut and bit-flipped frames). On the demo's 640 x 480 4:2:0 frames it
takes 0.70 instead of 0.82 ms a frame (docs/drivers.md, "Camera").
"""

from __future__ import annotations

import os
import re
from typing import Any

import numpy as np

try:  # optional: OpenCV decodes everything without it
    import simplejpeg as _simplejpeg
except ImportError:  # (tests/drivers/test_camera_jpeg.py imports it so)
    _simplejpeg = None

#: libjpeg's chroma subsamplings (``simplejpeg.decode_jpeg_header``'s names) decoded by
#: simplejpeg; "Gray" is a one-channel JPEG
FAST_SUBSAMPLINGS = frozenset({"444", "422", "420", "440", "411", "Gray"})
#: larger images are left to OpenCV (its limits, its memory errors)
FAST_MAX_PIXELS = 1 << 26
#: the frame headers of Huffman-coded JPEG: baseline, extended sequential, progressive
_HUFFMAN_FRAMES = frozenset({0xC0, 0xC1, 0xC2})
#: the markers that start a frame header of any kind (SOF0-SOF15 less DHT, JPG and DAC)
_FRAME_MARKERS = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
_OPENCV_LIMITS = ("OPENCV_IO_MAX_IMAGE_WIDTH", "OPENCV_IO_MAX_IMAGE_HEIGHT",
                  "OPENCV_IO_MAX_IMAGE_PIXELS")


def _limits_set() -> bool:
    return any(name in os.environ for name in _OPENCV_LIMITS)


_JPEG_LINE = re.compile(r"^\s*JPEG:\s*(.*)$", re.MULTILINE)
_TURBO_VERSION = re.compile(r"libjpeg-turbo.*?\(ver (\d+)\.")


def turbo_build(build_information: str) -> bool:
    """Whether OpenCV's build information names libjpeg-turbo 2 or later as its JPEG codec
    (``JPEG: build-libjpeg-turbo (ver 3.1.2-70)``, as the opencv-python wheels have it).
    Another codec (IJG libjpeg, a system library whose version does not say) may decode
    otherwise: OpenCV then decodes every frame."""
    line = _JPEG_LINE.search(build_information)
    if line is None:
        return False
    version = _TURBO_VERSION.search(line.group(1))
    return version is not None and int(version.group(1)) >= 2


def _fast_decoder() -> Any:
    """simplejpeg when the module docstring's conditions on the installation hold, else None."""
    if _simplejpeg is None or _limits_set():
        return None
    import cv2

    return _simplejpeg if turbo_build(cv2.getBuildInformation()) else None


#: the fast decoder, None without simplejpeg, with OpenCV's size limits changed or with an
#: OpenCV whose JPEG codec is not libjpeg-turbo
_FAST: Any = _fast_decoder()


def huffman_8bit(data: bytes) -> bool:
    """Whether the JPEG's first frame header (found by walking its marker segments from the
    start) is ``SOF0``, ``SOF1`` or ``SOF2`` with 8-bit samples. False for anything else: not
    a JPEG, a segment that does not frame, a scan before any frame header."""
    n = len(data)
    if n < 4 or data[0] != 0xFF or data[1] != 0xD8:
        return False
    pos = 2
    while pos + 4 <= n:
        if data[pos] != 0xFF:
            return False
        marker = data[pos + 1]
        if marker == 0xFF:  # a fill byte
            pos += 1
            continue
        if marker in _FRAME_MARKERS:
            return marker in _HUFFMAN_FRAMES and pos + 4 < n and data[pos + 4] == 8
        if marker in (0xD8, 0xD9, 0xDA) or 0xD0 <= marker <= 0xD7 or marker == 0x01:
            return False  # a second start, an end or a scan before the frame header
        pos += 2 + ((data[pos + 2] << 8) | data[pos + 3])
    return False


def decode_fast(data: bytes) -> np.ndarray | None:
    """The JPEG's pixels by simplejpeg when the module docstring's conditions hold, else None
    (then only OpenCV can say what the bytes give)."""
    sj = _FAST
    if sj is None or not huffman_8bit(data):
        return None
    try:
        height, width, colorspace, subsampling = sj.decode_jpeg_header(data)
        if subsampling not in FAST_SUBSAMPLINGS or height * width > FAST_MAX_PIXELS:
            return None
        if colorspace == "Gray" and subsampling == "Gray":
            image = sj.decode_jpeg(data, colorspace="GRAY", strict=True)
            image = image.reshape(height, width)
        elif colorspace == "YCbCr" and subsampling != "Gray":
            image = sj.decode_jpeg(data, colorspace="BGR", strict=True)
        else:
            return None
    except Exception:  # anything libjpeg reports (strict), or bytes simplejpeg refuses
        return None
    if image.shape[:2] != (height, width) or image.dtype != np.uint8:
        return None
    return image  # type: ignore[no-any-return]


def decode_unchanged(data: bytes) -> np.ndarray | None:
    """``cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)`` (None: the bytes
    do not decode; also None for no bytes), by :func:`decode_fast` where it can."""
    if not data:
        return None
    image = decode_fast(data)
    if image is not None:
        return image
    import cv2

    out = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    return out  # type: ignore[no-any-return]
