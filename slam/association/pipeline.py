"""The scan pipeline ``lsda`` and ``lsda-literal`` share (docs/slam_association.md sections 4
and 5): the frame, the tour, the JCBB fallback, the weak-hypothesis rule and the result with
the new-landmark rule (step 8). The hypothesis step is the subclass's.

The tours' generator is ``default_rng([seed, scan counter])``: deterministic per run.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal, Unpack

import numpy as np

from slam.association.anneal import anneal_tour
from slam.association.base import AssociationResult, Fallback, Scan, ScanDiagnostics
from slam.association.jcbb import jcbb_result, jcbb_search
from slam.association.lsda_frame import ScanCache, ScanFrame, build_frame
from slam.association.prediction import classify_unpaired
from slam.association.settings import GatedAssociator, JointGateOptions
from slam.association.tsp import HELD_KARP_MAX_POINTS, held_karp_tour, local_tour
from slam.association.verification import Hypothesis, conditioned_costs, is_weak
from slam.ekf import EkfSlam
from slam.errors import SlamError
from slam.geometry import wrap_angle

TourMethod = Literal["anneal", "held-karp", "local"]


@dataclass
class Tally:
    """Per-scan counters that end up in the diagnostics."""

    hypotheses: int = 0
    rejected: int = 0
    tours: int = 0
    fallbacks: list[Fallback] = field(default_factory=list)


def hypothesis_result(
    method: str, frame: ScanFrame, best: Hypothesis, tally: Tally, cache: ScanCache | None = None
) -> AssociationResult:
    """Step 8 and the result: unpaired observations are new when farther than the augment
    gate from every predicted landmark in the corrected frame, otherwise discarded."""
    pairs = sorted((i, int(frame.pred.slots[j])) for i, j in best.pairs)
    # every predicted landmark, in the filter conditioned on the chosen hypothesis
    cost = conditioned_costs(frame, best.pairs, best.pose_star, cache=cache)
    new, discarded = classify_unpaired(cost, [i for i, _ in best.pairs], frame.augment_gate)
    correction = best.pose_star - frame.ekf.pose
    correction[2] = wrap_angle(float(correction[2]))
    diag = ScanDiagnostics(
        method=method,
        n_observations=frame.m,
        n_predicted=frame.n,
        n_candidates=int(np.count_nonzero(frame.compatible)),
        joint_nis=best.joint_nis,
        fallbacks=list(tally.fallbacks),
        extra={
            "hypotheses": tally.hypotheses,
            "rejected": tally.rejected,
            "tours": tally.tours,
            "pose_correction": correction.tolist(),
            "chosen": best.source,
            "dropped_by_joint_test": best.dropped,
        },
    )
    return AssociationResult(pairs=pairs, new=new, discarded=discarded, diagnostics=diag)


def prior_frame_result(
    method: str, frame: ScanFrame, tally: Tally
) -> AssociationResult:
    """No pairing at all (nothing individually compatible, or only a weak hypothesis): the
    shared rule at the estimate."""
    new, discarded = classify_unpaired(frame.dist, [], frame.augment_gate)
    diag = ScanDiagnostics(
        method=method, n_observations=frame.m, n_predicted=frame.n,
        n_candidates=int(np.count_nonzero(frame.compatible)),
        fallbacks=list(tally.fallbacks),
        extra={"hypotheses": tally.hypotheses, "rejected": tally.rejected, "tours": tally.tours},
    )
    return AssociationResult(pairs=[], new=new, discarded=discarded, diagnostics=diag)


class ScanRng:
    """The scan's generator, ``default_rng([seed, scan counter])``, made when first asked
    for (:meth:`get`): only an annealed tour draws from it, and making one costs more than
    a small scan's whole association."""

    __slots__ = ("_key", "_rng")

    def __init__(self, seed: int, counter: int) -> None:
        self._key = [seed, counter]
        self._rng: np.random.Generator | None = None

    def get(self) -> np.random.Generator:
        if self._rng is None:
            self._rng = np.random.default_rng(self._key)
        return self._rng


class PipelineOptions(JointGateOptions, total=False):
    """The keyword options of :class:`VerifiedPipeline` (``lsda`` and ``lsda-literal``)."""

    refits: int
    heading_sigmas: float
    tour: TourMethod
    anneal_options: dict[str, Any] | None
    min_pairs: int


