"""The update of a window of poses: stochastic cloning against odometry compensation.

A filter with N landmarks, a window of 5 sets (one motion step between two sets, 2
observations each, every observation paired with a mapped landmark): the time of one
decision's update, by cloning (the state with the 5 clones appended, every observation's
Jacobian with respect to its clone, the clones dropped: slam.runner.window.clone_update) and
by odometry compensation (the observations moved into the current frame with inflated
covariances, one ordinary batch update), and their ratio. One BLAS thread; best of --repeat.

    .venv/bin/python benchmarks/bench_window.py --repeat 5
"""

from __future__ import annotations

import math
import time

import numpy as np
from _bench import parser
from threadpoolctl import threadpool_limits

from slam.ekf import EkfSlam
from slam.models import OdometryIncrementModel, RangeBearingModel
from slam.runner.window import WindowState, clone_update, compensate

RB = RangeBearingModel()
R = np.diag([0.1**2, math.radians(1.0) ** 2])
Q = np.diag([0.05**2, 0.02**2, math.radians(1.0) ** 2])
SETS, PER_SET = 5, 2


def _setup(n: int) -> tuple[EkfSlam, WindowState, np.ndarray, list[int], list[tuple[int, int]]]:
    rng = np.random.default_rng(n)
    ekf = EkfSlam(np.zeros(3), np.diag([0.01, 0.01, 1e-3]), OdometryIncrementModel(), RB)
    z0 = np.column_stack((rng.uniform(2, 20, n), rng.uniform(-math.pi, math.pi, n)))
    ekf.augment(z0, R)
    st = WindowState("clone")
    zs: list[np.ndarray] = []
    set_of: list[int] = []
    pairs: list[tuple[int, int]] = []
    u = np.array([0.3, 0.0, 0.02])
    for k in range(SETS):
        if k:
            _, f_pose, f_u = ekf.propagate(u, 0.0)
            st.predict(f_pose, f_u @ Q @ f_u.T)
            ekf.predict(u, Q)
        st.add(ekf, k, np.zeros(3), k, PER_SET)
        for j in range(PER_SET):
            slot = (k * PER_SET + j) % n
            zhat, _, _ = RB.predict(ekf.pose, ekf.landmark(slot))
            pairs.append((len(zs), slot))
            zs.append(zhat + [0.05, 0.005])
            set_of.append(k)
    return ekf, st, np.array(zs), set_of, pairs


def _timed(n: int, repeat: int, clone: bool) -> float:
    """Best of ``repeat`` of the update alone (each on a fresh set-up)."""
    best = math.inf
    for _ in range(repeat):
        ekf, st, z, set_of, pairs = _setup(n)
        t0 = time.perf_counter()
        if clone:
            clone_update(ekf, st, RB, [RB] * SETS, z, R, set_of, pairs, [], {})
        else:
            zc = np.empty_like(z)
            rc = np.empty((z.shape[0], 2, 2))
            for i, k in enumerate(set_of):
                ws = st.sets[k]
                a, b = compensate(RB, RB, ws.pose, ekf.pose, z[i : i + 1], R, ws.since, False)
                zc[i], rc[i] = a[0], b[0]
            ekf.update(zc, rc, [j for _, j in pairs])
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    args = parser(__doc__).parse_args()
    with threadpool_limits(1):
        print(f"window of {SETS} sets x {PER_SET} observations, best of {args.repeat}")
        print("| landmarks | cloning (ms) | odometry compensation (ms) | cloning / odometry |")
        print("|---|---|---|---|")
        for n in (50, 200, 500):
            c = _timed(n, args.repeat, True)
            o = _timed(n, args.repeat, False)
            print(f"| {n} | {1e3 * c:.2f} | {1e3 * o:.2f} | {c / o:.1f} |")


if __name__ == "__main__":
    main()
