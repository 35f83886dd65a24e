"""``lsda-literal``: the ablation of LSDA.md section 3 (last paragraph): the paper read literally.

Two tours, one over the observations and one over the prediction landmarks (the map landmarks
inside the field of view at the estimated pose, not widened), each turned into a cyclic
signal of edge lengths and turning angles, quantities a rigid motion leaves unchanged. The
"correlation function" is a windowed cyclic cross-correlation: every window of ``window``
consecutive observation-tour vertices is scored against every shift of the prediction tour in
both directions,
``-sum (e_obs - e_pred)^2 / (2 sigma_e^2) - sum (a_obs - a_pred)^2 / (2 sigma_a^2)``.
The ``peaks`` best alignments each give a seed pairing (vertex against vertex, kept where
individually compatible) that is verified exactly as ``lsda`` verifies its chains (rigid fit,
heading check, reassignment in the corrected frame, joint compatibility at the corrected
pose); the best verified hypothesis wins (most pairings, then smallest joint NIS).

It shows what the literal reading gives: one inserted or missing landmark reorders a tour
locally, so only fragments of the two signals align.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from slam.association._lsda_common import (
    Hypothesis,
    ScanFrame,
    Tally,
    build_frame,
    hypothesis_result,
    is_weak,
    prior_frame_result,
    verify,
)
from slam.association.base import AssociationResult, Scan
from slam.association.jcbb import DEFAULT_NODE_BUDGET, jcbb_result, jcbb_search
from slam.association.lsda import TourMethod
from slam.association.prediction import CHI2_2_AUGMENT, CHI2_2_GATE
from slam.association.tsp import (
    HELD_KARP_MAX_POINTS,
    anneal_tour,
    held_karp_tour,
    local_tour,
)
from slam.ekf import EkfSlam
from slam.errors import SlamError
from slam.geometry import wrap_angle
from slam.models.observation import SensorFov


def tour_signal(points: np.ndarray, order: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Edge lengths ``e[t] = |x[o[t+1]] - x[o[t]]|`` and turning angles ``a[t]`` at vertex
    ``o[t]`` (from the incoming to the outgoing edge) of a closed tour."""
    x = points[order]
    out = np.roll(x, -1, axis=0) - x
    edges = np.hypot(out[:, 0], out[:, 1])
    heading = np.arctan2(out[:, 1], out[:, 0])
    turns = wrap_angle(heading - np.roll(heading, 1))
    return edges, np.asarray(turns)


def window_scores(
    obs_edges: np.ndarray,
    obs_turns: np.ndarray,
    pred_edges: np.ndarray,
    pred_turns: np.ndarray,
    window: int,
    edge_var_m2: float,
) -> np.ndarray:
    """Scores (m, n) of the observation window starting at vertex w against the prediction
    window starting at vertex s: edges w..w+W-2 and the turning angles at the interior
    vertices w+1..w+W-2 (cyclic)."""
    m, n = obs_edges.size, pred_edges.size
    w_idx = (np.arange(m)[:, None] + np.arange(window - 1)[None, :]) % m  # (m, W-1)
    s_idx = (np.arange(n)[:, None] + np.arange(window - 1)[None, :]) % n  # (n, W-1)
    eo, ep = obs_edges[w_idx], pred_edges[s_idx]
    score = -np.sum((eo[:, None, :] - ep[None, :, :]) ** 2, axis=2) / (2.0 * edge_var_m2)
    if window >= 3:
        wi = (np.arange(m)[:, None] + np.arange(1, window - 1)[None, :]) % m
        si = (np.arange(n)[:, None] + np.arange(1, window - 1)[None, :]) % n
        e_in = obs_edges[(wi - 1) % m]
        e_out = obs_edges[wi]
        inv2 = 1.0 / np.maximum(e_in, 1e-6) ** 2 + 1.0 / np.maximum(e_out, 1e-6) ** 2
        var_a = edge_var_m2 * inv2
        da = wrap_angle(obs_turns[wi][:, None, :] - pred_turns[si][None, :, :])
        score -= np.sum(np.asarray(da) ** 2 / (2.0 * var_a[:, None, :]), axis=2)
    return score


