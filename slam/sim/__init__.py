"""The experiment's simulator (numpy only): Bailey's vehicle, controller and sensor driving a
route of waypoints through a landmark map, with true ids for scoring."""

from slam.sim.maps import distance_to_polyline, generate_map, parse_points_csv
from slam.sim.params import (
    HIGH_NOISE,
    LOW_NOISE,
    NOISE_LEVELS,
    NoiseParams,
    VehicleParams,
    noise_params,
)
from slam.sim.simulate import SimRun, VisibilityStats, simulate_run, visibility_stats

__all__ = [
    "HIGH_NOISE",
    "LOW_NOISE",
    "NOISE_LEVELS",
    "NoiseParams",
    "SimRun",
    "VehicleParams",
    "VisibilityStats",
    "distance_to_polyline",
    "generate_map",
    "noise_params",
    "parse_points_csv",
    "simulate_run",
    "visibility_stats",
]
