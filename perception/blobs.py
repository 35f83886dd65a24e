"""Untagged landmarks: coloured posts found by an HSV threshold and their outer contour.

A post is a vertical body of known height ``post_height_m`` standing on the ground. Per blob
of a colour: the top and bottom of the outer contour (extreme rows, +-0.5 px to the pixel
edges) and the column centroid are undistorted to normalised coordinates (y_t, y_b, x_c);
then, for a camera with its optical axis near horizontal,

    Z = H / (y_b - y_t),   X = x_c Z,   Y = (y_t + y_b) / 2 * Z

is the post's mid-height point on its visible surface (``axis_offset_m`` moves it back along
the ray to the axis). The covariance is first order in (x_c, y_t, y_b), each with the pixel
noise ``edge_sigma_px`` mapped through the lens: the range's standard deviation is
``Z * sqrt(2) * sigma / h`` in normalised units, growing as range^2; plus a model-error
floor ``range_sigma_frac * range`` along the ray. With the head tilted by
t the apparent height shrinks by about cos(t) (2 % at 11 degrees): a limit, not corrected.
Not handled: posts of one colour that overlap in the image (they merge into one blob, usually
refused by the shape gate), partial occlusion of the top or the bottom.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from perception._frames import check_frame, to_bgr
from perception.camera import CameraModel
from perception.detection import Detection, Extraction, GatedDetection
from perception.errors import SettingsError

#: the post's top (bottom) edge lies this far above (below) the centre of the mask's extreme
#: row (px)
EDGE_OFFSET_PX = 0.0


@dataclass(frozen=True)
class ColourRange:
    """An HSV box in OpenCV's 8-bit HSV (H 0..179, S and V 0..255). ``hsv_lo[0] > hsv_hi[0]``
    wraps the hue through 0 (red). ``post_height_m`` overrides the settings' height."""

    name: str
    hsv_lo: tuple[int, int, int]
    hsv_hi: tuple[int, int, int]
    post_height_m: float | None = None

    def __post_init__(self) -> None:
        lo, hi = tuple(self.hsv_lo), tuple(self.hsv_hi)
        if len(lo) != 3 or len(hi) != 3:
            raise SettingsError("hsv_lo and hsv_hi need 3 values", key=f"colours.{self.name}")
        for v, top in zip(lo + hi, (179, 255, 255, 179, 255, 255)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 0 <= v <= top:
                raise SettingsError(f"HSV bound {v!r} outside 0..{top}",
                                    key=f"colours.{self.name}")
        if lo[1] > hi[1] or lo[2] > hi[2]:
            raise SettingsError("S and V need lo <= hi", key=f"colours.{self.name}")
        if self.post_height_m is not None and not (
            math.isfinite(self.post_height_m) and self.post_height_m > 0
        ):
            raise SettingsError("post_height_m must be > 0", key=f"colours.{self.name}")
        object.__setattr__(self, "hsv_lo", tuple(int(v) for v in lo))
        object.__setattr__(self, "hsv_hi", tuple(int(v) for v in hi))

    def mask(self, hsv: np.ndarray) -> np.ndarray:
        lo, hi = self.hsv_lo, self.hsv_hi
        if lo[0] <= hi[0]:
            return cv2.inRange(hsv, np.array(lo), np.array(hi))
        a = cv2.inRange(hsv, np.array(lo), np.array((179, hi[1], hi[2])))
        b = cv2.inRange(hsv, np.array((0, lo[1], lo[2])), np.array(hi))
        return cv2.bitwise_or(a, b)

    def channel_ranges(
        self,
    ) -> tuple[tuple[tuple[int, int], ...], tuple[int, int], tuple[int, int]]:
        """The inclusive (lo, hi) bounds of each channel that :meth:`mask` tests: the hue's
        one range, or two for a wrapped hue ([lo, 179] or [0, hi], as :meth:`mask` tests it);
        S's and V's."""
        lo, hi = self.hsv_lo, self.hsv_hi
        hue = ((lo[0], hi[0]),) if lo[0] <= hi[0] else ((lo[0], 179), (0, hi[0]))
        return hue, (lo[1], hi[1]), (lo[2], hi[2])


class PaletteMasks:
    """The masks of several colours from one pass over an HSV image, each equal to its
    :meth:`ColourRange.mask` byte for byte: the image is split into its H, S and V planes
    once, each distinct range of a plane is tested once (the palette's colours share their S
    and V bounds), and a colour's mask is the AND of its planes' tests. A 3-channel
    ``inRange`` costs as much as the split (the interleaved pass), a plane's test a sixth of
    that: 0.55x the time of one ``inRange`` per colour on the blob search's 320x240 frames."""

    def __init__(self, colours: Sequence[ColourRange]) -> None:
        self.colours = tuple(colours)
        self._ranges = [c.channel_ranges() for c in self.colours]
        #: the lowest S and V any colour accepts: a pixel below either is in no mask
        self._floor = (min(c.hsv_lo[1] for c in self.colours),
                       min(c.hsv_lo[2] for c in self.colours))

    def masks(self, hsv: np.ndarray) -> list[np.ndarray]:
        """Each colour's mask (uint8 0/255, the shape of ``hsv[..., 0]``), in order. A frame
        without a pixel as saturated and as bright as some colour asks (most frames of a
        field: sky, ground, walls) gets its empty masks after two plane tests."""
        planes = cv2.split(hsv)
        floor = cv2.bitwise_and(cv2.inRange(planes[1], self._floor[0], 255),
                                cv2.inRange(planes[2], self._floor[1], 255))
        if not cv2.countNonZero(floor):
            return [np.zeros(hsv.shape[:2], np.uint8) for _ in self.colours]
        tests: dict[tuple[int, int, int], np.ndarray] = {}

        def test(c: int, lo: int, hi: int) -> np.ndarray:
            key = (c, lo, hi)
            m = tests.get(key)
            if m is None:
                m = tests[key] = cv2.inRange(planes[c], lo, hi)
            return m

        out = []
        for hue, sat, val in self._ranges:
            h = test(0, *hue[0])
            if len(hue) == 2:
                h = cv2.bitwise_or(h, test(0, *hue[1]))
            out.append(cv2.bitwise_and(cv2.bitwise_and(h, test(1, *sat)), test(2, *val)))
        return out


#: the default palette (saturated paint colours; the renderer's post colours fall inside)
PALETTE: dict[str, ColourRange] = {
    "red": ColourRange("red", (170, 120, 60), (8, 255, 255)),
    "yellow": ColourRange("yellow", (20, 120, 80), (35, 255, 255)),
    "green": ColourRange("green", (45, 100, 50), (85, 255, 255)),
    "blue": ColourRange("blue", (100, 120, 50), (130, 255, 255)),
}


@dataclass(frozen=True)
class BlobSettings:
    """Settings of the blob extractor (units in the names; defaults in docs/perception.md).

    ``colours``: the colour boxes searched (default: the whole :data:`PALETTE`).
    ``post_height_m``: the true height of a post (from the ground to its top).
    ``edge_sigma_px``: noise of the top row, bottom row and centroid column, pixels.
    ``axis_offset_m``: distance from the visible surface to the post's axis: half the width
    of a cylinder; 0.56 x the width of a square post seen from any side (the silhouette's
    top and bottom lie on its nearest vertical edge, w/2 to w/sqrt(2) from the axis).
    ``range_sigma_frac``: a model-error floor on the range, as a fraction of it (blur and
    antialiasing at the silhouette's ends, the post's shape): measured on rendered posts,
    the mean range error stays within 1 % from 2 to 8 m.
    ``min_area_px``: smaller blobs are counted as rejected candidates and not returned.
    Gate: ``min_height_px``, ``min_aspect`` (height / width), ``border_margin_px`` (a blob
    touching the image border is "truncated": its height is not the post's).
    ``open_px``: size of the morphological opening that removes speckle (0 = none).
    ``search_decimation``: the colours are searched on every d-th pixel of every d-th row
    first; each blob found there is then thresholded, opened and traced at full resolution
    in a window around it, so the contours (and every number from them) are the full
    resolution ones; a speck narrower than d px can be missed (1 = search the full frame).
    """

    colours: tuple[ColourRange, ...] = tuple(PALETTE.values())
    post_height_m: float = 1.0
    edge_sigma_px: float = 0.5
    axis_offset_m: float = 0.0
    range_sigma_frac: float = 0.01
    min_area_px: float = 40.0
    min_height_px: float = 12.0
    min_aspect: float = 1.5
    border_margin_px: int = 2
    open_px: int = 3
    search_decimation: int = 2

    def __post_init__(self) -> None:
        object.__setattr__(self, "colours", tuple(self.colours))
        if not self.colours:
            raise SettingsError("at least one colour is needed", key="colours")
        names = [c.name for c in self.colours]
        if len(set(names)) != len(names):
            raise SettingsError(f"colour names repeat: {names}", key="colours")
        for key in ("post_height_m", "edge_sigma_px"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise SettingsError(f"must be a finite number > 0, got {v!r}", key=key)
        for key in ("axis_offset_m", "range_sigma_frac", "min_area_px", "min_height_px",
                    "min_aspect"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise SettingsError(f"must be a finite number >= 0, got {v!r}", key=key)
        if isinstance(self.search_decimation, bool) or not isinstance(
                self.search_decimation, int) or self.search_decimation < 1:
            raise SettingsError(f"must be an integer >= 1, got {self.search_decimation!r}",
                                key="search_decimation")
        for key in ("border_margin_px", "open_px"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise SettingsError(f"must be an integer >= 0, got {v!r}", key=key)

    @classmethod
    def from_mapping(cls, cfg: Mapping[str, Any]) -> BlobSettings:
        """From a config table; ``colours`` is a list of palette names or of tables
        ``{name, hsv_lo, hsv_hi[, post_height_m]}``."""
        known = set(cls.__dataclass_fields__)
        unknown = set(cfg) - known
        if unknown:
            raise SettingsError(f"unknown keys {sorted(unknown)}; known {sorted(known)}",
                                key=sorted(unknown)[0])
        kw = dict(cfg)
        if "colours" in kw:
            kw["colours"] = tuple(_colour(c) for c in kw["colours"])
        return cls(**kw)


def _colour(c: Any) -> ColourRange:
    if isinstance(c, ColourRange):
        return c
    if isinstance(c, str):
        if c not in PALETTE:
            raise SettingsError(f"unknown colour {c!r}; palette {sorted(PALETTE)}",
                                key="colours")
        return PALETTE[c]
    if isinstance(c, Mapping):
        try:
            return ColourRange(str(c["name"]), tuple(c["hsv_lo"]), tuple(c["hsv_hi"]),
                               c.get("post_height_m"))
        except KeyError as exc:
            raise SettingsError(f"colour table lacks {exc}", key="colours") from exc
    raise SettingsError(f"a colour is a name or a table, got {c!r}", key="colours")


class BlobExtractor:
    """``extract(frame) -> Extraction`` of coloured posts (``kind`` "blob", ``label`` the
    colour name, ``true_id`` None)."""

    def __init__(self, camera: CameraModel, settings: BlobSettings | None = None) -> None:
        self.camera = camera
        self.settings = settings or BlobSettings()
        k = self.settings.open_px
        self._kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (k, k)) if k > 1 else None
        #: all colours' masks of an HSV image in one pass, in the settings' order
        self._colour_masks = PaletteMasks(self.settings.colours).masks

    def masks(self, image: np.ndarray) -> dict[str, np.ndarray]:
        """The binary mask of each colour (after the opening)."""
        hsv = cv2.cvtColor(to_bgr(check_frame(image, None)), cv2.COLOR_BGR2HSV)
        out = {}
        for colour, m in zip(self.settings.colours, self._colour_masks(hsv)):
            if self._kernel is not None:
                m = cv2.morphologyEx(m, cv2.MORPH_OPEN, self._kernel)
            out[colour.name] = m
        return out

    def contours(self, image: np.ndarray) -> list[tuple[str, np.ndarray]]:
        """(colour name, outer contour in full-resolution pixels) of every blob after the
        opening, colour by colour: of the whole frame's masks, or with ``search_decimation``
        d > 1 of the windows around the blobs found on the decimated frame (the same contours
        but for specks the decimated search misses)."""
        d = self.settings.search_decimation
        if d == 1:
            return [(name, cnt) for name, mask in self.masks(image).items()
                    for cnt in cv2.findContours(mask, cv2.RETR_EXTERNAL,
                                                cv2.CHAIN_APPROX_SIMPLE)[0]]
        bgr = to_bgr(check_frame(image, None))
        H, W = bgr.shape[:2]
        small = cv2.resize(bgr, (W // d, H // d), interpolation=cv2.INTER_NEAREST)
        hsv_small = cv2.cvtColor(small, cv2.COLOR_BGR2HSV)
        # a window reaches this far past the blob seen decimated: the d - 1 px it may extend
        # unseen, the opening's reach, and a guard band where nothing of it may lie
        margin = d + self.settings.open_px + 3
        guard = self.settings.open_px + 1
        out: list[tuple[str, np.ndarray]] = []
        for colour, small_mask in zip(self.settings.colours, self._colour_masks(hsv_small)):
            kept: list[np.ndarray] = []
            if not cv2.countNonZero(small_mask):
                continue  # (no contour: findContours would find none)
            found, _ = cv2.findContours(small_mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            boxes = []
            for cnt in found:
                x, y, w, h = cv2.boundingRect(cnt)
                boxes.append([max(0, x * d - margin), max(0, y * d - margin),
                              min(W, (x + w) * d + margin), min(H, (y + h) * d + margin)])
            for x0, y0, x1, y1 in _merge_boxes(boxes):
                m = colour.mask(cv2.cvtColor(bgr[y0:y1, x0:x1], cv2.COLOR_BGR2HSV))
                if self._kernel is not None:
                    m = cv2.morphologyEx(m, cv2.MORPH_OPEN, self._kernel)
                for cnt in cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE,
                                            offset=(x0, y0))[0]:
                    bx, by, bw, bh = cv2.boundingRect(cnt)
                    # in the guard band of a window edge inside the frame: a speck the
                    # decimated search did not see (its opening is not the full frame's)
                    if (bx - x0 < guard and x0 > 0) or (by - y0 < guard and y0 > 0) or (
                            x1 - bx - bw < guard and x1 < W) or (y1 - by - bh < guard and y1 < H):
                        continue
                    kept.append(cnt)
            # in the full frame's order: findContours lists the outer contours by their
            # first point (top row, then column), last found first
            kept.sort(key=lambda c: (int(c[0, 0, 1]), int(c[0, 0, 0])), reverse=True)
            out += [(colour.name, cnt) for cnt in kept]
        return out

    def extract(self, image: np.ndarray, camera: CameraModel | None = None) -> Extraction:
        cam = camera or self.camera
        check_frame(image, cam)
        s = self.settings
        accepted: list[Detection] = []
        gated: list[GatedDetection] = []
        rejected = 0
        heights = {c.name: c.post_height_m or s.post_height_m for c in s.colours}
        for name, cnt in self.contours(image):
            area = float(cv2.contourArea(cnt))
            if area < s.min_area_px:
                rejected += 1
                continue
            det, reason = self._blob(cnt, area, name, heights[name], cam)
            if reason is None:
                accepted.append(det)
            else:
                gated.append(GatedDetection(det, reason))
        return Extraction(tuple(accepted), tuple(gated), rejected)

    def _blob(
        self, cnt: np.ndarray, area: float, name: str, height_m: float, cam: CameraModel
    ) -> tuple[Detection, str | None]:
        s = self.settings
        pts = cnt.reshape(-1, 2).astype(np.float64)
        x0, y0, w, h = cv2.boundingRect(cnt)
        y_top = float(pts[:, 1].min()) - EDGE_OFFSET_PX
        y_bot = float(pts[:, 1].max()) + EDGE_OFFSET_PX
        m = cv2.moments(cnt)
        x_c = m["m10"] / m["m00"] if m["m00"] > 0 else x0 + (w - 1) / 2.0
        box = np.array([[x0 - 0.5, y0 - 0.5], [x0 + w - 0.5, y0 - 0.5],
                        [x0 + w - 0.5, y0 + h - 0.5], [x0 - 0.5, y0 + h - 0.5]])
        px = np.array([[x_c, y_top], [x_c, y_bot], [x_c, 0.5 * (y_top + y_bot)]])
        n = cam.normalize(px)
        yt, yb = n[0, 1], n[1, 1]
        xc = n[2, 0]
        h_n = yb - yt
        fill = area / float(w * h) if w * h else math.nan
        reason: str | None = None
        if not h_n > 0:
            nan3 = np.full(3, np.nan)
            det = Detection("blob", name, None, nan3, np.full((3, 3), np.nan), box, float(h),
                            confidence=fill)
            return det, "degenerate"
        Z = height_m / h_n
        ym = 0.5 * (yt + yb)
        point = np.array([xc * Z, ym * Z, Z])
        # Jacobian of the point in (x_c, y_t, y_b) (normalised units)
        dZ_dyt, dZ_dyb = Z / h_n, -Z / h_n
        J = np.array(
            [
                [Z, xc * dZ_dyt, xc * dZ_dyb],
                [0.0, 0.5 * Z + ym * dZ_dyt, 0.5 * Z + ym * dZ_dyb],
                [0.0, dZ_dyt, dZ_dyb],
            ]
        )
        # pixel noise -> normalised noise through the lens at each measured point
        inv = np.linalg.inv(cam.pixel_jacobian(n))
        var_xc = (inv[2] @ inv[2].T)[0, 0] * s.edge_sigma_px**2
        var_yt = (inv[0] @ inv[0].T)[1, 1] * s.edge_sigma_px**2
        var_yb = (inv[1] @ inv[1].T)[1, 1] * s.edge_sigma_px**2
        cov = J @ np.diag([var_xc, var_yt, var_yb]) @ J.T
        # (np.linalg.norm of a vector: the square root of its dot product with itself)
        ray = point / math.sqrt(point.dot(point))
        if s.axis_offset_m:
            point = point + s.axis_offset_m * ray
        if s.range_sigma_frac:
            cov = cov + (s.range_sigma_frac * math.sqrt(point.dot(point))) ** 2 * np.outer(
                ray, ray)
        det = Detection("blob", name, None, point, cov, box, float(h), confidence=fill)
        W, H = cam.width_px, cam.height_px
        b = s.border_margin_px
        if x0 < b or y0 < b or x0 + w > W - b or y0 + h > H - b:
            reason = "truncated"
        elif h < s.min_height_px:
            reason = "small"
        elif h < s.min_aspect * w:
            reason = "shape"
        return det, reason


def _merge_boxes(boxes: list[list[int]]) -> list[list[int]]:
    """Boxes [x0, y0, x1, y1) joined until no two overlap (each blob's window whole)."""
    out: list[list[int]] = []
    for b in sorted(boxes):
        b = list(b)
        merged = True
        while merged:
            merged = False
            for o in out:
                if b[0] < o[2] and o[0] < b[2] and b[1] < o[3] and o[1] < b[3]:
                    out.remove(o)
                    b = [min(b[0], o[0]), min(b[1], o[1]), max(b[2], o[2]), max(b[3], o[3])]
                    merged = True
                    break
        out.append(b)
    return out


def palette_names() -> Sequence[str]:
    return tuple(PALETTE)
