"""Closed travelling-salesman tours over small 2-D point sets (the "landmark TSP" of LSDA).

The functions:

- :func:`tour_length` - length of a closed tour;
- :func:`held_karp_tour` - the exact optimum by Held-Karp dynamic programming, O(2^m m^2), for
  m <= 12 (vectorised over subsets);
- :func:`anneal_tour` - simulated annealing with 2-opt and or-opt moves (LSDA.md section 3 step 2);
- :func:`local_tour` - nearest neighbour + 2-opt/or-opt descent (the annealer at zero
  temperature), the cheap alternative.

The annealer is a plain Metropolis chain. At every temperature it draws all its proposals (move
kind, positions, and the acceptance threshold ``-T ln u``) up front, then walks through them in
order, applying the first accepted one and continuing. Hot levels, where most proposals are
accepted, are walked in a tight Python loop; cold levels, where almost all are rejected, are
evaluated in numpy blocks against the current tour (every proposal before the first accepted one
was evaluated against the right tour, so the chain is the same). Both paths consume the same
proposals, so the result depends only on the generator, never on which path ran.

Schedule (Press et al., *Numerical Recipes*, 3rd ed., section 10.12, "anneal"): T0 = the mean edge
length of the starting tour; at each temperature at most ``moves_per_temperature`` proposals
(default 100 m) or ``accepts_per_temperature`` accepted moves (default 10 m), whichever comes
first; then T *= ``cooling`` (default 0.95); stop after a temperature with no accepted move, or
once the levels are cold (acceptance below 5 %) and ``stale_temperatures`` (default 5) levels in
a row have not shortened the best tour (measured: no loss against Held-Karp on 200 random sets,
half the time). The best tour seen is then polished by a steepest-descent pass over the whole
2-opt/or-opt neighbourhood, so the result is always a local optimum of both move kinds.

``start="local"`` is a warm restart instead: the chain starts from :func:`local_tour`'s local
optimum at the temperature where a proposal from it is accepted with probability
``initial_acceptance`` (default 1 %, :func:`acceptance_temperature`), so every level is cold.
It costs a quarter to a sixth of the hot start (m = 6 to 30) and found the Held-Karp optimum
on all 200 random sets of m = 6 to 12 points (the hot start: 198).

Tours are returned canonically: starting at point 0, and of the two directions the one whose
second point has the smaller index.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numpy as np

from slam.errors import SlamError

HELD_KARP_MAX_POINTS = 12
_COLD_ACCEPT_RATIO = 0.05  # below this acceptance ratio a level is walked in numpy
_BLOCK = 128  # proposals per numpy block on cold levels
_PY_CHUNK = 256  # proposals turned into Python lists at a time on hot levels
_MAX_SEGMENT = 3  # or-opt moves segments of 1 to 3 points


class TourError(SlamError, ValueError):
    """Bad input to a tour function (wrong shape, too many points for Held-Karp)."""


def _as_points(points: np.ndarray) -> np.ndarray:
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise TourError(f"points must be (m, 2), got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise TourError("points must be finite")
    return pts


def distance_matrix(points: np.ndarray) -> np.ndarray:
    """(m, m) Euclidean distances between the rows of ``points`` (m, 2)."""
    pts = _as_points(points)
    diff = pts[:, None, :] - pts[None, :, :]
    return np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))


def tour_length(points: np.ndarray, order: np.ndarray | list[int]) -> float:
    """Length of the closed tour visiting ``points`` in ``order`` (back to the start)."""
    pts = _as_points(points)
    idx = np.asarray(order, dtype=int)
    if idx.size < 2:
        return 0.0
    seg = pts[idx] - pts[np.concatenate((idx[1:], idx[:1]))]
    return float(np.sum(np.hypot(seg[:, 0], seg[:, 1])))


def canonical_tour(order: np.ndarray | list[int]) -> np.ndarray:
    """The same cycle starting at its smallest index, in the direction of the smaller neighbour."""
    idx = np.asarray(order, dtype=int)
    if idx.size < 3:
        return np.sort(idx)
    start = int(np.argmin(idx))
    rolled = np.concatenate((idx[start:], idx[:start]))
    if rolled[-1] < rolled[1]:
        rolled[1:] = rolled[1:][::-1].copy()
    return rolled


def held_karp_tour(points: np.ndarray) -> np.ndarray:
    """The optimal closed tour by Held-Karp dynamic programming (exact; m <= 12).

    ``dp[S, j]`` = shortest path from point 0 through the set S of the other points, ending at j.
    Subsets are processed by size; each (size, end point) step is one vectorised numpy min.
    """
    pts = _as_points(points)
    m = pts.shape[0]
    if m > HELD_KARP_MAX_POINTS:
        raise TourError(f"Held-Karp is limited to {HELD_KARP_MAX_POINTS} points, got {m}")
    if m <= 3:
        return np.arange(m)
    dist = distance_matrix(pts)
    n = m - 1  # points 1..m-1 are bit 0..n-1
    full = 1 << n
    dp = np.full((full, n), np.inf)
    parent = np.full((full, n), -1, dtype=np.int64)
    for j in range(n):
        dp[1 << j, j] = dist[0, j + 1]
    masks = np.arange(full)
    popcount = np.array([bin(s).count("1") for s in range(full)])
    inner = dist[1:, 1:]  # inner[k, j] = distance between point k+1 and point j+1
    for size in range(2, n + 1):
        layer = masks[popcount == size]
        for j in range(n):
            sel = layer[(layer >> j) & 1 == 1]
            prev = sel ^ (1 << j)
            cand = dp[prev] + inner[:, j][None, :]
            best = np.argmin(cand, axis=1)
            dp[sel, j] = cand[np.arange(sel.size), best]
            parent[sel, j] = best
    closing = dp[full - 1] + dist[1:, 0]
    end = int(np.argmin(closing))
    order = [end + 1]
    mask, j = full - 1, end
    while True:
        k = int(parent[mask, j])
        if k < 0:
            break
        mask ^= 1 << j
        j = k
        order.append(j + 1)
    order.append(0)
    return canonical_tour(np.array(order[::-1]))


def _nearest_neighbour_tour(dist: np.ndarray) -> list[int]:
    """From point 0, always to the nearest unvisited point (ties: the smaller index)."""
    m = dist.shape[0]
    left = dist.copy()
    left[:, 0] = np.inf
    tour = [0]
    for _ in range(m - 1):
        nxt = int(np.argmin(left[tour[-1]]))
        tour.append(nxt)
        left[:, nxt] = np.inf
    return tour


@dataclass(frozen=True)
class _MoveTable:
    """Every distinct 2-opt and or-opt move of a tour of m points, by tour *position*.

    ``kind`` 0 = 2-opt (reverse positions i..j), 1 = or-opt (move the segment at positions
    i..i+s-1, s = ``j``, to after position k of the remaining points, reversed if ``rev``).
    The length change of move r is ``sum_c sign[r, c] * dist[tour[pa[r, c]], tour[pb[r, c]]]``:
    the positions do not depend on the tour, so a block of moves is evaluated with two gathers
    and a sum. Rows ``[0, n_two_opt)`` are the 2-opt moves.
    """

    kind: np.ndarray
    i: np.ndarray
    j: np.ndarray
    k: np.ndarray
    rev: np.ndarray
    pa: np.ndarray
    pb: np.ndarray
    sign: np.ndarray
    n_two_opt: int
    flat: np.ndarray  # pa * m + pb: the position pairs as indices into an (m, m) table

    @property
    def size(self) -> int:
        return int(self.kind.size)


@lru_cache(maxsize=64)
def _move_table(m: int) -> _MoveTable:
    lo, hi = np.triu_indices(m, 1)
    keep = hi - lo < m - 2  # reversing m-1 or m points gives the same cycle
    lo, hi = lo[keep], hi[keep]
    two_a = np.stack(((lo - 1) % m, lo, (lo - 1) % m, hi, lo, lo), axis=1)
    two_b = np.stack((hi, (hi + 1) % m, lo, (hi + 1) % m, lo, lo), axis=1)
    starts, segs, ks, revs = [], [], [], []
    for seg in range(1, min(_MAX_SEGMENT, m - 3) + 1):
        rem = m - seg
        grid_s, grid_k = np.meshgrid(np.arange(m - seg + 1), np.arange(rem), indexing="ij")
        st, kk = grid_s.ravel(), grid_k.ravel()
        ok = kk != (st - 1) % rem  # back into its own gap: no move
        for rev in (False, True):
            starts.append(st[ok])
            ks.append(kk[ok])
            segs.append(np.full(int(ok.sum()), seg))
            revs.append(np.full(int(ok.sum()), rev))
    if starts:
        start, seg_a = np.concatenate(starts), np.concatenate(segs)
        k, rev_a = np.concatenate(ks), np.concatenate(revs)
    else:
        start = seg_a = k = np.zeros(0, dtype=np.int64)
        rev_a = np.zeros(0, dtype=bool)
    rem_a = m - seg_a
    prev, first = (start - 1) % m, start
    last, nxt = start + seg_a - 1, (start + seg_a) % m
    pu = np.where(k < start, k, k + seg_a)
    k1 = (k + 1) % np.maximum(rem_a, 1)
    pv = np.where(k1 < start, k1, k1 + seg_a)
    x = np.where(rev_a, last, first)
    y = np.where(rev_a, first, last)
    or_a = np.stack((prev, prev, last, pu, y, pu), axis=1).reshape(-1, 6)
    or_b = np.stack((nxt, first, nxt, x, pv, pv), axis=1).reshape(-1, 6)
    n2, n3 = lo.size, start.size
    return _MoveTable(
        kind=np.concatenate((np.zeros(n2, np.int64), np.ones(n3, np.int64))),
        i=np.concatenate((lo, start)).astype(np.int64),
        j=np.concatenate((hi, seg_a)).astype(np.int64),
        k=np.concatenate((np.zeros(n2, np.int64), k)).astype(np.int64),
        rev=np.concatenate((np.zeros(n2, bool), rev_a)),
        pa=np.vstack((two_a, or_a)).astype(np.int64),
        pb=np.vstack((two_b, or_b)).astype(np.int64),
        sign=np.vstack(
            (
                np.tile([1.0, 1.0, -1.0, -1.0, 0.0, 0.0], (n2, 1)),
                np.tile([1.0, -1.0, -1.0, 1.0, 1.0, -1.0], (n3, 1)),
            )
        ),
        n_two_opt=int(n2),
        flat=(np.vstack((two_a, or_a)) * m + np.vstack((two_b, or_b))).astype(np.int64),
    )


def _deltas(
    table: _MoveTable, rows: np.ndarray | slice, arr: np.ndarray, dist_flat: np.ndarray
) -> np.ndarray:
    """Length changes of the moves ``rows`` on the tour ``arr`` (positions -> points)."""
    m = arr.size
    by_position = dist_flat[(arr[:, None] * m + arr[None, :]).ravel()]  # (m * m,)
    return np.einsum("ij,ij->i", by_position[table.flat[rows]], table.sign[rows])


def _draw(rng: np.random.Generator, table: _MoveTable, count: int) -> np.ndarray:
    """``count`` proposals: 2-opt or or-opt with probability 1/2 each (2-opt only when there is
    no or-opt move), uniform within the kind."""
    n2, n3 = table.n_two_opt, table.size - table.n_two_opt
    two = rng.integers(0, n2, size=count)
    if n3 == 0:
        return two
    other = n2 + rng.integers(0, n3, size=count)
    return np.where(rng.random(count) < 0.5, two, other)


def _apply(tour: list[int], kind: int, i: int, j: int, k: int, rev: bool) -> list[int]:
    if kind == 0:
        tour[i : j + 1] = tour[i : j + 1][::-1]
        return tour
    seg = tour[i : i + j]
    rest = tour[:i] + tour[i + j :]
    if rev:
        seg.reverse()
    return rest[: k + 1] + seg + rest[k + 1 :]


def _walk_python(
    tour: list[int], d: list[list[float]], table: _MoveTable, rows: np.ndarray, thr: np.ndarray,
    accept_cap: int,
) -> tuple[list[int], int, float]:
    """Metropolis over the proposals in a tight loop. Returns (tour, accepted, length change).
    Proposals are turned into Python lists a chunk at a time: a hot level usually ends at its
    accept cap long before its last proposal."""
    m = len(tour)
    accepted = 0
    change = 0.0
    for start in range(0, rows.size, _PY_CHUNK):
        sl = rows[start : start + _PY_CHUNK]
        kinds = table.kind[sl].tolist()
        iis, jjs, kks = table.i[sl].tolist(), table.j[sl].tolist(), table.k[sl].tolist()
        revs, thrs = table.rev[sl].tolist(), thr[start : start + _PY_CHUNK].tolist()
        for t in range(len(kinds)):
            i, j = iis[t], jjs[t]
            if kinds[t] == 0:
                a, b, c, e = tour[i - 1], tour[i], tour[j], tour[(j + 1) % m]
                da = d[a]
                delta = da[c] + d[b][e] - da[b] - d[c][e]
                if delta < thrs[t]:
                    tour[i : j + 1] = tour[i : j + 1][::-1]
                    accepted += 1
                    change += delta
            else:
                k = kks[t]
                first, last = tour[i], tour[i + j - 1]
                prev, nxt = tour[i - 1], tour[(i + j) % m]
                pu = k if k < i else k + j
                k1 = (k + 1) % (m - j)
                pv = k1 if k1 < i else k1 + j
                u, v = tour[pu], tour[pv]
                rev = revs[t]
                x, y = (last, first) if rev else (first, last)
                du = d[u]
                delta = d[prev][nxt] - d[prev][first] - d[last][nxt] + du[x] + d[y][v] - du[v]
                if delta < thrs[t]:
                    seg = tour[i : i + j]
                    del tour[i : i + j]
                    if rev:
                        seg.reverse()
                    tour[k + 1 : k + 1] = seg
                    accepted += 1
                    change += delta
            if accepted >= accept_cap:
                return tour, accepted, change
    return tour, accepted, change


def _walk_numpy(
    tour: list[int], dist_flat: np.ndarray, table: _MoveTable, rows: np.ndarray,
    thr: np.ndarray, accept_cap: int,
) -> tuple[list[int], int, float]:
    """The same chain as :func:`_walk_python`, for cold levels: the proposals are evaluated in
    numpy blocks against the current tour (its distances by tour position, rebuilt after each
    accepted move), the first accepted one is applied and the walk goes on right after it.
    Every proposal before an accepted one was thus evaluated on the right tour."""
    accepted = 0
    change = 0.0
    t = 0
    count = rows.size
    m = len(tour)
    flat, sign = table.flat[rows], table.sign[rows]
    by_position = dist_flat[(np.array(tour)[:, None] * m + np.array(tour)[None, :]).ravel()]
    while t < count and accepted < accept_cap:
        end = min(count, t + _BLOCK)
        delta = np.einsum("ij,ij->i", by_position[flat[t:end]], sign[t:end])
        hits = np.flatnonzero(delta < thr[t:end])
        if hits.size == 0:
            t = end
            continue
        h = t + int(hits[0])
        r = int(rows[h])
        tour = _apply(
            tour, int(table.kind[r]), int(table.i[r]), int(table.j[r]), int(table.k[r]),
            bool(table.rev[r]),
        )
        arr = np.array(tour)
        by_position = dist_flat[(arr[:, None] * m + arr[None, :]).ravel()]
        accepted += 1
        change += float(delta[h - t])
        t = h + 1
    return tour, accepted, change


def local_search(tour: list[int], dist: np.ndarray, tol: float = 1e-12) -> list[int]:
    """Steepest descent over all 2-opt and or-opt moves until no move shortens the tour."""
    m = len(tour)
    if m < 4:
        return tour
    table = _move_table(m)
    dist_flat = dist.ravel()
    every = np.arange(table.size)
    for _ in range(10 * m * m):
        delta = _deltas(table, every, np.array(tour), dist_flat)
        r = int(np.argmin(delta))
        if delta[r] >= -tol:
            break
        tour = _apply(
            tour, int(table.kind[r]), int(table.i[r]), int(table.j[r]), int(table.k[r]),
            bool(table.rev[r]),
        )
    return tour


def local_tour(points: np.ndarray) -> np.ndarray:
    """Nearest-neighbour tour polished by 2-opt/or-opt descent: the annealer at zero
    temperature (deterministic, no generator)."""
    pts = _as_points(points)
    if pts.shape[0] <= 3:
        return np.arange(pts.shape[0])
    dist = distance_matrix(pts)
    return canonical_tour(np.array(local_search(_nearest_neighbour_tour(dist), dist)))


def _proposal_weights(table: _MoveTable) -> np.ndarray:
    """Probability of each move under :func:`_draw` (sums to 1)."""
    n2, n3 = table.n_two_opt, table.size - table.n_two_opt
    if n3 == 0:
        return np.full(n2, 1.0 / n2)
    return np.concatenate((np.full(n2, 0.5 / n2), np.full(n3, 0.5 / n3)))


def acceptance_temperature(
    deltas: np.ndarray, weights: np.ndarray, target: float, iterations: int = 24
) -> float:
    """The temperature T at which a proposal drawn with ``weights`` from a tour whose moves
    change its length by ``deltas`` is accepted with probability ``target``:
    ``sum_r w_r min(1, exp(-delta_r / T)) = target`` (bisection on log T; the left side
    grows with T from the weight of the non-uphill moves to 1). When the moves that do not
    lengthen the tour already make up ``target``, the result is 0 (nothing uphill needs
    accepting)."""
    up = deltas > 0.0
    free = float(np.sum(weights[~up]))
    if free >= target or not np.any(up):
        return 0.0
    d_up, w_up = deltas[up], weights[up]
    lo, hi = math.log(float(np.min(d_up))) - 10.0, math.log(float(np.max(d_up))) + 10.0
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        if free + float(w_up @ np.exp(-d_up / math.exp(mid))) < target:
            lo = mid
        else:
            hi = mid
    return math.exp(0.5 * (lo + hi))


def anneal_tour(
    points: np.ndarray,
    rng: np.random.Generator,
    *,
    start: Literal["nearest", "local"] = "nearest",
    initial_acceptance: float = 0.01,
    cooling: float = 0.95,
    moves_per_temperature: int | None = None,
    accepts_per_temperature: int | None = None,
    initial_temperature_m: float | None = None,
    max_temperatures: int = 400,
    stale_temperatures: int = 5,
    polish: bool = True,
) -> np.ndarray:
    """A short closed tour over ``points`` (m, 2) by simulated annealing; returns the order.

    ``start="local"`` (default) anneals from the local optimum of :func:`local_tour` at the
    temperature where a proposal from it is accepted with probability ``initial_acceptance``
    (:func:`acceptance_temperature`): a warm restart that explores the tours a few uphill moves
    away instead of re-melting a tour that is already good. ``start="nearest"`` is the classic
    hot start: the nearest-neighbour tour at T0 = its mean edge length.
    ``initial_temperature_m`` overrides T0 either way. ``moves_per_temperature`` defaults to
    100 m, ``accepts_per_temperature`` to 10 m (set it to ``moves_per_temperature`` to disable
    the early end of a level); ``stale_temperatures`` ends a cold run that stopped improving
    (set it to ``max_temperatures`` for the plain rule). Deterministic given ``rng``.
    """
    pts = _as_points(points)
    m = pts.shape[0]
    if not 0.0 < cooling < 1.0:
        raise TourError(f"cooling must be in (0, 1), got {cooling}")
    if start not in ("local", "nearest"):
        raise TourError(f"start must be 'local' or 'nearest', got {start!r}")
    if not 0.0 < initial_acceptance < 1.0:
        raise TourError(f"initial_acceptance must be in (0, 1), got {initial_acceptance}")
    if m <= 3:
        return np.arange(m)
    dist = distance_matrix(pts)
    dist_flat = dist.ravel()
    table = _move_table(m)
    n_moves = 100 * m if moves_per_temperature is None else int(moves_per_temperature)
    cap = 10 * m if accepts_per_temperature is None else int(accepts_per_temperature)
    if n_moves < 1 or cap < 1:
        raise TourError("moves_per_temperature and accepts_per_temperature must be >= 1")
    tour = _nearest_neighbour_tour(dist)
    if start == "local":
        tour = local_search(tour, dist)
        if initial_temperature_m is None:
            deltas = _deltas(table, slice(None), np.array(tour), dist_flat)
            temperature = acceptance_temperature(
                deltas, _proposal_weights(table), initial_acceptance
            )
        else:
            temperature = initial_temperature_m
    else:
        temperature = (
            tour_length(pts, tour) / m if initial_temperature_m is None else initial_temperature_m
        )
    length = tour_length(pts, tour)
    d_list: list[list[float]] | None = None  # built on the first hot level
    best, best_length = list(tour), length
    ratio = initial_acceptance if start == "local" else 1.0
    stale = 0
    for _ in range(max_temperatures):
        if not temperature > 0.0:
            break
        rows = _draw(rng, table, n_moves)
        thr = -temperature * np.log1p(-rng.random(n_moves))  # -T ln u, u in (0, 1]
        if ratio < _COLD_ACCEPT_RATIO:
            tour, accepted, change = _walk_numpy(tour, dist_flat, table, rows, thr, cap)
        else:
            if d_list is None:
                d_list = dist.tolist()
            tour, accepted, change = _walk_python(tour, d_list, table, rows, thr, cap)
        length += change
        if length < best_length - 1e-12:
            best, best_length = list(tour), length
            stale = 0
        else:
            stale += 1
        if accepted == 0:
            break
        ratio = accepted / n_moves
        if ratio < _COLD_ACCEPT_RATIO and stale >= stale_temperatures:
            break
        temperature *= cooling
    if polish:
        best = local_search(best, dist)
    return canonical_tour(np.array(best))


def tour_edges(points: np.ndarray, order: np.ndarray) -> np.ndarray:
    """Lengths of the m edges of the closed tour: edge t joins order[t] and order[t+1]."""
    pts = _as_points(points)
    idx = np.asarray(order, dtype=int)
    seg = pts[np.concatenate((idx[1:], idx[:1]))] - pts[idx]
    return np.hypot(seg[:, 0], seg[:, 1])


__all__ = [
    "HELD_KARP_MAX_POINTS",
    "TourError",
    "anneal_tour",
    "canonical_tour",
    "distance_matrix",
    "held_karp_tour",
    "local_search",
    "local_tour",
    "tour_edges",
    "tour_length",
]
