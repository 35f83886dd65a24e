"""EKF-SLAM with 2-D point landmarks, data associators (known, NN, JCBB, LSDA), a runner for
any stream of odometry and observations, and its scoring.

Depends only on numpy, scipy and filterpy; does no I/O. The public names are importable from
here (``from slam import SlamRunner, EkfSlam, make_associator, score_run``); each is loaded
from its module on first use, so that ``import slam.errors`` stays cheap.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

#: public name -> the module that defines it
_EXPORTS: dict[str, str] = {
    # the filter
    "EkfSlam": "slam.ekf",
    "UpdateInnovation": "slam.ekf",
    # the models and the sensor
    "BicycleModel": "slam.models",
    "UnicycleModel": "slam.models",
    "OdometryIncrementModel": "slam.models",
    "RangeBearingModel": "slam.models",
    "CartesianPointModel": "slam.models",
    "SensorFov": "slam.models",
    "SectorFov": "slam.sensor",
    "MountedObservation": "slam.sensor",
    # the associators
    "Scan": "slam.association",
    "AssociationResult": "slam.association",
    "Fallback": "slam.association.base",
    "apply_association": "slam.association",
    "make_associator": "slam.association",
    "available_associators": "slam.association",
    # the runner
    "SlamRunner": "slam.runner",
    "MotionStep": "slam.runner",
    "ObservationSet": "slam.runner",
    "LandmarkManagement": "slam.runner",
    "Decision": "slam.runner",
    "RunLog": "slam.runner",
    "Window": "slam.runner",
    # the scorer
    "score_run": "slam.evaluation.scoring",
    "RunScore": "slam.evaluation.scoring",
    "AssociationScorer": "slam.evaluation.scoring",
    "Trajectory": "slam.evaluation.trajectory",
    "ate": "slam.evaluation.trajectory",
    # errors
    "SlamError": "slam.errors",
    "ModelError": "slam.errors",
    "CovarianceError": "slam.errors",
    "StreamError": "slam.errors",
    "StreamOrderError": "slam.errors",
}

if TYPE_CHECKING:
    from slam.association import (
        AssociationResult,
        Scan,
        apply_association,
        available_associators,
        make_associator,
    )
    from slam.association.base import Fallback
    from slam.ekf import EkfSlam, UpdateInnovation
    from slam.errors import CovarianceError, ModelError, SlamError, StreamError, StreamOrderError
    from slam.evaluation.scoring import AssociationScorer, RunScore, score_run
    from slam.evaluation.trajectory import Trajectory, ate
    from slam.models import (
        BicycleModel,
        CartesianPointModel,
        OdometryIncrementModel,
        RangeBearingModel,
        SensorFov,
        UnicycleModel,
    )
    from slam.runner import (
        Decision,
        LandmarkManagement,
        MotionStep,
        ObservationSet,
        RunLog,
        SlamRunner,
        Window,
    )
    from slam.sensor import MountedObservation, SectorFov

__all__ = [
    "AssociationResult",
    "AssociationScorer",
    "BicycleModel",
    "CartesianPointModel",
    "CovarianceError",
    "Decision",
    "EkfSlam",
    "Fallback",
    "LandmarkManagement",
    "ModelError",
    "MotionStep",
    "MountedObservation",
    "ObservationSet",
    "OdometryIncrementModel",
    "RangeBearingModel",
    "RunLog",
    "RunScore",
    "Scan",
    "SectorFov",
    "SensorFov",
    "SlamError",
    "SlamRunner",
    "StreamError",
    "StreamOrderError",
    "Trajectory",
    "UnicycleModel",
    "UpdateInnovation",
    "Window",
    "apply_association",
    "ate",
    "available_associators",
    "make_associator",
    "score_run",
]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'slam' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
