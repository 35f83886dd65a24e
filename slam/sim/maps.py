"""Landmark maps and waypoint routes: parse Bailey's CSV files, generate maps of a density.

No file I/O here (the slam layer does none): the caller reads the text and passes it in.
The format of ``../data/bailey/*_lm.csv`` and ``*_wp.csv``: a header line ``x,y``, then one
point per line, two decimal numbers in metres.
"""

from __future__ import annotations

import math

import numpy as np

from slam.errors import MapFileError


def parse_points_csv(text: str, source: str = "<text>") -> np.ndarray:
    """Points (n, 2) from ``x,y`` CSV text; :class:`MapFileError` on anything else."""
    lines = [ln.strip() for ln in text.splitlines()]
    lines = [ln for ln in lines if ln and not ln.startswith("#")]
    if not lines:
        raise MapFileError(f"{source}: empty map file")
    header = [c.strip().lower() for c in lines[0].split(",")]
    if header != ["x", "y"]:
        raise MapFileError(f"{source}: line 1: expected header 'x,y', got {lines[0]!r}")
    points: list[tuple[float, float]] = []
    for number, line in enumerate(lines[1:], start=2):
        cells = line.split(",")
        if len(cells) != 2:
            raise MapFileError(f"{source}: line {number}: expected 2 columns, got {len(cells)}")
        try:
            x, y = float(cells[0]), float(cells[1])
        except ValueError:
            raise MapFileError(f"{source}: line {number}: not a number: {line!r}") from None
        if not (math.isfinite(x) and math.isfinite(y)):
            raise MapFileError(f"{source}: line {number}: not finite: {line!r}")
        points.append((x, y))
    if not points:
        raise MapFileError(f"{source}: no points after the header")
    return np.array(points, dtype=float)


def distance_to_polyline(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """Distance (n,) of each point to the polyline (k, 2) (k >= 1)."""
    pts = np.asarray(points, float).reshape(-1, 2)
    poly = np.asarray(polyline, float).reshape(-1, 2)
    if poly.shape[0] == 1:
        return np.hypot(*(pts - poly[0]).T)
    a, b = poly[:-1], poly[1:]
    ab = b - a
    len2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12)
    ap = pts[:, None, :] - a[None, :, :]
    t = np.clip(np.einsum("nkj,kj->nk", ap, ab) / len2, 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    return np.min(np.hypot(*(pts[:, None, :] - closest).transpose(2, 0, 1)), axis=1)


def generate_map(
    route: np.ndarray,
    density_per_km2: float,
    rng: np.random.Generator,
    *,
    corridor_m: float = 35.0,
    min_separation_m: float = 2.0,
    layout: str = "stratified",
) -> np.ndarray:
    """Landmarks within ``corridor_m`` of the route polyline, ``density_per_km2`` on average.

    ``layout="stratified"``: one landmark uniformly at random in each square cell of area
    1 / density (the count in view varies little along the route); ``"uniform"``: a Poisson
    process of that density. Either way a landmark closer than ``min_separation_m`` to an
    earlier one is dropped.
    """
    if not (math.isfinite(density_per_km2) and density_per_km2 > 0.0):
        raise MapFileError(f"map density must be > 0 per km^2, got {density_per_km2}")
    poly = np.asarray(route, float).reshape(-1, 2)
    lo = poly.min(axis=0) - corridor_m
    hi = poly.max(axis=0) + corridor_m
    if layout == "stratified":
        cell = 1000.0 / math.sqrt(density_per_km2)
        nx, ny = (int(v) for v in np.ceil((hi - lo) / cell))
        gx, gy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
        corners = lo + cell * np.column_stack((gx.ravel(), gy.ravel()))
        cand = corners + cell * rng.uniform(size=corners.shape)
    elif layout == "uniform":
        n_draw = int(rng.poisson(density_per_km2 * float(np.prod(hi - lo)) / 1e6))
        cand = lo + rng.uniform(size=(n_draw, 2)) * (hi - lo)
    else:
        raise MapFileError(f"unknown map layout {layout!r} (stratified or uniform)")
    cand = cand[distance_to_polyline(cand, poly) <= corridor_m]
    kept: list[np.ndarray] = []
    for p in cand:
        if kept and np.min(np.hypot(*(np.asarray(kept) - p).T)) < min_separation_m:
            continue
        kept.append(p)
    return np.asarray(kept, dtype=float).reshape(-1, 2)
