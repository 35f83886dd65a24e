"""Motion and observation models of the EKF-SLAM filter."""

from slam.models.motion import BicycleModel, MotionModel, OdometryIncrementModel, UnicycleModel
from slam.models.observation import (
    CartesianPointModel,
    ObservationModel,
    RangeBearingModel,
    SensorFov,
)

__all__ = [
    "BicycleModel",
    "CartesianPointModel",
    "MotionModel",
    "ObservationModel",
    "OdometryIncrementModel",
    "RangeBearingModel",
    "SensorFov",
    "UnicycleModel",
]
