"""Closed travelling-salesman tours over small 2-D point sets (the "landmark TSP" of LSDA,
docs/slam_association.md section 6).

- :func:`tour_length`, :func:`tour_edges`, :func:`canonical_tour`;
- :func:`held_karp_tour` - the exact optimum by Held-Karp dynamic programming, O(2^m m^2), for
  m <= 12 (vectorised over subsets);
- :func:`local_tour` - nearest neighbour + steepest 2-opt/or-opt descent (the annealer at zero
  temperature), the default tour of ``lsda``;
- the 2-opt and or-opt moves (:class:`MoveTable`), the one definition of each move and of its
  length change, shared by the descent and by the annealer (:mod:`slam.association.anneal`).

Tours are returned canonically: starting at point 0, and of the two directions the one whose
second point has the smaller index.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from slam.errors import SlamError

HELD_KARP_MAX_POINTS = 12
MAX_SEGMENT = 3  # or-opt moves segments of 1 to 3 points


class TourError(SlamError, ValueError):
    """Bad input to a tour function (wrong shape, too many points for Held-Karp)."""


def as_points(points: np.ndarray) -> np.ndarray:
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise TourError(f"points must be (m, 2), got shape {pts.shape}")
    if not np.isfinite(pts).all():
        raise TourError("points must be finite")
    return pts


def distance_matrix(points: np.ndarray) -> np.ndarray:
    """(m, m) Euclidean distances between the rows of ``points`` (m, 2)."""
    pts = as_points(points)
    diff = pts[:, None, :] - pts[None, :, :]
    return np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))


def tour_length(points: np.ndarray, order: np.ndarray | list[int]) -> float:
    """Length of the closed tour visiting ``points`` in ``order`` (back to the start)."""
    pts = as_points(points)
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
    pts = as_points(points)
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


def nearest_neighbour_tour(dist: np.ndarray) -> list[int]:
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
class MoveTable:
    """Every distinct 2-opt and or-opt move of a tour of m points, by tour *position*.

    ``kind`` 0 = 2-opt (reverse positions i..j), 1 = or-opt (move the segment at positions
    i..i+s-1, s = ``j``, to after position k of the remaining points, reversed if ``rev``).
    The length change of move r is ``sum_c sign[r, c] * dist[tour[pa[r, c]], tour[pb[r, c]]]``
    (2-opt: the two new edges minus the two old ones; or-opt: the gap the segment leaves is
    closed, the segment's two end edges removed, the gap it enters opened and its two new end
    edges added): the positions do not depend on the tour, so a block of moves is evaluated
    with two gathers and a sum (:func:`move_deltas`); ``terms`` are the same terms as Python
    values, for evaluating one move at a time. Rows ``[0, n_two_opt)`` are the 2-opt moves.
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
    #: per move, its nonzero terms ``(pa, pb, sign > 0)`` in column order, as Python values
    terms: tuple[tuple[tuple[int, int, bool], ...], ...]
    #: per move, ``(kind, i, j, k, rev)`` as Python values, for :func:`apply_move`
    moves: tuple[tuple[int, int, int, int, bool], ...]

    @property
    def size(self) -> int:
        return int(self.kind.size)

    def move(self, r: int) -> tuple[int, int, int, int, bool]:
        """``(kind, i, j, k, rev)`` of move ``r``, for :func:`apply_move`."""
        return self.moves[int(r)]


