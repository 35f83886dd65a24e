"""Landmark management on the paper's experiment: duplicates at the end per method, with and
without management (docs/results.md, "Landmark management").

Each (noise, run) truth is the experiment's own (``slam.evaluation.experiment.simulate_task``,
seed 0, the default map), run by every method twice: without management (the experiment as it
is) and with ``LandmarkManagement()`` (the defaults). Printed per noise and method: duplicates
at the end per run (mean, min-max), the association counts summed over the runs (FP, false
new, discarded), what management did (tentative landmarks expired, landmarks removed by the
quality counter, merges and wrong merges), the fraction of scans whose N-run mean NEES is
inside the bounds and the position RMSE. BLAS runs on one thread (as ``hil eval paper``).

    .venv/bin/python benchmarks/bench_landmark_management.py [--seeds 10] [--noise low,high]
        [--methods known,nn,jcbb,lsda] [--route-waypoints N]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from threadpoolctl import threadpool_limits

from slam.evaluation.experiment import WorldConfig, build_world, simulate_task
from slam.evaluation.metrics import nees_bounds, nees_fractions
from slam.evaluation.runner import RunResult, run_method
from slam.runner import LandmarkManagement


def cell(runs: list[RunResult]) -> dict[str, float | str]:
    dups = [r.duplicates for r in runs]
    tot = {k: sum(r.totals()[k] for r in runs) for k in ("fp", "false_new", "discarded")}
    cnt = {k: sum(r.counts.get(k, 0) for r in runs)
           for k in ("expired", "removed_misses", "merged", "wrong_merges")}
    lo, hi = nees_bounds(len(runs))
    inside = nees_fractions(np.nanmean([r.nees for r in runs], axis=0), lo, hi).inside
    rmse = np.mean([np.sqrt(np.nanmean(np.sum((r.true_poses - r.est_poses)[:, :2] ** 2, axis=1)))
                    for r in runs])
    return {"dups": f"{np.mean(dups):.1f} ({min(dups)}-{max(dups)})", **tot, **cnt,
            "inside": inside, "rmse": float(rmse)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10,
                        help="runs per noise level, i.e. noise seeds 0..N-1: every figure is "
                        "over these N seeds (default 10)")
    parser.add_argument("--noise", default="low,high")
    parser.add_argument("--methods", default="known,nn,jcbb,lsda")
    parser.add_argument("--route-waypoints", type=int, default=None,
                        help="drive only the first N waypoints (a quick look)")
    args = parser.parse_args()
    if args.seeds < 1:
        parser.error("--seeds must be >= 1")
    world = build_world(WorldConfig(route_waypoints=args.route_waypoints))
    methods = [m for m in args.methods.split(",") if m]
    print(f"{world.description}; {args.seeds} runs (seeds) per noise level; management: "
          f"{LandmarkManagement()}\n")
    print("| noise | method | management | duplicates at end per run (min-max) | FP | false new "
          "| discarded | expired | removed (misses) | merged (wrong) | NEES inside | position "
          "RMSE (m) | CPU (s) |")
    print("|---" * 13 + "|")
    with threadpool_limits(limits=1, user_api="blas"):
        for noise in [n for n in args.noise.split(",") if n]:
            sims = [simulate_task(world, noise, r, 0) for r in range(args.seeds)]
            for method in methods:
                for label, mgmt in (("off", None), ("on", LandmarkManagement())):
                    cpu0 = time.process_time()
                    runs = [run_method(sim, method, seed=seed, run_index=r, management=mgmt)
                            for r, (sim, seed) in enumerate(sims)]
                    failed = [r.failure for r in runs if r.failure]
                    c = cell(runs)
                    print(f"| {noise} | {method} | {label} | {c['dups']} | {c['fp']} | "
                          f"{c['false_new']} | {c['discarded']} | {c['expired']} | "
                          f"{c['removed_misses']} | {c['merged']} ({c['wrong_merges']}) | "
                          f"{c['inside']:.3f} | {c['rmse']:.3f} | "
                          f"{time.process_time() - cpu0:.0f} |"
                          + (f" failed: {failed}" if failed else ""), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
