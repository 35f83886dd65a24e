"""EKF-SLAM update and prediction time against map size.

One update = a batch of 15 range-bearing observations (what a scan of the default experiment
map gives: 8 to 17 visible, mean 12.7). Compared in the same run with a dense textbook
baseline: a full (2k x n) H, K = P H' S^-1 and the Joseph form with dense n x n products.
BLAS runs on one thread (threadpoolctl), as in the experiment's workers.

The second table is the cost of one scan of the experiment under each Jacobian policy
(``standard`` and ``fej``, slam/ekf.py): 8 control steps, the associators' prediction of the 20
landmarks nearest the robot, the batch update of 15 of them; and the ratio fej / standard (the
target: at most 1.10). ``--runs R`` adds a whole ``known`` run of the paper's experiment per
policy (process CPU time, best of R).

    .venv/bin/python benchmarks/bench_ekf.py [--sizes 50,100,200,500,1000] [--repeat 30]
                                             [--runs 3]

Each time is the best of N calls (N = --repeat, printed; the predict step 10 N), after one
warm-up call; the cost of copying the filter is measured the same way and subtracted.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from _bench import best_time
from threadpoolctl import threadpool_limits

from slam.ekf import EkfSlam
from slam.models import BicycleModel, RangeBearingModel

N_OBS = 15
R = np.diag([0.1**2, np.deg2rad(1.0) ** 2])


def make_filter(
    n_lm: int, form: str, rng: np.random.Generator, jacobians: str = "standard"
) -> EkfSlam:
    ekf = EkfSlam(
        np.zeros(3),
        np.diag([0.01, 0.01, 1e-3]),
        BicycleModel(4.0),
        RangeBearingModel(),
        update_form=form,  # type: ignore[arg-type]
        jacobians=jacobians,  # type: ignore[arg-type]
    )
    angles = rng.uniform(-np.pi / 2, np.pi / 2, n_lm)
    ranges = rng.uniform(3.0, 30.0, n_lm)
    z = np.column_stack((ranges, angles))
    ekf.augment(z, R)
    for _ in range(20):  # correlate the map a little
        ekf.predict(np.array([3.0, 0.05]), np.diag([0.09, 0.0027]), 0.025)
    return ekf


def dense_update(x: np.ndarray, p: np.ndarray, z: np.ndarray, slots: list[int]) -> None:
    """The naive baseline: dense H over the whole state, explicit inverse, dense Joseph."""
    model = RangeBearingModel()
    n = x.size
    k = len(slots)
    h = np.zeros((2 * k, n))
    zhat = np.zeros((k, 2))
    for i, s in enumerate(slots):
        zhat[i], hp, hl = model.predict(x[:3], x[3 + 2 * s : 5 + 2 * s])
        h[2 * i : 2 * i + 2, :3] = hp
        h[2 * i : 2 * i + 2, 3 + 2 * s : 5 + 2 * s] = hl
    rr = np.kron(np.eye(k), R)
    s_mat = h @ p @ h.T + rr
    gain = p @ h.T @ np.linalg.inv(s_mat)
    x += gain @ model.residual(z, zhat).reshape(-1)
    ikh = np.eye(n) - gain @ h
    p[:] = ikh @ p @ ikh.T + gain @ rr @ gain.T


def time_it(fn, repeat: int) -> float:
    """Best wall time of ``repeat`` calls, after one warm-up call."""
    fn()
    return best_time(fn, repeat)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="50,100,200,500,1000")
    ap.add_argument("--repeat", type=int, default=30, help="calls per figure, best kept (>= 2)")
    ap.add_argument("--runs", type=int, default=0,
                    help="also time R >= 2 whole known runs per policy (default 0: not)")
    args = ap.parse_args()
    if args.runs == 1 or args.runs < 0:
        ap.error("--runs must be 0 or >= 2")
    if args.repeat < 2:
        ap.error("--repeat must be >= 2")
    sizes = [int(s) for s in args.sizes.split(",")]
    rng = np.random.default_rng(0)
    print(
        f"EKF update, batch of {N_OBS} range-bearing observations; best of {args.repeat}; "
        "1 BLAS thread"
    )
    print(
        f"{'landmarks':>9} {'state':>6} {'cholesky ms':>12} {'joseph ms':>10} "
        f"{'dense ms':>9} {'dense/chol':>10} {'dense/joseph':>12} {'predict us':>11}"
    )
    with threadpool_limits(limits=1, user_api="blas"):
        for n_lm in sizes:
            row = {}
            for form in ("cholesky", "joseph"):
                base = make_filter(n_lm, form, rng)
                slots = sorted(rng.choice(n_lm, N_OBS, replace=False).tolist())
                zs = base.observation.predict_batch(base.pose, base.landmarks[slots])[0]
                zs = zs + rng.normal(scale=[0.1, 0.017], size=zs.shape)

                def upd(base=base, slots=slots, zs=zs) -> None:
                    e = base.copy()
                    e.update(zs, R, slots)

                copy_cost = time_it(lambda base=base: base.copy(), args.repeat)
                row[form] = time_it(upd, args.repeat) - copy_cost
            x0, p0 = base.x.copy(), base.P.copy()

            def dense(x0=x0, p0=p0, slots=slots, zs=zs) -> None:
                dense_update(x0.copy(), p0.copy(), zs, slots)

            copy_cost = time_it(lambda x0=x0, p0=p0: (x0.copy(), p0.copy()), args.repeat)
            t_dense = time_it(dense, args.repeat) - copy_cost
            e = base.copy()
            u, q = np.array([3.0, 0.05]), np.diag([0.09, 0.0027])
            t_pred = time_it(lambda e=e, u=u, q=q: e.predict(u, q, 0.025), args.repeat * 10)
            print(
                f"{n_lm:9d} {base.x.size:6d} {row['cholesky'] * 1e3:12.3f} "
                f"{row['joseph'] * 1e3:10.3f} {t_dense * 1e3:9.3f} "
                f"{t_dense / row['cholesky']:10.1f} {t_dense / row['joseph']:12.1f} "
                f"{t_pred * 1e6:11.1f}"
            )
        scan_costs(sizes, args.repeat, rng)
        if args.runs:
            run_costs(args.runs)


def scan_costs(sizes: list[int], repeat: int, rng: np.random.Generator) -> None:
    """One scan under each policy: 8 predicts, the prediction of 20 landmarks, an update of
    15. The filters are made the same way (the same draws) for both policies, and the two are
    timed alternately (best of ``repeat`` each), so that the load of a shared machine falls on
    both alike."""
    print(f"\nOne scan (8 predicts + prediction of 20 + update of {N_OBS}); best of {repeat}, "
          "the policies alternating")
    print(f"{'landmarks':>9} {'standard ms':>12} {'fej ms':>8} {'fej/standard':>13}")
    u, q = np.array([3.0, 0.05]), np.diag([0.09, 0.0027])
    for n_lm in sizes:
        seed = int(rng.integers(2**31))
        scans = {}
        for policy in ("standard", "fej"):
            r = np.random.default_rng(seed)
            base = make_filter(n_lm, "cholesky", r, policy)
            near = np.argsort(np.hypot(*(base.landmarks - base.pose[:2]).T))[:20]
            slots = sorted(near[:N_OBS].tolist())
            zs = base.observation.predict_batch(base.pose, base.landmarks[slots])[0]
            zs = zs + r.normal(scale=[0.1, 0.017], size=zs.shape)

            def scan(base=base, near=near, slots=slots, zs=zs) -> None:
                e = base.copy()
                for _ in range(8):
                    e.predict(u, q, 0.025)
                e.predict_measurements(near)
                e.update(zs, R, slots)

            scans[policy] = (scan, lambda base=base: base.copy())
        best_scan = {p: float("inf") for p in scans}
        best_copy = dict(best_scan)
        for _ in range(repeat):
            for policy, (scan, copy) in scans.items():
                best_scan[policy] = min(best_scan[policy], best_time(scan, 1))
                best_copy[policy] = min(best_copy[policy], best_time(copy, 1))
        best = {p: best_scan[p] - best_copy[p] for p in scans}
        print(f"{n_lm:9d} {best['standard'] * 1e3:12.3f} {best['fej'] * 1e3:8.3f} "
              f"{best['fej'] / best['standard']:13.3f}")


def run_costs(runs: int) -> None:
    """Process CPU time of a whole ``known`` run of the paper's experiment (1097 scans, 408
    landmarks) per policy, best of ``runs``, the policies alternating."""
    from slam.evaluation import experiment as ex

    world = ex.build_world()
    sim, seed = ex.simulate_task(world, "low", 0, 0)
    best = {"standard": float("inf"), "fej": float("inf")}
    for _ in range(runs):
        for policy in best:
            c0 = time.process_time()
            ex.run_method(sim, "known", seed=seed, jacobians=policy)  # type: ignore[arg-type]
            best[policy] = min(best[policy], time.process_time() - c0)
    print(f"\nA whole known run (1097 scans), process CPU, best of {runs}: standard "
          f"{best['standard']:.3f} s, fej {best['fej']:.3f} s, fej/standard "
          f"{best['fej'] / best['standard']:.3f}")


if __name__ == "__main__":
    main()
