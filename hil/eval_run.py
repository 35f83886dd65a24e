"""``hil eval run``: one simulated EKF-SLAM run written to an MCAP that Foxglove opens (the
point-sensor run of the paper's experiment; ``hil simulate`` is the field simulator).

The run is the paper experiment's (the same world, noise levels and seeding as
``hil eval paper``); the MCAP holds the estimate, the truth, the map with covariance ellipses,
the observations and every association decision, and a Foxglove layout is written beside it.
Both files follow :mod:`hil.outputs`: refused if they exist (unless ``--force``), written under
temporary names and renamed when the run is done.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from hil.eval_paper import world_config
from hil.slam_mcap import SlamRunWriter
from logs import Recorder
from slam.association.base import AssociationResult, Scan
from slam.association.prediction import CHI2_2_GATE
from slam.ekf import DEFAULT_JACOBIANS, EkfSlam, JacobianPolicy
from slam.evaluation import RunResult, run_method
from slam.evaluation.experiment import ExperimentConfig, build_world, simulate_task

LAYOUT = Path(__file__).resolve().parent / "layouts" / "slam_demo.foxglove-layout.json"
#: the MCAP's clock starts here (the simulator's t = 0), 2026-01-01T00:00:00Z
EPOCH_NS = 1_767_225_600_000_000_000


def simulate_to_mcap(
    out: Path,
    *,
    method: str = "lsda",
    noise: str = "low",
    run_index: int = 0,
    seed: int = 0,
    map_file: Path | None = None,
    route_waypoints: int | None = None,
    layout_path: Path | None = None,
    jacobians: JacobianPolicy = DEFAULT_JACOBIANS,
) -> RunResult:
    """Run one seeded SLAM run and write it to ``out`` (and the layout to ``layout_path``,
    default beside ``out``). Replaces existing files: the command applies :mod:`hil.outputs`."""
    ExperimentConfig(runs=1, noises=(noise,), methods=(method,), seed=seed).check()
    world = build_world(world_config(map_file, route_waypoints=route_waypoints))
    sim, assoc_seed = simulate_task(world, noise, run_index, seed)
    dt_ns = round(world.vehicle.control_dt_s * 1e9)
    # offline: chunks by size and log time, no timer, so the same seed gives the same bytes
    with Recorder(out, overwrite=True, mode="offline",
                  metadata={"method": method, "noise": noise, "filter": jacobians,
                            "world": world.description}) as rec:
        writer = SlamRunWriter(rec, method, nis_gate=None if method == "known" else CHI2_2_GATE,
                               jacobians=jacobians)
        writer.write_truth_map(EPOCH_NS, world.landmarks)

        def on_scan(k: int, ekf: EkfSlam, scan: Scan, result: AssociationResult) -> None:
            t_ns = EPOCH_NS + int(sim.scan_steps[k]) * dt_ns
            n = ekf.n_landmarks
            writer.write_scan(
                t_ns,
                est_pose=ekf.pose, pose_cov=ekf.pose_cov,
                landmarks_xy=ekf.landmarks,
                landmark_covs=np.array([ekf.landmark_cov(j) for j in range(n)]).reshape(-1, 2, 2),
                true_pose=sim.true_pose_at_scan(k), z=scan.z, noise_cov=scan.noise_cov,
                true_ids=scan.true_ids, pairs=result.pairs, new=result.new,
                discarded=result.discarded,
                joint_nis=result.diagnostics.joint_nis, fallbacks=result.diagnostics.fallbacks,
            )
            writer.write_nis(t_ns, ekf.last_update if result.pairs else None,
                             [j for _, j in result.pairs])

        result = run_method(sim, method, seed=assoc_seed, run_index=run_index, on_scan=on_scan,
                            jacobians=jacobians)
    shutil.copyfile(LAYOUT, layout_path if layout_path is not None else out.with_name(LAYOUT.name))
    return result
