"""``hil simulate``: one simulated EKF-SLAM run written to an MCAP that Foxglove opens.

The run is the paper experiment's (the same world, noise levels and seeding as
``hil eval paper``); the MCAP holds the estimate, the truth, the map with covariance ellipses,
the observations and every association decision, and a Foxglove layout is written beside it.
Both files follow :mod:`hil.outputs`: refused if they exist (unless ``--force``), written under
temporary names and renamed when the run is done.
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from hil.argtypes import non_negative_int, positive_int
from hil.config import ConfigFileError
from hil.eval_paper import world_config
from hil.outputs import StagedFiles, add_force_argument, check_output
from hil.slam_mcap import SlamRunWriter
from logs import Recorder
from slam.association.base import AssociationResult, Scan
from slam.association.prediction import CHI2_2_GATE
from slam.ekf import DEFAULT_JACOBIANS, JACOBIAN_POLICIES, EkfSlam, JacobianPolicy
from slam.evaluation import RunResult, run_method
from slam.evaluation.experiment import ExperimentConfig, build_world, simulate_task

LAYOUT = Path(__file__).resolve().parents[1] / "layouts" / "slam_demo.foxglove-layout.json"
#: the MCAP's clock starts here (the simulator's t = 0), 2026-01-01T00:00:00Z
EPOCH_NS = 1_767_225_600_000_000_000


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("simulate", help="one simulated SLAM run to MCAP (+ Foxglove layout)")
    p.add_argument("--method", default="lsda", help="associator (known, nn, jcbb, lsda, ...)")
    p.add_argument("--noise", default="low", choices=["low", "high"])
    p.add_argument("--run", type=non_negative_int, default=0,
                   help="run index >= 0 (selects the noise draw)")
    p.add_argument("--seed", type=non_negative_int, default=0, help="experiment seed >= 0")
    p.add_argument("--map", default=None, help="landmark CSV (default: the generated map)")
    p.add_argument("--waypoints", type=positive_int, default=None, metavar="N",
                   help="use only the first N >= 1 waypoints")
    p.add_argument("--filter", default=DEFAULT_JACOBIANS, choices=list(JACOBIAN_POLICIES),
                   help=f"Jacobian policy of the filter (default {DEFAULT_JACOBIANS})")
    p.add_argument("-o", "--out", required=True,
                   help="output .mcap file (the Foxglove layout is written beside it)")
    add_force_argument(p)
    p.set_defaults(func=run)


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


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.suffix.lower() != ".mcap":
        raise ConfigFileError(f"{out}: output must be a .mcap file")
    map_file = Path(args.map) if args.map else None
    inputs = [map_file] if map_file is not None else []
    layout = out.with_name(LAYOUT.name)
    for path in (out, layout):
        check_output(path, force=args.force, inputs=inputs)
    with StagedFiles(force=args.force, inputs=inputs) as staged:
        tmp_out, tmp_layout = staged.add(out), staged.add(layout)
        res = simulate_to_mcap(tmp_out, method=args.method, noise=args.noise,
                               run_index=args.run, seed=args.seed, map_file=map_file,
                               route_waypoints=args.waypoints, layout_path=tmp_layout,
                               jacobians=args.filter)
    totals: dict[str, Any] = res.totals()
    nees = res.nees[: res.scans_done]
    print(f"hil simulate: {args.method}/{args.noise} run {args.run} ({args.filter} filter): "
          f"{res.scans_done} scans, "
          f"mean pose NEES {float(np.nanmean(nees)):.2f}, associations {totals}, "
          f"{res.duplicates} duplicate landmarks" + (f", FAILED: {res.failure}" if res.failure
                                                     else ""))
    times_ms = 1e3 * res.assoc_time_s[: res.scans_done]
    if times_ms.size:  # measured, so reported here and kept out of the file
        print(f"hil simulate: association time per scan (measured, not in the file): median "
              f"{float(np.median(times_ms)):.3f} ms, max {float(times_ms.max()):.3f} ms")
    print(f"hil simulate: wrote {out} and {layout} (Foxglove: open the file, then import the "
          "layout)")
    return 0
