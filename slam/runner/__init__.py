"""One entry point for any stream of odometry and observations (docs/slam.md, "The runner").

``SlamRunner(motion, observation, associator, ...)`` consumes :class:`MotionStep` and
:class:`ObservationSet` in time order (``run(steps)``, ``step(s)``, or ``predict(...)`` /
``observe(...)`` with per-call overrides) and records a :class:`Decision` per observation set;
:class:`LandmarkManagement` keeps new landmarks tentative, removes the ones repeatedly not
seen and merges duplicates; :class:`Window` decides windows of poses together (stochastic
cloning or odometry compensation).
"""

from slam.runner.management import LandmarkBook, LandmarkManagement, ManagementSettingsError
from slam.runner.runner import (
    AssociatorCrash,
    Decision,
    DecisionCallback,
    PendingSet,
    PlannedUpdate,
    RunLog,
    RunnerHooks,
    SlamRunner,
)
from slam.runner.steps import MotionStep, ObservationSet, Step
from slam.runner.window import Window, WindowSettingsError

__all__ = [
    "AssociatorCrash",
    "Decision",
    "DecisionCallback",
    "LandmarkBook",
    "LandmarkManagement",
    "ManagementSettingsError",
    "MotionStep",
    "ObservationSet",
    "PendingSet",
    "PlannedUpdate",
    "RunLog",
    "RunnerHooks",
    "SlamRunner",
    "Step",
    "Window",
    "WindowSettingsError",
]
