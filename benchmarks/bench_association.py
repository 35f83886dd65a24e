"""Association time and correctness per scan: NN, JCBB, LSDA (and its literal ablation).

Two tables, on one-shot scenes (slam.association._lsda_scenes, docs/slam_association.md
section 8: 90 landmarks in 120 x 120 m, 30 m front half-disc, R = diag(0.1 m, 1 deg)^2, 20 % of
the landmarks unmapped, map sigma 0.05 m, pose error drawn from the covariance the filter knows):

1. against pose uncertainty (the rows of docs/slam_association.md section 8), two figures of
   rightness per method: **strict** = fraction of scans where every observation is right
   (each mapped one paired with its landmark, each unmapped one declared new: a discarded new
   landmark is not right), **lenient** = fraction of scans whose pairs are exactly the true
   pairs (what becomes of the unpaired observations not looked at); FP = false pairings per
   mappable observation; discarded = observations discarded per observation, of which new
   ones lost (disc new) per unmapped observation; time per scan;
2. against the number of observations (5 to 50, a denser map, the nearest m visible
   landmarks kept, pose sigma 1 m / 5 deg): time per scan.

Each row draws its scenes from its own seeds (``default_rng([table, row, scan])``), so the
rows are independent scenes, not the same layouts with the pose error scaled.

LSDA runs three times: with its default tour, ``tour="local"`` (nearest neighbour + 2-opt/or-opt
descent, the annealer at zero temperature), with the paper's annealed tour (``tour="anneal"``,
hot start) and with the annealer warm-started from the local tour
(``anneal_options={"start": "local"}``). Times are ratios against JCBB measured in the same run;
every method runs on the same scan in turn. Each method's time on a scan is the best of N
calls on that scan (N = --repeat, printed), each on a copy of the associator's state before
the scan; OK and FP come from the first call.

    .venv/bin/python benchmarks/bench_association.py [--scans 150] [--size-scans 10] [--repeat 3]
"""

from __future__ import annotations

import argparse
import copy
import math
import time
from collections.abc import Callable

import numpy as np

from slam.association import make_associator
from slam.association._lsda_scenes import make_scene, random_landmarks, score
from slam.association.base import Associator

ROWS = [(0.1, 1.0), (1.0, 5.0), (2.0, 10.0), (3.0, 20.0), (5.0, 30.0)]
METHODS: dict[str, Callable[[], Associator]] = {
    "nn": lambda: make_associator("nn"),
    "jcbb": lambda: make_associator("jcbb"),
    "lsda": lambda: make_associator("lsda"),
    "lsda-anneal": lambda: make_associator("lsda", tour="anneal"),
    "lsda-warm": lambda: make_associator(
        "lsda", tour="anneal", anneal_options={"start": "local"}
    ),
    "literal": lambda: make_associator("lsda-literal"),
}


def run_row(names: list[str], n_scans: int, repeat: int = 3, seed: tuple[int, ...] = (0,),
            **scene: object) -> dict[str, dict[str, float]]:
    """Every method on the same scans, interleaved scan by scan (so that a load spike on the
    shared machine hits all methods alike); per scan, the best time of ``repeat`` calls. Scan
    k is drawn from ``default_rng([*seed, k])``."""
    assocs = {name: METHODS[name]() for name in names}
    keys = ("ok", "strict", "fp", "mapped", "s", "fb", "disc", "disc_new", "obs", "unmapped")
    acc = {name: dict.fromkeys(keys, 0.0) for name in names}
    for k in range(n_scans):
        ekf, scan, truth = make_scene(np.random.default_rng([*seed, k]), **scene)  # type: ignore[arg-type]
        for name in names:
            # associators keep state across scans (LSDA seeds its annealer with a scan
            # counter): the repeats run on copies taken before the first call, so the scored
            # first call and every later scan see exactly what they would without repeats
            snapshot = copy.deepcopy(assocs[name])
            t0 = time.perf_counter()
            res = assocs[name].associate(ekf, scan)
            elapsed = time.perf_counter() - t0
            for _ in range(repeat - 1):
                again = copy.deepcopy(snapshot)
                t0 = time.perf_counter()
                again.associate(ekf, scan)
                elapsed = min(elapsed, time.perf_counter() - t0)
            res.check(scan.size)
            s = score(res, truth)
            a = acc[name]
            a["ok"] += s.ok
            a["strict"] += s.strict_ok
            a["fp"] += s.false_pairs
            a["mapped"] += s.mapped
            a["s"] += elapsed
            a["fb"] += bool(res.diagnostics.fallbacks)
            a["disc"] += s.discarded_new + s.discarded_mapped
            a["disc_new"] += s.discarded_new
            a["obs"] += scan.size
            a["unmapped"] += s.unmapped
    return {
        name: {
            "ok": a["ok"] / n_scans,
            "strict": a["strict"] / n_scans,
            "fp": a["fp"] / max(a["mapped"], 1.0),
            "discarded": a["disc"] / max(a["obs"], 1.0),
            "discarded_new": a["disc_new"] / max(a["unmapped"], 1.0),
            "ms": 1e3 * a["s"] / n_scans,
            "fallbacks": a["fb"] / n_scans,
        }
        for name, a in acc.items()
    }


