"""World files of the field simulator: posts with markers, walls, the robot's route, the head's
sweep, the camera and its mount, faults; TOML a user edits (docs/pipeline.md, "Worlds").

:func:`load_world` reads and checks a file; every problem is one :class:`WorldFileError` line
naming the file and the key (``room.toml: posts[3].marker_id: must be an integer in 0..249 of
DICT_6X6_250, got 300``). Unknown keys are refused (a typo must not be ignored). Two worlds
ship in ``hil_mocks/worlds/`` (:func:`builtin_world`): ``room`` and ``yard``.

Landmark ids: a tagged post's ``id`` defaults to its marker id, an untagged post needs one;
ids are unique, and so are (dictionary, marker id) pairs. These ids are what
``/groundtruth/landmarks`` and the observations' ``true_id`` carry (ground truth for scoring
only).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil_mocks.errors import SimConfigError
from hil_mocks.motion import DiffDriveParams, Pose2D
from hil_mocks.render import HeadMount, ImageEffects, Post, RenderCamera, RenderWorld
from hil_mocks.sim.route import Waypoint
from hil_mocks.world import Wall, World

WORLDS_DIR = Path(__file__).resolve().parents[1] / "worlds"
MAX_WORLD_BYTES = 1 << 20

TOP_KEYS = {"name", "description", "duration_s", "seed", "robot", "route", "head", "camera",
            "walls", "posts", "perception", "faults", "rangefinder"}


class WorldFileError(SimConfigError):
    """A world file that cannot be used: ``<file>: <key>: <problem>``."""

    def __init__(self, path: str | Path, key: str, problem: str) -> None:
        self.path = str(path)
        self.key = key
        super().__init__(f"{path}: {key}: {problem}" if key else f"{path}: {problem}")


class _Table:
    """A TOML table with its key path, for one-line errors."""

    def __init__(self, path: str | Path, data: Any, where: str, known: set[str]) -> None:
        self.path = path
        self.where = where
        if not isinstance(data, Mapping):
            raise WorldFileError(path, where, "must be a table")
        self.data = dict(data)
        unknown = sorted(set(self.data) - known)
        if unknown:
            raise WorldFileError(path, self.key(unknown[0]),
                                 f"unknown key (known: {', '.join(sorted(known))})")

    def key(self, name: str) -> str:
        return f"{self.where}.{name}" if self.where else name

    def error(self, name: str, problem: str) -> WorldFileError:
        return WorldFileError(self.path, self.key(name), problem)

    def num(self, name: str, default: float | None = None, *, lo: float | None = None,
            hi: float | None = None, gt: float | None = None) -> float:
        v = self.data.get(name, default)
        if v is None:
            raise self.error(name, "missing")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise self.error(name, f"must be a finite number, got {v!r}")
        if gt is not None and not v > gt:
            raise self.error(name, f"must be > {gt:g}, got {v!r}")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            rng = f"{lo:g}..{hi:g}" if lo is not None and hi is not None else (
                f">= {lo:g}" if lo is not None else f"<= {hi:g}")
            raise self.error(name, f"must be {rng}, got {v!r}")
        return float(v)

    def integer(self, name: str, default: int | None = None, *, lo: int | None = None,
                hi: int | None = None) -> int:
        v = self.data.get(name, default)
        if v is None:
            raise self.error(name, "missing")
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(name, f"must be an integer, got {v!r}")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            rng = f"{lo}..{hi}" if lo is not None and hi is not None else f">= {lo}"
            raise self.error(name, f"must be an integer {rng}, got {v!r}")
        return v

    def text(self, name: str, default: str | None = None) -> str:
        v = self.data.get(name, default)
        if not isinstance(v, str) or not v:
            raise self.error(name, f"must be a non-empty string, got {v!r}")
        return v

    def flag(self, name: str, default: bool) -> bool:
        v = self.data.get(name, default)
        if not isinstance(v, bool):
            raise self.error(name, f"must be true or false, got {v!r}")
        return v

    def numbers(self, name: str, n: int | None = None, default: Sequence[float] | None = None,
                ) -> tuple[float, ...]:
        v = self.data.get(name, default)
        if not isinstance(v, (list, tuple)) or not all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                for x in v) or (n is not None and len(v) != n):
            what = f"a list of {n} finite numbers" if n is not None else "a list of numbers"
            raise self.error(name, f"must be {what}, got {v!r}")
        return tuple(float(x) for x in v)

    def sub(self, name: str, known: set[str]) -> _Table:
        return _Table(self.path, self.data.get(name, {}), self.key(name), known)

    def raw(self, name: str) -> Any:
        return self.data.get(name)


@dataclass(frozen=True)
class SweepPattern:
    """The head's search pattern: pan back and forth between ``pan_min_rad`` and ``pan_max_rad``
    at ``speed_rad_s``, ``dwell_s`` at each end, at fixed ``tilt_rad`` and ``zoom_ratio``."""

    pan_min_rad: float = math.radians(-60.0)
    pan_max_rad: float = math.radians(60.0)
    speed_rad_s: float = math.radians(30.0)
    tilt_rad: float = 0.0
    zoom_ratio: float = 1.0
    dwell_s: float = 0.5


@dataclass(frozen=True)
class HeadConfig:
    protocol: str = "visca"
    profile: str = "sony-evi-d70"
    poll_rate_hz: float = 10.0
    sweep: SweepPattern = field(default_factory=SweepPattern)


@dataclass(frozen=True)
class FieldCamera:
    """Intrinsics (pinhole + plumb_bob), frame rate, JPEG quality, mount, image effects."""

    width_px: int = 640
    height_px: int = 480
    fps: float = 15.0
    fx: float = 525.0
    fy: float = 525.0
    cx: float = 319.5
    cy: float = 239.5
    d: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    quality: int = 90
    effects: bool = True
    mount: HeadMount = field(default_factory=HeadMount)

    def render_camera(self) -> RenderCamera:
        import numpy as np

        K = np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])
        return RenderCamera(K, np.array(self.d), self.width_px, self.height_px)

    def image_effects(self) -> ImageEffects:
        return ImageEffects() if self.effects else ImageEffects.clean()


@dataclass(frozen=True)
class FieldPost:
    """A post with its landmark id (``post`` is what the renderer draws)."""

    landmark_id: int
    post: Post


@dataclass(frozen=True)
class FieldWorld:
    """A checked world file (module docstring)."""

    name: str
    description: str
    path: str
    text: str  #: the file as read (written into the log's metadata)
    duration_s: float
    seed: int
    posts: tuple[FieldPost, ...]
    walls: tuple[Wall, ...]
    wall_height_m: float
    robot: DiffDriveParams
    start: Pose2D
    route: tuple[Waypoint, ...]
    loop: bool
    head: HeadConfig
    camera: FieldCamera
    perception: dict[str, Any]  #: [perception] as given: markers, blobs
    faults: dict[str, dict[str, Any]]  #: [faults.encoders|ptz|camera|rangefinder]
    rangefinder: dict[str, Any]

    def render_world(self) -> RenderWorld:
        return RenderWorld(tuple(p.post for p in self.posts), self.walls, self.wall_height_m)

    def sim_world(self) -> World:
        """Walls and bounds for the rangefinder (bounds: the walls' extent, else the route's)."""
        xs = [c for w in self.walls for c in (w.x0_m, w.x1_m)] or [w.x_m for w in self.route]
        ys = [c for w in self.walls for c in (w.y0_m, w.y1_m)] or [w.y_m for w in self.route]
        return World(walls=self.walls, bounds=(min(xs), min(ys), max(xs), max(ys)))

    def landmark(self, landmark_id: int) -> FieldPost:
        for p in self.posts:
            if p.landmark_id == landmark_id:
                return p
        raise KeyError(landmark_id)


POST_KEYS = {"x_m", "y_m", "id", "marker_id", "dictionary", "marker_side_m", "height_m",
             "colour", "width_m", "yaw_deg", "faces"}
FAULT_TABLES = {"encoders": {"drop_rate", "bad_checksum_rate", "start_ticks", "unplug",
                             "seed"},
                "rangefinder": {"drop_rate", "garbage_rate", "garbage_len", "unplug", "seed"},
                "ptz": {"no_reply_rate", "garble_rate", "buffer_full_rate", "unplug", "seed"},
                "camera": {"corrupt_rate", "drop_rate", "seed"}}


def _posts(t: _Table) -> tuple[FieldPost, ...]:
    rows = t.raw("posts")
    if rows is None:
        return ()
    if not isinstance(rows, list):
        raise t.error("posts", "must be an array of tables ([[posts]])")
    out: list[FieldPost] = []
    ids: dict[int, int] = {}
    markers: dict[tuple[str, int], int] = {}
    for i, row in enumerate(rows):
        p = _Table(t.path, row, f"posts[{i}]", POST_KEYS)
        marker: int | None = None
        dictionary = p.text("dictionary", "DICT_6X6_250")
        if p.raw("marker_id") is not None:
            marker = p.integer("marker_id", lo=0)
        lid = p.integer("id", marker, lo=0) if (marker is not None or p.raw("id") is not None) \
            else None
        if lid is None:
            raise p.error("id", "an untagged post (no marker_id) needs a landmark id")
        if lid in ids:
            raise p.error("id", f"landmark id {lid} is already used by posts[{ids[lid]}]")
        ids[lid] = i
        if marker is not None:
            if (dictionary, marker) in markers:
                raise p.error("marker_id", f"{dictionary} {marker} is already on "
                              f"posts[{markers[(dictionary, marker)]}]")
            markers[(dictionary, marker)] = i
        width = p.raw("width_m")
        try:
            post = Post(
                p.num("x_m"), p.num("y_m"), marker_id=marker,
                marker_side_m=p.num("marker_side_m", 0.2, gt=0),
                post_height_m=p.num("height_m", 1.0, gt=0),
                colour=p.text("colour", "white"), dictionary=dictionary,
                width_m=None if width is None else p.num("width_m", gt=0),
                yaw_rad=math.radians(p.num("yaw_deg", 0.0)),
                faces=p.integer("faces", 4),
            )
        except WorldFileError:
            raise
        except SimConfigError as exc:
            key = "marker_id" if "marker id" in str(exc) else (
                "dictionary" if "dictionary" in str(exc) else (
                    "colour" if "colour" in str(exc) else (
                        "faces" if "faces" in str(exc) else "")))
            raise p.error(key, str(exc)) if key else WorldFileError(t.path, p.where,
                                                                   str(exc)) from None
        out.append(FieldPost(lid, post))
    return tuple(out)


def _walls(t: _Table) -> tuple[tuple[Wall, ...], float]:
    w = t.sub("walls", {"height_m", "segments", "room_m"})
    walls: list[Wall] = []
    if w.raw("room_m") is not None:
        width, height = w.numbers("room_m", 2)
        if width <= 0 or height <= 0:
            raise w.error("room_m", f"must be two sizes > 0 m, got {[width, height]}")
        walls += [Wall(0.0, 0.0, width, 0.0), Wall(width, 0.0, width, height),
                  Wall(width, height, 0.0, height), Wall(0.0, height, 0.0, 0.0)]
    segs = w.raw("segments") or []
    if not isinstance(segs, list):
        raise w.error("segments", "must be a list of [x0, y0, x1, y1]")
    for i, seg in enumerate(segs):
        key = f"segments[{i}]"
        if not isinstance(seg, list) or len(seg) != 4 or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                for v in seg):
            raise w.error(key, f"must be [x0_m, y0_m, x1_m, y1_m], got {seg!r}")
        try:
            walls.append(Wall(*(float(v) for v in seg)))
        except SimConfigError as exc:
            raise w.error(key, str(exc)) from None
    return tuple(walls), w.num("height_m", 2.0, gt=0)


def _route(t: _Table) -> tuple[Pose2D, tuple[Waypoint, ...], bool]:
    r = t.sub("route", {"start", "loop", "waypoints", "speed_mps"})
    speed = r.num("speed_mps", 0.3, gt=0)
    rows = r.raw("waypoints")
    if not isinstance(rows, list) or not rows:
        raise r.error("waypoints", "must be a non-empty list of [x_m, y_m] or "
                      "[x_m, y_m, speed_mps]")
    wps: list[Waypoint] = []
    for i, row in enumerate(rows):
        key = f"waypoints[{i}]"
        if not isinstance(row, list) or len(row) not in (2, 3) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                for v in row):
            raise r.error(key, f"must be [x_m, y_m] or [x_m, y_m, speed_mps], got {row!r}")
        s = float(row[2]) if len(row) == 3 else speed
        if not s > 0:
            raise r.error(key, f"speed must be > 0 m/s, got {s}")
        wps.append(Waypoint(float(row[0]), float(row[1]), s))
    first = wps[0]
    start = r.numbers("start", 3, (first.x_m, first.y_m, 0.0))
    return Pose2D(start[0], start[1], math.radians(start[2])), tuple(wps), r.flag("loop", True)


def _head(t: _Table) -> HeadConfig:
    h = t.sub("head", {"protocol", "profile", "poll_rate_hz", "pan_min_deg", "pan_max_deg",
                       "speed_deg_s", "tilt_deg", "zoom", "dwell_s"})
    protocol = h.text("protocol", "visca")
    if protocol not in ("visca", "pelco-d"):
        raise h.error("protocol", f"must be visca or pelco-d, got {protocol!r}")
    default_profile = "sony-evi-d70" if protocol == "visca" else "pelco-d-generic"
    lo, hi = h.num("pan_min_deg", -60.0), h.num("pan_max_deg", 60.0)
    if not lo < hi:
        raise h.error("pan_max_deg", f"must be > pan_min_deg ({lo:g}), got {hi:g}")
    sweep = SweepPattern(math.radians(lo), math.radians(hi),
                         math.radians(h.num("speed_deg_s", 30.0, gt=0)),
                         math.radians(h.num("tilt_deg", 0.0, lo=-90, hi=90)),
                         h.num("zoom", 1.0, lo=1.0), h.num("dwell_s", 0.5, lo=0.0))
    return HeadConfig(protocol, h.text("profile", default_profile),
                      h.num("poll_rate_hz", 10.0, gt=0, hi=100), sweep)


def _camera(t: _Table) -> FieldCamera:
    c = t.sub("camera", {"width", "height", "fps", "fx", "fy", "cx", "cy", "d", "quality",
                         "effects", "mount"})
    width, height = c.integer("width", 640, lo=16, hi=8192), c.integer("height", 480, lo=16,
                                                                        hi=8192)
    m = c.sub("mount", {"x_m", "y_m", "z_m", "yaw_deg", "tilt_deg"})
    mount = HeadMount(m.num("x_m", 0.0), m.num("y_m", 0.0), m.num("z_m", 0.5, gt=0),
                      math.radians(m.num("yaw_deg", 0.0)),
                      math.radians(m.num("tilt_deg", 0.0, lo=-90, hi=90)))
    d = c.numbers("d", None, (0.0, 0.0, 0.0, 0.0, 0.0))
    if len(d) not in (0, 4, 5, 8):
        raise c.error("d", f"needs 0, 4, 5 or 8 plumb_bob/rational coefficients, got {len(d)}")
    cam = FieldCamera(width, height, c.num("fps", 15.0, gt=0, hi=120),
                      c.num("fx", 525.0 * width / 640, gt=0), c.num("fy", 525.0 * width / 640,
                                                                     gt=0),
                      c.num("cx", (width - 1) / 2), c.num("cy", (height - 1) / 2),
                      d or (0.0,) * 5, c.integer("quality", 90, lo=1, hi=100),
                      c.flag("effects", True), mount)
    try:
        cam.render_camera()
    except SimConfigError as exc:
        raise WorldFileError(t.path, "camera", str(exc)) from None
    return cam


def _robot(t: _Table) -> DiffDriveParams:
    r = t.sub("robot", {"wheel_radius_m", "track_width_m", "max_yaw_rate_radps",
                        "heading_gain_per_s", "waypoint_tolerance_m"})
    d = DiffDriveParams()
    return DiffDriveParams(
        wheel_radius_m=r.num("wheel_radius_m", d.wheel_radius_m, gt=0),
        track_width_m=r.num("track_width_m", d.track_width_m, gt=0),
        max_yaw_rate_radps=r.num("max_yaw_rate_radps", d.max_yaw_rate_radps, gt=0),
        heading_gain_per_s=r.num("heading_gain_per_s", d.heading_gain_per_s, gt=0),
        waypoint_tolerance_m=r.num("waypoint_tolerance_m", d.waypoint_tolerance_m, gt=0),
    )


def _faults(t: _Table) -> dict[str, dict[str, Any]]:
    f = t.sub("faults", set(FAULT_TABLES))
    out: dict[str, dict[str, Any]] = {}
    for name, keys in FAULT_TABLES.items():
        sub = f.sub(name, keys)
        for key in sub.data:
            if key == "unplug":
                continue
            if key in ("seed", "start_ticks", "garbage_len"):
                sub.integer(key, lo=0)
            else:
                sub.num(key, lo=0.0, hi=1.0)
        if sub.data:
            out[name] = dict(sub.data)
    return out


def parse_world(text: str, path: str | Path = "<world>") -> FieldWorld:
    """A world from TOML text (``path`` names it in errors)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise WorldFileError(path, "", f"not valid TOML: {exc}") from None
    t = _Table(path, data, "", TOP_KEYS)
    walls, wall_height = _walls(t)
    start, route, loop = _route(t)
    perception = t.sub("perception", {"markers", "blobs"})
    for name in ("markers", "blobs"):
        if perception.raw(name) is not None and not isinstance(perception.raw(name), Mapping):
            raise perception.error(name, "must be a table")
    rangefinder = t.sub("rangefinder", {"period_ms", "offset_m", "noise_std_m", "noise_seed",
                                        "max_range_m"})
    return FieldWorld(
        name=t.text("name", Path(str(path)).stem), description=t.text("description", "-"),
        path=str(path), text=text, duration_s=t.num("duration_s", 60.0, gt=0),
        seed=t.integer("seed", 0, lo=0), posts=_posts(t), walls=walls,
        wall_height_m=wall_height, robot=_robot(t), start=start, route=route, loop=loop,
        head=_head(t), camera=_camera(t), perception={k: dict(v) for k, v in
                                                      perception.data.items()},
        faults=_faults(t), rangefinder=dict(rangefinder.data))


def load_world(path: str | Path) -> FieldWorld:
    """Read and check a world file (:class:`WorldFileError` naming the file and key)."""
    p = Path(path)
    if not p.is_file():
        raise WorldFileError(p, "", "no such world file" if not p.exists() else
                             "not a file")
    if p.stat().st_size > MAX_WORLD_BYTES:
        raise WorldFileError(p, "", f"larger than {MAX_WORLD_BYTES} bytes: not a world file")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise WorldFileError(p, "", "not UTF-8 text") from None
    return parse_world(text, p)


def builtin_world(name: str) -> FieldWorld:
    """``room`` or ``yard`` from ``hil_mocks/worlds``."""
    path = WORLDS_DIR / f"{name}.toml"
    if not path.is_file():
        known = sorted(p.stem for p in WORLDS_DIR.glob("*.toml"))
        raise SimConfigError(f"no built-in world {name!r} (built in: {', '.join(known)})")
    return load_world(path)


def resolve_world(spec: str | Path) -> FieldWorld:
    """A built-in name (``room``, ``yard``) or a path to a world file."""
    s = str(spec)
    if "/" not in s and not s.endswith(".toml") and (WORLDS_DIR / f"{s}.toml").is_file():
        return builtin_world(s)
    return load_world(s)