class LsdaLiteralAssociator:
    """Tour-against-tour windowed correlation, verified like ``lsda`` (module docstring)."""

    name = "lsda-literal"

    def __init__(
        self,
        *,
        seed: int = 0,
        fov: SensorFov | None = None,
        gate: float = CHI2_2_GATE,
        augment_gate: float = CHI2_2_AUGMENT,
        joint_p: float = 0.99,
        widen_sigma: float = 3.0,
        window: int = 5,
        peaks: int = 5,
        refits: int = 3,
        heading_sigmas: float = 4.0,
        tour: TourMethod = "local",
        anneal_options: dict[str, Any] | None = None,
        jcbb_node_budget: int = DEFAULT_NODE_BUDGET,
        min_pairs: int = 3,
    ) -> None:
        if tour not in ("anneal", "held-karp", "local"):
            raise SlamError(f"tour must be 'anneal', 'held-karp' or 'local', got {tour!r}")
        if window < 2 or peaks < 1:
            raise SlamError("window must be >= 2 and peaks >= 1")
        self.seed = int(seed)
        self.fov = SensorFov() if fov is None else fov
        self.gate = gate
        self.augment_gate = augment_gate
        self.joint_p = joint_p
        self.widen_sigma = widen_sigma
        self.window = window
        self.peaks = peaks
        self.refits = refits
        self.heading_sigmas = heading_sigmas
        self.tour = tour
        self.anneal_options = dict(anneal_options or {})
        self.jcbb_node_budget = jcbb_node_budget
        self.min_pairs = int(min_pairs)
        self._scan_counter = 0

    def _tour(self, points: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        if self.tour == "held-karp" and points.shape[0] <= HELD_KARP_MAX_POINTS:
            return held_karp_tour(points)
        if self.tour == "local":
            return local_tour(points)
        return anneal_tour(points, rng, **self.anneal_options)

    def associate(self, ekf: EkfSlam, scan: Scan) -> AssociationResult:
        rng = np.random.default_rng([self.seed, self._scan_counter])
        self._scan_counter += 1
        frame = build_frame(
            ekf, scan, self.fov, self.widen_sigma, self.gate, self.augment_gate, self.joint_p
        )
        tally = Tally()
        if not frame.compatible.any():
            return prior_frame_result(self.name, frame, tally)
        in_view = np.flatnonzero(self.fov.contains(frame.q))
        if frame.m < 3 or in_view.size < 3:
            tally.fallbacks.append(
                f"lsda-literal: {frame.m} observations, {in_view.size} predicted in view: jcbb"
            )
            return self._jcbb(frame, tally)
        best = self._search(frame, in_view, rng, tally)
        if best is None:
            tally.fallbacks.append("lsda-literal: no peak survived verification: jcbb")
            return self._jcbb(frame, tally)
        if is_weak(frame, best, self.min_pairs):
            tally.fallbacks.append(
                f"lsda-literal: {len(best.pairs)} ambiguous pairings < {self.min_pairs}: none kept"
            )
            return prior_frame_result(self.name, frame, tally)
        return hypothesis_result(self.name, frame, best, tally)

    def _jcbb(self, frame: ScanFrame, tally: Tally) -> AssociationResult:
        outcome = jcbb_search(
            frame.ekf, frame.scan, frame.pred, frame.dist, gate=self.gate,
            joint_p=self.joint_p, node_budget=self.jcbb_node_budget,
        )
        return jcbb_result(
            self.name, frame.scan, frame.pred, frame.dist, outcome, self.augment_gate,
            self.gate, tally.fallbacks,
        )

    def _search(
        self, frame: ScanFrame, in_view: np.ndarray, rng: np.random.Generator, tally: Tally
    ) -> Hypothesis | None:
        obs_order = self._tour(frame.p, rng)
        pred_order = in_view[self._tour(frame.q[in_view], rng)]
        tally.tours += 2
        eo, ao = tour_signal(frame.p, obs_order)
        point_var = float(np.mean(np.trace(frame.p_cov, axis1=1, axis2=2))) / 2.0
        lm_var = float(np.mean(np.trace(frame.lm_cov_world[in_view], axis1=1, axis2=2))) / 2.0
        edge_var = 2.0 * (point_var + lm_var)
        window = min(self.window, frame.m, in_view.size)
        candidates: list[tuple[float, list[tuple[int, int]]]] = []
        for direction in (1, -1):
            order = pred_order if direction == 1 else pred_order[::-1]
            ep, ap = tour_signal(frame.q, order)
            scores = window_scores(eo, ao, ep, ap, window, edge_var)
            flat = np.argsort(-scores, axis=None, kind="stable")[: self.peaks]
            for f in flat.tolist():
                w, s = divmod(int(f), scores.shape[1])
                pairs = []
                for t in range(window):
                    i = int(obs_order[(w + t) % frame.m])
                    j = int(order[(s + t) % order.size])
                    if frame.compatible[i, j]:
                        pairs.append((i, j))
                candidates.append((float(scores[w, s]), sorted(pairs)))
        candidates.sort(key=lambda c: -c[0])
        best: Hypothesis | None = None
        seen: set[tuple[tuple[int, int], ...]] = set()
        by_subset: dict[tuple[tuple[int, int], ...], Hypothesis | None] = {}
        for rank, (_, pairs) in enumerate(candidates[: self.peaks]):
            key = tuple(pairs)
            if key in seen:
                continue
            seen.add(key)
            tally.hypotheses += 1
            hyp = verify(
                frame, pairs, refits=self.refits, heading_sigmas=self.heading_sigmas,
                source=f"peak {rank + 1}", cache=by_subset,
            )
            if hyp is None:
                tally.rejected += 1
                continue
            if hyp.better_than(best):
                best = hyp
        return best
