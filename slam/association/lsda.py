"""``lsda``: Landmark Sequence Data Association, as read in docs/slam_association.md section 4.

Per scan:

0. predict the map landmarks in the field of view widened by 3 sigma; individual
   compatibility D (shared with every associator); candidates of observation i are the
   landmarks with D_ij < chi2(2, 0.99), plus "new". Fewer than 3 observations: JCBB, reported
   in ``diagnostics.fallbacks``.
1. observations p_i and predicted landmarks q_j as points in the robot frame.
2. a closed tour over the observations, cut at its L longest edges: L chains. The default
   ``tour="local"`` is a nearest-neighbour tour with 2-opt/or-opt descent (the annealer at zero
   temperature: the paper's simulated annealing costs 15 ms per tour in Python and gave the
   same associations on every benchmark scene); ``"anneal"`` (with ``anneal_options``, e.g.
   ``{"start": "local"}`` for a warm restart) and ``"held-karp"`` (m <= 12) are options.
3. correlation = Viterbi along the chain (:func:`viterbi_chain`).
4. rigid fit q -> p (Kabsch), seeded by a consensus over the Viterbi pairs (every two pairs
   define a motion; the largest inlier set wins), rejected beyond 4 sigma of heading.
5. global one-to-one reassignment in the corrected frame (Hungarian), refit, 2-3 times.
6. joint compatibility re-linearised at the corrected pose, drop-worst.
7. the matched subset is re-toured and steps 3-6 repeated (the paper's steps 4 and 5); the
   best of all hypotheses has the most pairings, then the smallest joint NIS. A best
   hypothesis of fewer than ``min_pairs`` (3) pairings with an ambiguous one pairs nothing.
8. unpaired observations: new beyond chi2(2, 0.999) from every predicted landmark in the
   corrected frame, else discarded.

Step 9 (update, augment) is the caller's: :func:`slam.association.apply_association`.
The annealer's generator is ``default_rng([seed, scan counter])``: deterministic per run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Unpack

import numpy as np

from slam.association.base import Fallback
from slam.association.lsda_frame import ScanCache, ScanFrame
from slam.association.pipeline import PipelineOptions, ScanRng, Tally, VerifiedPipeline
from slam.association.tsp import tour_edges
from slam.association.verification import Hypothesis, verify
from slam.errors import SlamError
from slam.linalg import pair_indices, submatrix

#: unary score of "new" (docs/slam_association.md section 4, step 3: "a constant penalty about 6")
DEFAULT_NEW_PENALTY = 6.0
#: a sequence needs at least this many observations (fewer: the scan goes to JCBB)
MIN_SEQUENCE_OBSERVATIONS = 3
#: Viterbi steps with at most this many (from, to) state pairs run in plain Python
_PY_STEP_MAX_STATES = 64


def chains_from_tour(points: np.ndarray, order: np.ndarray, n_cuts: int) -> list[list[int]]:
    """The closed tour opened at each of its ``n_cuts`` longest edges (longest first): each
    chain starts right after the cut edge and ends right before it."""
    m = order.size
    edges = tour_edges(points, order)
    cuts = np.argsort(-edges, kind="stable")[: max(1, min(n_cuts, m))]
    lst = order.tolist()
    return [lst[c + 1 :] + lst[: c + 1] for c in cuts.tolist()]


@dataclass(frozen=True)
class _ChainGeometry:
    """Per-scan tables of the Viterbi pairwise score over the candidate landmarks: distances
    |q_j - q_k| and the map variance of |l_j - l_k| (with the cross-covariance term)."""

    local: np.ndarray  # (n,) index into the tables, -1 for a landmark no observation gates
    dq: np.ndarray  # (c, c)
    var_map: np.ndarray  # (c, c)


def chain_geometry(frame: ScanFrame) -> _ChainGeometry:
    cols = np.flatnonzero(frame.compatible.any(axis=0))
    local = np.full(frame.n, -1, dtype=np.intp)
    local[cols] = np.arange(cols.size)
    q = frame.q[cols]
    qd = q[:, None, :] - q[None, :, :]
    dq = np.hypot(qd[..., 0], qd[..., 1])
    slots = frame.pred.slots[cols]
    lms = frame.ekf.landmarks[slots]
    diff = lms[:, None, :] - lms[None, :, :]  # world frame
    u = diff / np.maximum(np.hypot(diff[..., 0], diff[..., 1]), 1e-12)[..., None]
    idx = pair_indices(frame.ekf.landmark_rows(slots))
    block = submatrix(frame.ekf.P, idx, idx).reshape(cols.size, 2, cols.size, 2)
    cross = block.transpose(0, 2, 1, 3)  # (c, c, 2, 2): cov(l_j, l_k)
    own = frame.lm_cov_world[cols]
    var = (
        np.einsum("abi,aij,abj->ab", u, own, u)
        + np.einsum("abi,bij,abj->ab", u, own, u)
        - 2.0 * np.einsum("abi,abij,abj->ab", u, cross, u)
    )
    return _ChainGeometry(local=local, dq=dq, var_map=np.maximum(var, 0.0))


class ChainScorer:
    """Per-scan tables of the Viterbi pass: candidates, unary scores and, per ordered pair of
    observations, the pairwise block (built once: the L chains of one tour share all their
    edges but one)."""

    def __init__(self, frame: ScanFrame, new_penalty: float = DEFAULT_NEW_PENALTY) -> None:
        self.frame = frame
        geo = chain_geometry(frame)
        self.cand = [np.flatnonzero(frame.compatible[i]) for i in range(frame.m)]
        self.unary = [
            np.concatenate((-0.5 * frame.dist[i, c], [-new_penalty]))
            for i, c in enumerate(self.cand)
        ]
        self._geo = geo
        self._local = [geo.local[c] for c in self.cand]
        self._trans: dict[tuple[int, int], np.ndarray] = {}
        self._unary_list = [u.tolist() for u in self.unary]
        self._cols: dict[tuple[int, int], list[list[float]]] = {}

    def _columns(self, a: int, b: int) -> list[list[float]]:
        """The transition from a to b as Python lists, one per state of b."""
        cols = self._cols.get((a, b))
        if cols is None:
            cols = self._cols[(a, b)] = self.transition(a, b).T.tolist()
        return cols

    def transition(self, a: int, b: int) -> np.ndarray:
        """Pairwise scores (c_a + 1, c_b + 1) from observation a to b; last row/col = new."""
        key = (a, b)
        cached = self._trans.get(key)
        if cached is not None:
            return cached
        frame = self.frame
        ca, cb = self.cand[a], self.cand[b]
        trans = np.zeros((ca.size + 1, cb.size + 1))
        if ca.size and cb.size:
            d = frame.p[a] - frame.p[b]
            dp = math.hypot(d[0], d[1])
            u = d / max(dp, 1e-12)
            var_obs = float(u @ (frame.p_cov[a] + frame.p_cov[b]) @ u)
            rows, cols = self._local[a][:, None], self._local[b][None, :]
            dq = self._geo.dq[rows, cols]
            var = var_obs + self._geo.var_map[rows, cols]
            block = -((dp - dq) ** 2) / (2.0 * var)
            block[ca[:, None] == cb[None, :]] = -np.inf
            trans[: ca.size, : cb.size] = block
        self._trans[key] = trans
        return trans

    def best_labelling(self, chain: list[int]) -> list[tuple[int, int]]:
        """The Viterbi pass along ``chain`` (see :func:`viterbi_chain`)."""
        if not chain:
            return []
        score: np.ndarray | list[float] = self.unary[chain[0]]
        back: list[np.ndarray | list[int]] = []
        for t in range(1, len(chain)):
            a, b = chain[t - 1], chain[t]
            trans = self.transition(a, b)
            if trans.size <= _PY_STEP_MAX_STATES:
                # a few states: plain Python beats numpy's per-call cost (same sums, same
                # first-maximum rule, so the same result)
                prev = score.tolist() if isinstance(score, np.ndarray) else score
                arg: list[int] = []
                new: list[float] = []
                for col, u in zip(self._columns(a, b), self._unary_list[b]):
                    vals = [sc + x for sc, x in zip(prev, col)]
                    top = max(vals)
                    arg.append(vals.index(top))
                    new.append(top + u)
                score = new
                back.append(arg)
            else:
                total = np.asarray(score)[:, None] + trans
                back.append(np.argmax(total, axis=0))
                score = np.max(total, axis=0) + self.unary[b]
        final = score.tolist() if isinstance(score, np.ndarray) else score
        state = final.index(max(final))
        states = [state]
        for arg_t in reversed(back):
            state = int(arg_t[state])
            states.append(state)
        states.reverse()
        best_use: dict[int, tuple[float, int]] = {}
        for t, st in enumerate(states):
            cand = self.cand[chain[t]]
            if st < cand.size:
                j = int(cand[st])
                u_score = float(self.unary[chain[t]][st])
                if j not in best_use or u_score > best_use[j][0]:
                    best_use[j] = (u_score, t)
        return sorted((chain[t], j) for j, (_, t) in best_use.items())


def viterbi_chain(
    frame: ScanFrame,
    chain: list[int],
    new_penalty: float = DEFAULT_NEW_PENALTY,
    scorer: ChainScorer | None = None,
) -> list[tuple[int, int]]:
    """Step 3: the best labelling of the chain's observations with candidate landmarks or
    "new". Unary: -D_ij / 2, or -``new_penalty``. Pairwise for consecutive observations a, b
    labelled j, k: -(|p_a - p_b| - |q_j - q_k|)^2 / (2 sigma^2), sigma^2 = both observation
    covariances projected on the edge + the map variance of |l_j - l_k|; j == k is forbidden;
    0 when either is "new". A landmark used again further along the chain is kept where its
    unary score is best, the other uses become "new". Cost O(m c^2). Returns (observation,
    prediction column) pairs."""
    scorer = ChainScorer(frame, new_penalty) if scorer is None else scorer
    return scorer.best_labelling(chain)


class LsdaAssociator(VerifiedPipeline):
    """Landmark sequence data association (docs/slam_association.md section 4); options with
    defaults: its own and the shared :class:`~slam.association.pipeline.PipelineOptions`."""

    name = "lsda"

    def __init__(
        self,
        *,
        n_cuts: int = 3,
        iterations: int = 2,
        new_penalty: float = DEFAULT_NEW_PENALTY,
        single_pair: bool = False,
        **options: Unpack[PipelineOptions],
    ) -> None:
        super().__init__(**options)
        if n_cuts < 1 or iterations < 1 or self.refits < 1:
            raise SlamError("n_cuts, iterations and refits must be >= 1")
        #: verify a seed of one pairing with a translation-only fit instead of rejecting it
        #: (a sparse sensor's window with one mapped landmark; docs/slam_association.md)
        self.single_pair = bool(single_pair)
        self.n_cuts = n_cuts
        self.iterations = iterations
        self.new_penalty = new_penalty

    def _too_few(self, frame: ScanFrame) -> Fallback | None:
        if frame.m >= MIN_SEQUENCE_OBSERVATIONS:
            return None
        return Fallback(
            self.name, "too_few_observations",
            {"observations": frame.m, "minimum": MIN_SEQUENCE_OBSERVATIONS},
        )

    def _search(
        self, frame: ScanFrame, cache: ScanCache, rng: ScanRng, tally: Tally
    ) -> Hypothesis | None:
        best: Hypothesis | None = None
        scorer = ChainScorer(frame, self.new_penalty)
        verified: dict[tuple[tuple[int, int], ...], Hypothesis | None] = {}
        tours: dict[tuple[int, ...], np.ndarray] = {}
        done: set[tuple[int, ...]] = set()
        subsets: list[tuple[int, ...]] = [tuple(range(frame.m))]
        for iteration in range(self.iterations):
            next_subsets: list[tuple[int, ...]] = []
            for subset in subsets:
                if len(subset) < 3:
                    continue
                if subset not in tours:
                    order = self._tour(frame.p[list(subset)], rng)
                    tours[subset] = np.array(subset)[order]
                    tally.tours += 1
                for cut, chain in enumerate(
                    chains_from_tour(frame.p, tours[subset], self.n_cuts)
                ):
                    key = tuple(chain)
                    if key in done:
                        continue
                    done.add(key)
                    tally.hypotheses += 1
                    seed_pairs = scorer.best_labelling(chain)
                    seed_key = tuple(seed_pairs)
                    if seed_key not in verified:  # the same seed verifies the same way
                        verified[seed_key] = verify(
                            frame, seed_pairs, cache, refits=self.refits,
                            heading_sigmas=self.heading_sigmas,
                            source=f"iteration {iteration + 1}, cut {cut + 1}",
                            single_pair=self.single_pair,
                        )
                    hyp = verified[seed_key]
                    if hyp is None:
                        tally.rejected += 1
                        continue
                    if hyp.better_than(best):
                        best = hyp
                    matched = tuple(sorted(i for i, _ in hyp.pairs))
                    if matched not in next_subsets:
                        next_subsets.append(matched)
            subsets = next_subsets
        return best