class VerifiedPipeline(GatedAssociator):
    """The scan pipeline ``lsda`` and ``lsda-literal`` share: the frame (step 0-1), tours,
    the JCBB fallback, the weak-hypothesis rule and the result (step 8). A subclass supplies
    only its hypothesis step, :meth:`_search` (correlation, seeds and their verification), and
    :meth:`_too_few` (when the scan goes to JCBB instead)."""

    #: what :meth:`_search` verifies, for the fallback note when nothing survives
    hypothesis_kind: ClassVar[str] = "hypothesis"
    #: whether the JCBB fallback's diagnostics carry the hypothesis tallies
    jcbb_tallies: ClassVar[bool] = True

    def __init__(
        self,
        *,
        refits: int = 3,
        heading_sigmas: float = 4.0,
        tour: TourMethod = "local",
        anneal_options: dict[str, Any] | None = None,
        min_pairs: int = 3,
        **options: Unpack[JointGateOptions],
    ) -> None:
        if tour not in ("anneal", "held-karp", "local"):
            raise SlamError(f"tour must be 'anneal', 'held-karp' or 'local', got {tour!r}")
        super().__init__(**options)
        self.refits = refits
        self.heading_sigmas = heading_sigmas
        self.tour = tour
        self.anneal_options = dict(anneal_options or {})
        self.min_pairs = int(min_pairs)
        self._scan_counter = 0

    # ---- the hooks ---------------------------------------------------------------------
    def _too_few(self, frame: ScanFrame) -> Fallback | None:
        """Why the scan is too small for the hypothesis step (then JCBB), or None."""
        raise NotImplementedError

    def _search(
        self, frame: ScanFrame, cache: ScanCache, rng: ScanRng, tally: Tally
    ) -> Hypothesis | None:
        """The best verified hypothesis, or None (``cache``: this scan's memo, ``rng``: its
        generator, for :meth:`_tour`)."""
        raise NotImplementedError

    # ---- tours -------------------------------------------------------------------------
    def _tour(self, points: np.ndarray, rng: ScanRng) -> np.ndarray:
        if self.tour == "held-karp" and points.shape[0] <= HELD_KARP_MAX_POINTS:
            return held_karp_tour(points)
        if self.tour == "local":
            return local_tour(points)
        return anneal_tour(points, rng.get(), **self.anneal_options)

    # ---- the scan ----------------------------------------------------------------------
    def associate(self, ekf: EkfSlam, scan: Scan) -> AssociationResult:
        cfg = self.settings
        rng = ScanRng(cfg.seed, self._scan_counter)
        self._scan_counter += 1
        frame = build_frame(
            ekf, scan, cfg.fov, cfg.widen_sigma, cfg.gate, cfg.augment_gate, cfg.joint_p
        )
        tally = Tally()
        cache = ScanCache()
        if not frame.compatible.any():
            return prior_frame_result(self.name, frame, tally)
        too_few = self._too_few(frame)
        if too_few is not None:
            tally.fallbacks.append(too_few)
            return self._jcbb(frame, tally)
        best = self._search(frame, cache, rng, tally)
        if best is None:
            tally.fallbacks.append(
                Fallback(self.name, "no_verified_hypothesis",
                         {"hypotheses": tally.hypotheses, "rejected": tally.rejected})
            )
            return self._jcbb(frame, tally)
        if is_weak(frame, best, self.min_pairs):
            tally.fallbacks.append(
                Fallback(self.name, "weak_hypothesis",
                         {"pairings": len(best.pairs), "minimum": self.min_pairs})
            )
            return prior_frame_result(self.name, frame, tally)
        return hypothesis_result(self.name, frame, best, tally, cache)

    def _jcbb(self, frame: ScanFrame, tally: Tally) -> AssociationResult:
        cfg = self.settings
        outcome = jcbb_search(
            frame.ekf, frame.scan, frame.pred, frame.dist, gate=cfg.gate,
            joint_p=cfg.joint_p, node_budget=cfg.node_budget,
        )
        result = jcbb_result(
            self.name, frame.scan, frame.pred, frame.dist, outcome, cfg.augment_gate,
            cfg.gate, tally.fallbacks,
        )
        if self.jcbb_tallies:
            result.diagnostics.extra.update(
                hypotheses=tally.hypotheses, rejected=tally.rejected, tours=tally.tours
            )
        return result
