"""A 2-D world of wall segments and a ray caster (what the simulated rangefinder sees).

Walls are line segments in metres in the world frame. :meth:`World.ray_cast` returns the
distance along a ray to the nearest wall it hits. Not modelled: beam width (a real ultrasonic
cone is ~20-30 degrees wide and sees the nearest echo inside it), specular reflection and
multipath, wall thickness or material, and anything above or below the sensor's plane.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from hil_mocks.errors import SimConfigError

_EPS = 1e-12


@dataclass(frozen=True)
class Wall:
    """One wall segment from (x0_m, y0_m) to (x1_m, y1_m)."""

    x0_m: float
    y0_m: float
    x1_m: float
    y1_m: float

    def __post_init__(self) -> None:
        coords = (self.x0_m, self.y0_m, self.x1_m, self.y1_m)
        if not all(math.isfinite(c) for c in coords):
            raise SimConfigError(f"wall has a non-finite coordinate: {coords}")
        if math.hypot(self.x1_m - self.x0_m, self.y1_m - self.y0_m) < 1e-9:
            raise SimConfigError(f"wall has zero length: {coords}")


@dataclass(frozen=True)
class World:
    """A set of walls; ``bounds`` = (x_min, y_min, x_max, y_max) of the free area for routes."""

    walls: tuple[Wall, ...]
    bounds: tuple[float, float, float, float]

    @classmethod
    def rectangle_room(
        cls, width_m: float, height_m: float, obstacles: Iterable[Wall] = ()
    ) -> World:
        """A closed rectangular room with its corner at the origin, plus inner walls."""
        if width_m <= 0 or height_m <= 0:
            raise SimConfigError(f"room must have positive size, got {width_m} x {height_m}")
        w, h = float(width_m), float(height_m)
        outer = (
            Wall(0.0, 0.0, w, 0.0),
            Wall(w, 0.0, w, h),
            Wall(w, h, 0.0, h),
            Wall(0.0, h, 0.0, 0.0),
        )
        return cls(walls=outer + tuple(obstacles), bounds=(0.0, 0.0, w, h))

    @classmethod
    def from_mapping(cls, cfg: Mapping[str, Any]) -> World:
        """``{"room_m": [w, h], "walls": [[x0, y0, x1, y1], ...]}`` (the ``[world]`` table)."""
        unknown = set(cfg) - {"room_m", "walls"}
        if unknown:
            raise SimConfigError(f"unknown [world] keys: {sorted(unknown)}")
        try:
            room = cfg.get("room_m", [6.0, 4.0])
            walls = [Wall(*map(float, w)) for w in cfg.get("walls", [])]
            return cls.rectangle_room(float(room[0]), float(room[1]), walls)
        except (TypeError, ValueError, IndexError) as exc:
            if isinstance(exc, SimConfigError):
                raise
            raise SimConfigError(f"bad [world] table: {exc}") from exc

    def ray_cast(self, x_m: float, y_m: float, heading_rad: float) -> float | None:
        """Distance in metres from (x, y) along ``heading_rad`` to the nearest wall, or None."""
        dx, dy = math.cos(heading_rad), math.sin(heading_rad)
        best: float | None = None
        for wall in self.walls:
            t = _ray_segment(x_m, y_m, dx, dy, wall)
            if t is not None and (best is None or t < best):
                best = t
        return best


def _ray_segment(px: float, py: float, dx: float, dy: float, wall: Wall) -> float | None:
    # Solve p + t*d = a + s*(b - a) for t >= 0, 0 <= s <= 1 (2-D cross products).
    ex, ey = wall.x1_m - wall.x0_m, wall.y1_m - wall.y0_m
    denom = dx * ey - dy * ex
    if abs(denom) < _EPS:
        return None  # parallel: a grazing ray does not echo
    wx, wy = wall.x0_m - px, wall.y0_m - py
    t = (wx * ey - wy * ex) / denom
    s = (wx * dy - wy * dx) / denom
    if t < 0.0 or s < -1e-12 or s > 1.0 + 1e-12:
        return None
    return t


def walls_from_rows(rows: Sequence[Sequence[float]]) -> tuple[Wall, ...]:
    """Walls from ``[[x0, y0, x1, y1], ...]``."""
    return tuple(Wall(*map(float, r)) for r in rows)
