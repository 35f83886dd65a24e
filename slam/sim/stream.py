"""The simulator as a producer of the runner's stream (:mod:`slam.runner`): a motion step per
control, an observation set per scan, with the true ids and the true pose for scoring."""

from __future__ import annotations

from collections.abc import Iterator

from slam.runner.steps import MotionStep, ObservationSet, Step
from slam.sim.simulate import SimRun


def control_stamp_ns(step: int, control_dt_s: float) -> int:
    """The time in ns at the end of control step ``step`` (1-based), as the scans are stamped."""
    return int(round(step * control_dt_s * 1e9))


def sim_steps(sim: SimRun) -> Iterator[Step]:
    """Every control of ``sim`` as a :class:`MotionStep` (its covariance is the runner's
    default, the noise level's Q; ``dt_s`` the control period) and, after control step
    ``scan_steps[k]``, scan k as an :class:`ObservationSet` with its true ids and true pose."""
    dt = sim.vehicle.control_dt_s
    done = 0
    for k, scan in enumerate(sim.scans):
        end = int(sim.scan_steps[k])
        for t in range(done, end):
            yield MotionStep(control_stamp_ns(t + 1, dt), sim.controls[t], dt_s=dt)
        done = end
        yield ObservationSet(
            scan.stamp_ns, scan.z, scan.noise_cov, true_ids=scan.true_ids,
            true_pose=sim.route.poses[end],
            sensor_pose=None if sim.sensor_poses is None else sim.sensor_poses[k],
        )
    for t in range(done, sim.controls.shape[0]):
        yield MotionStep(control_stamp_ns(t + 1, dt), sim.controls[t], dt_s=dt)