def table_uncertainty(n_scans: int, repeat: int, names: list[str] | None = None) -> None:
    names = list(METHODS) if names is None else names
    print(f"\n## Against pose uncertainty ({n_scans} scans per row; ms = best of {repeat} calls "
          "per scan)\n")
    print("strict = every observation right (paired with its landmark or declared new); "
          "lenient = the pairs exactly right; disc = discarded per observation (new ones lost "
          "per unmapped observation)\n")
    head = " | ".join(f"{n} strict / lenient / FP / disc (new) / ms" for n in names)
    print(f"| pose sigma | {head} | LSDA time / JCBB |")
    print("|---" * (len(names) + 2) + "|")
    for row, (sigma_m, sigma_deg) in enumerate(ROWS):
        res = run_row(
            names, n_scans, repeat, seed=(1, row), pose_sigma_m=sigma_m,
            heading_sigma_rad=math.radians(sigma_deg),
        )
        cells = " | ".join(
            f"{res[n]['strict']:.2f} / {res[n]['ok']:.2f} / {res[n]['fp']:.3f} / "
            f"{res[n]['discarded']:.3f} ({res[n]['discarded_new']:.2f}) / {res[n]['ms']:.1f}"
            for n in names
        )
        ratios = ", ".join(f"{n.split('-')[-1]} {res[n]['ms'] / res['jcbb']['ms']:.2f}"
                           for n in names if n.startswith("lsda-"))
        ratio = res["lsda"]["ms"] / res["jcbb"]["ms"]
        print(f"| {sigma_m:g} m / {sigma_deg:g} deg | {cells} | {ratio:.2f}"
              + (f" ({ratios})" if ratios else "") + " |")
        fb = ", ".join(f"{n} {res[n]['fallbacks']:.2f}" for n in names if res[n]["fallbacks"])
        if fb:
            print(f"|   fallback rate: {fb} |")


def table_size(n_scans: int, sizes: list[int], repeat: int) -> None:
    names = ["nn", "jcbb", "lsda", "lsda-anneal", "lsda-warm"]
    lsdas = names[2:]
    print(f"\n## Against the number of observations ({n_scans} scans each, 1 m / 5 deg; ms = "
          f"best of {repeat} calls per scan)\n")
    print("| m | " + " | ".join(f"{n} ms" for n in names) + " | "
          + " | ".join(f"{n} OK" for n in lsdas) + " |")
    print("|---" * (len(names) + len(lsdas) + 1) + "|")
    dense = random_landmarks(np.random.default_rng(99), n=700)
    for row, m in enumerate(sizes):
        res = run_row(
            names, n_scans, repeat, seed=(2, row), landmarks=dense, pose_sigma_m=1.0,
            heading_sigma_rad=math.radians(5.0), max_observations=m,
        )
        cells = " | ".join(f"{res[n]['ms']:.1f}" for n in names)
        oks = " | ".join(f"{res[n]['ok']:.2f}" for n in lsdas)
        print(f"| {m} | {cells} | {oks} |")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scans", type=int, default=150, help="scans per uncertainty row")
    parser.add_argument("--size-scans", type=int, default=10, help="scans per size row")
    parser.add_argument("--only", choices=["uncertainty", "size"], default=None)
    parser.add_argument("--methods", default=",".join(METHODS),
                        help=f"methods of the uncertainty table (default {','.join(METHODS)})")
    parser.add_argument(
        "--sizes", type=int, nargs="*", default=[5, 10, 15, 20, 30, 40, 50],
        help="observation counts of the size table",
    )
    parser.add_argument("--repeat", type=int, default=3,
                        help="calls per method and scan, best time kept (>= 2)")
    args = parser.parse_args()
    if args.repeat < 2:
        parser.error("--repeat must be >= 2")
    if args.only in (None, "uncertainty"):
        names = [n for n in args.methods.split(",") if n]
        unknown = sorted(set(names) - set(METHODS))
        unknown += [n for n in ("lsda", "jcbb") if n not in names]
        if unknown:
            parser.error(f"--methods: unknown or missing (lsda and jcbb are needed): {unknown}")
        table_uncertainty(args.scans, args.repeat, names)
    if args.only in (None, "size"):
        table_size(args.size_scans, args.sizes, args.repeat)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
