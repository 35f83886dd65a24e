"""Evaluation of SLAM runs: NEES with chi-square bounds, association confusion, RMSE, map
error, the runner that produces them, and the paper's experiment
(:mod:`slam.evaluation.experiment`: its world, configuration, seeding, tasks and aggregation).

The names below are loaded from their modules when first read (PEP 562): ``hil replay``
imports :mod:`slam.evaluation.trajectory`, :mod:`~slam.evaluation.scoring` and
:mod:`~slam.evaluation.nis` only, and importing them no longer loads the runner, the
simulator and the summaries with this package."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from slam.evaluation.metrics import (
        NeesFractions,
        map_errors,
        nees_bounds,
        nees_fractions,
        pose_errors,
        pose_nees,
        pose_rmse,
    )
    from slam.evaluation.runner import RunResult, run_method
    from slam.evaluation.scoring import OUTCOMES, AssociationScorer
    from slam.evaluation.summary import MethodSummary, summarize

#: each public name -> the module of this package it comes from
_HOMES = {
    "NeesFractions": "metrics",
    "map_errors": "metrics",
    "nees_bounds": "metrics",
    "nees_fractions": "metrics",
    "pose_errors": "metrics",
    "pose_nees": "metrics",
    "pose_rmse": "metrics",
    "RunResult": "runner",
    "run_method": "runner",
    "OUTCOMES": "scoring",
    "AssociationScorer": "scoring",
    "MethodSummary": "summary",
    "summarize": "summary",
}

__all__ = [
    "OUTCOMES",
    "AssociationScorer",
    "MethodSummary",
    "NeesFractions",
    "RunResult",
    "map_errors",
    "nees_bounds",
    "nees_fractions",
    "pose_errors",
    "pose_nees",
    "pose_rmse",
    "run_method",
    "summarize",
]


def __getattr__(name: str) -> Any:
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{home}"), name)
    globals()[name] = value  # read once: a plain attribute from then on
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
