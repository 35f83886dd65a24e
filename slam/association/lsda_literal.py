"""``lsda-literal``: the paper read literally (docs/slam_association.md section 5), an ablation.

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

from typing import Unpack

import numpy as np

from slam.association.base import Fallback
from slam.association.lsda_frame import ScanCache, ScanFrame
from slam.association.pipeline import PipelineOptions, ScanRng, Tally, VerifiedPipeline
from slam.association.verification import Hypothesis, verify
from slam.errors import SlamError
from slam.geometry import wrap_angle
from slam.sensor import sensor_points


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


class LsdaLiteralAssociator(VerifiedPipeline):
    """Tour-against-tour windowed correlation, verified like ``lsda`` (module docstring):
    ``lsda``'s pipeline with this hypothesis step; options ``window``, ``peaks`` and the shared
    :class:`~slam.association.pipeline.PipelineOptions`."""

    name = "lsda-literal"
    hypothesis_kind = "peak"
    jcbb_tallies = False

    def __init__(
        self, *, window: int = 5, peaks: int = 5, **options: Unpack[PipelineOptions]
    ) -> None:
        super().__init__(**options)
        if window < 2 or peaks < 1:
            raise SlamError("window must be >= 2 and peaks >= 1")
        self.window = window
        self.peaks = peaks

    def _in_view(self, frame: ScanFrame) -> np.ndarray:
        """The prediction columns inside the (not widened) field of view (all without one)."""
        fov = self.settings.fov
        if fov is None:
            return np.arange(frame.n)
        return np.flatnonzero(fov.contains(sensor_points(frame.ekf.observation, frame.q)))

    def _too_few(self, frame: ScanFrame) -> Fallback | None:
        n_view = self._in_view(frame).size
        if frame.m < 3 or n_view < 3:
            return Fallback(
                self.name, "too_few_points",
                {"observations": frame.m, "predicted_in_view": n_view, "minimum": 3},
            )
        return None

    def _search(
        self, frame: ScanFrame, cache: ScanCache, rng: ScanRng, tally: Tally
    ) -> Hypothesis | None:
        in_view = self._in_view(frame)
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
        for rank, (_, pairs) in enumerate(candidates[: self.peaks]):
            key = tuple(pairs)
            if key in seen:
                continue
            seen.add(key)
            tally.hypotheses += 1
            hyp = verify(
                frame, pairs, cache, refits=self.refits, heading_sigmas=self.heading_sigmas,
                source=f"peak {rank + 1}",
            )
            if hyp is None:
                tally.rejected += 1
                continue
            if hyp.better_than(best):
                best = hyp
        return best