@lru_cache(maxsize=64)
def move_table(m: int) -> MoveTable:
    """The moves of a tour of ``m`` points (cached per m)."""
    lo, hi = np.triu_indices(m, 1)
    keep = hi - lo < m - 2  # reversing m-1 or m points gives the same cycle
    lo, hi = lo[keep], hi[keep]
    two_a = np.stack(((lo - 1) % m, lo, (lo - 1) % m, hi, lo, lo), axis=1)
    two_b = np.stack((hi, (hi + 1) % m, lo, (hi + 1) % m, lo, lo), axis=1)
    starts, segs, ks, revs = [], [], [], []
    for seg in range(1, min(MAX_SEGMENT, m - 3) + 1):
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
    pa = np.vstack((two_a, or_a)).astype(np.int64)
    pb = np.vstack((two_b, or_b)).astype(np.int64)
    sign = np.vstack(
        (
            np.tile([1.0, 1.0, -1.0, -1.0, 0.0, 0.0], (n2, 1)),
            np.tile([1.0, -1.0, -1.0, 1.0, 1.0, -1.0], (n3, 1)),
        )
    )
    terms = tuple(
        tuple((a, b, sg > 0.0) for a, b, sg in zip(ra, rb, rs) if sg != 0.0)
        for ra, rb, rs in zip(pa.tolist(), pb.tolist(), sign.tolist())
    )
    kind = np.concatenate((np.zeros(n2, np.int64), np.ones(n3, np.int64)))
    i_a = np.concatenate((lo, start)).astype(np.int64)
    j_a = np.concatenate((hi, seg_a)).astype(np.int64)
    k_a = np.concatenate((np.zeros(n2, np.int64), k)).astype(np.int64)
    rev_all = np.concatenate((np.zeros(n2, bool), rev_a))
    return MoveTable(
        kind=kind,
        i=i_a,
        j=j_a,
        k=k_a,
        rev=rev_all,
        pa=pa,
        pb=pb,
        sign=sign,
        n_two_opt=int(n2),
        flat=pa * m + pb,
        terms=terms,
        moves=tuple(
            zip(kind.tolist(), i_a.tolist(), j_a.tolist(), k_a.tolist(), rev_all.tolist())
        ),
    )


def position_distances(tour: list[int] | np.ndarray, dist_flat: np.ndarray) -> np.ndarray:
    """The distances between tour *positions*, flattened (m * m,): entry ``a * m + b`` is the
    distance between the points at positions a and b of ``tour``."""
    arr = np.asarray(tour)
    m = arr.size
    return dist_flat[(arr[:, None] * m + arr[None, :]).ravel()]


def move_deltas(flat: np.ndarray, sign: np.ndarray, by_position: np.ndarray) -> np.ndarray:
    """Length changes of the moves whose rows of :attr:`MoveTable.flat` and
    :attr:`MoveTable.sign` are ``flat`` and ``sign``, on the tour whose
    :func:`position_distances` are ``by_position``: a gather and a sum per block."""
    return np.einsum("ij,ij->i", by_position[flat], sign)


def apply_move(tour: list[int], kind: int, i: int, j: int, k: int, rev: bool) -> None:
    """Apply one move of :class:`MoveTable` (its ``kind, i, j, k, rev``) to ``tour`` in place."""
    if kind == 0:
        tour[i : j + 1] = tour[i : j + 1][::-1]
        return
    seg = tour[i : i + j]
    del tour[i : i + j]
    if rev:
        seg.reverse()
    tour[k + 1 : k + 1] = seg


def local_search(tour: list[int], dist: np.ndarray, tol: float = 1e-12) -> list[int]:
    """Steepest descent over all 2-opt and or-opt moves until no move shortens the tour."""
    m = len(tour)
    if m < 4:
        return tour
    table = move_table(m)
    dist_flat = dist.ravel()
    for _ in range(10 * m * m):
        delta = move_deltas(table.flat, table.sign, position_distances(tour, dist_flat))
        r = int(np.argmin(delta))
        if delta[r] >= -tol:
            break
        apply_move(tour, *table.move(r))
    return tour


def local_tour(points: np.ndarray) -> np.ndarray:
    """Nearest-neighbour tour polished by 2-opt/or-opt descent: the annealer at zero
    temperature (deterministic, no generator)."""
    pts = as_points(points)
    if pts.shape[0] <= 3:
        return np.arange(pts.shape[0])
    dist = distance_matrix(pts)
    return canonical_tour(np.array(local_search(nearest_neighbour_tour(dist), dist)))


def tour_edges(points: np.ndarray, order: np.ndarray) -> np.ndarray:
    """Lengths of the m edges of the closed tour: edge t joins order[t] and order[t+1]."""
    pts = as_points(points)
    idx = np.asarray(order, dtype=int)
    seg = pts[np.concatenate((idx[1:], idx[:1]))] - pts[idx]
    return np.hypot(seg[:, 0], seg[:, 1])


__all__ = [
    "HELD_KARP_MAX_POINTS",
    "MoveTable",
    "TourError",
    "apply_move",
    "canonical_tour",
    "distance_matrix",
    "held_karp_tour",
    "local_search",
    "local_tour",
    "move_deltas",
    "move_table",
    "nearest_neighbour_tour",
    "position_distances",
    "tour_edges",
    "tour_length",
]
