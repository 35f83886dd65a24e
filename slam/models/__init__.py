"""Motion and observation models of the EKF-SLAM filter."""

from slam.models.motion import (
    BicycleModel,
    FejMotionModel,
    MotionModel,
    OdometryIncrementModel,
    UnicycleModel,
)
from slam.models.observation import (
    CartesianPointModel,
    FejObservationModel,
    ObservationModel,
    RangeBearingModel,
    SensorFov,
)

__all__ = [
    "BicycleModel",
    "CartesianPointModel",
    "FejMotionModel",
    "FejObservationModel",
    "MotionModel",
    "ObservationModel",
    "OdometryIncrementModel",
    "RangeBearingModel",
    "SensorFov",
    "UnicycleModel",
]
