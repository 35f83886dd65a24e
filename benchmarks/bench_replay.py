"""End-to-end replay throughput (``hil replay`` of a raw field log: the stages, then EKF-SLAM
and the output MCAP) as a multiple of real time, by stage, with peak memory; against reading
the log's records (decoding nothing), and against going through a temporary decoded file
(``hil perceive`` then ``hil replay`` of the decoded log) instead of in memory, in the same run.

    .venv/bin/python benchmarks/bench_replay.py [--log FIELD.mcap] [--seconds S] [--repeat N]
    .venv/bin/python benchmarks/bench_replay.py --log FIELD.mcap --base ../other-checkout --repeat 3

Without ``--log``, the demo's log is simulated first (``hil demo``'s world, seed and duration:
the yard, seed 1, 90 s; ``--seconds`` shortens it; its time is printed, not part of the
figures). Each measured run is a fresh process with OpenCV and BLAS held to one thread (one
core); best of N by wall time; peak RSS of the process. Modes: ``read`` (every record),
``memory`` (``replay_runs`` with LSDA: the stages feed the SLAM stage message by message),
``file`` (the stages to a decoded MCAP, then the SLAM over that file), ``demo`` (LSDA and NN
from one pass, as ``hil demo``). Stages: decode (CAN and PTZ replay, image records, JPEG
decode), perception (markers, blobs, robot frame), association, EKF (prediction, update,
landmark management), write (the output MCAP, frames copied), other (the loop, reading).

The host's speed moves by up to 1.5x within minutes here, so each ``memory`` run also measures
a machine reference right after itself, in the same process: plain OpenCV JPEG decode + grey +
``detectMarkers`` per frame, the yardstick the issue states (3.4 ms a frame on its machine).
The replay's CPU time is also printed in those units, and as x real time at the issue's speed.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _bench import parser  # noqa: E402

GROUPS = ("decode", "perception", "association", "ekf", "write", "other")
#: the issue's figure for this machine class: JPEG decode plus marker detection per frame
ISSUE_REFERENCE_MS = 3.4


def reference_ms(path: str, frames: int = 300) -> float:
    """This machine's speed now, by the issue's yardstick: CPU ms per frame of a plain
    ``cv2.imdecode`` (colour) + ``cv2.cvtColor`` (grey) + ``ArucoDetector.detectMarkers``
    (DICT_6X6_250, OpenCV's default parameters) over the log's first ``frames`` frames; fixed
    code, independent of the project's own perception. Best of 3 passes."""
    import cv2
    import numpy as np

    from logs import read_messages

    blobs: list[np.ndarray] = []
    with read_messages([path], topics=["/camera/image"]) as stream:
        for rec in stream:
            blobs.append(np.frombuffer(rec.decode().data, dtype=np.uint8))
            if len(blobs) >= frames:
                break
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_6X6_250),
                                  cv2.aruco.DetectorParameters())
    best = float("inf")
    for _ in range(3):
        c0 = time.process_time()
        for b in blobs:
            det.detectMarkers(cv2.cvtColor(cv2.imdecode(b, cv2.IMREAD_COLOR), cv2.COLOR_BGR2GRAY))
        best = min(best, (time.process_time() - c0) / max(1, len(blobs)) * 1e3)
    return best


def child(path: str, mode: str, tmp: str) -> None:
    """One measured run in this (fresh) process; prints JSON."""
    import resource

    import cv2

    cv2.setNumThreads(1)
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
    from hil.commands.perceive import perceive_to_mcap
    from hil.commands.replay import replay, replay_runs
    from logs import read_messages

    t0, c0 = time.perf_counter(), time.process_time()
    out: dict[str, object] = {}
    if mode == "read":
        out["records"] = sum(1 for _ in read_messages([path]))
    elif mode == "file":
        decoded = Path(tmp) / "decoded.mcap"
        perceive_to_mcap(Path(path), decoded)
        t1, c1 = time.perf_counter(), time.process_time()
        res = replay(decoded, Path(tmp) / "slam.mcap", da="lsda")
        out["perceive_s"], out["perceive_cpu_s"] = t1 - t0, c1 - c0
        out["replay_s"] = time.perf_counter() - t1
        out["replay_cpu_s"] = time.process_time() - c1
        out["decisions"] = res["score"]["decisions"]
    else:
        methods = ["lsda", "nn"] if mode == "demo" else ["lsda"]
        res_all = replay_runs(Path(path), [(m, Path(tmp) / f"slam_{m}.mcap") for m in methods])
        res = res_all[0]
        m = res["_measured"]
        out["log_s"] = m["log_s"]
        out["stages"] = m["stages"]
        out["slam"] = {r["method"]: {k: r["_measured"]["stages"][k] for k in
                                     ("association", "ekf", "write")} for r in res_all}
        out["decisions"] = res["score"]["decisions"]
        out["out_mb"] = (Path(tmp) / "slam_lsda.mcap").stat().st_size / 1e6
    out["wall_s"] = time.perf_counter() - t0
    out["cpu_s"] = time.process_time() - c0
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    if mode == "memory":  # the machine's speed right after the run, by the same process
        out["reference_ms"] = reference_ms(path)
    print(json.dumps(out))


def run_child(path: Path, mode: str, checkout: Path | None = None) -> dict:
    """One measured run in a fresh process: of this checkout, or of ``checkout`` (another
    clone with its own ``.venv``, for an A/B in turn)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    cmd = [sys.executable, __file__]
    if checkout is not None:
        cmd = [str(checkout / ".venv" / "bin" / "python"),
               str(checkout / "benchmarks" / "bench_replay.py")]
        env.pop("PYTHONPATH", None)
    with tempfile.TemporaryDirectory() as tmp:
        proc = subprocess.run([*cmd, "--child", str(path), mode, tmp],
                              capture_output=True, text=True, check=True, env=env,
                              cwd=checkout)
    return dict(json.loads(proc.stdout.strip().splitlines()[-1]))


def against(path: Path, base: Path, repeat: int) -> None:
    """``memory`` runs of ``base`` and of this checkout in turn, ``repeat`` rounds; the best CPU
    time of each side, per stage, and their ratio (the host's speed drifts: in turn, not one
    side after the other)."""
    sides: dict[str, list[dict]] = {"base": [], "this": []}
    for k in range(repeat):
        for name, co in (("base", base), ("this", None)):
            r = run_child(path, "memory", co)
            sides[name].append(r)
            print(f"round {k + 1} {name:4s}: {r['cpu_s']:.2f} s CPU "
                  f"(reference {r['reference_ms']:.2f} ms a frame)", flush=True)
    best = {n: min(rs, key=lambda r: r["cpu_s"]) for n, rs in sides.items()}
    dur = float(best["this"]["log_s"])
    print(f"\nbest of {repeat} rounds in turn, CPU s (x real time): base {base}, this checkout")
    for g in GROUPS:
        b, t = (best[n]["stages"].get(g, (0.0, 0.0))[1] for n in ("base", "this"))
        print(f"  {g:12s} {b:7.2f} {t:7.2f}")
    b, t = best["base"]["cpu_s"], best["this"]["cpu_s"]
    print(f"  {'all':12s} {b:7.2f} {t:7.2f}   ({dur / b:.1f}x -> {dur / t:.1f}x real time; "
          f"this / base = {t / b:.3f}; decisions {best['base']['decisions']} / "
          f"{best['this']['decisions']})")


def best_of(path: Path, mode: str, repeat: int) -> tuple[dict, float]:
    runs = [run_child(path, mode) for _ in range(repeat)]
    return min(runs, key=lambda r: r["wall_s"]), max(r["peak_rss_mb"] for r in runs)


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        child(sys.argv[2], sys.argv[3], sys.argv[4])
        return
    p = parser(__doc__, repeat=2)
    p.add_argument("--log", type=Path, default=None, help="a field log (default: simulate "
                   "the demo's)")
    p.add_argument("--seconds", type=float, default=None,
                   help="simulated seconds (default: the demo's, 90)")
    p.add_argument("--base", type=Path, default=None, metavar="CHECKOUT",
                   help="instead: A/B in turn of the in-memory replay against another checkout "
                   "of this project with its own .venv (e.g. a git worktree of an earlier "
                   "commit), best of --repeat rounds per side, with the ratio")
    args = p.parse_args()
    if args.base is not None and not (args.base / ".venv" / "bin" / "python").exists():
        p.error(f"--base {args.base}: no .venv/bin/python there (run make install in it)")
    from hil.commands.demo import DEFAULT_DURATION_S, DEFAULT_SEED, DEFAULT_WORLD

    with tempfile.TemporaryDirectory() as tmp:
        log = args.log
        if log is None:
            from hil.pipeline.field import FieldSession
            from hil_mocks.sim.field_world import resolve_world

            world = resolve_world(DEFAULT_WORLD)
            seconds = args.seconds or DEFAULT_DURATION_S
            log = Path(tmp) / "field.mcap"
            t0 = time.perf_counter()
            FieldSession(world, log, seed=DEFAULT_SEED, duration_s=seconds).run()
            print(f"field log: the demo's ({DEFAULT_WORLD}, seed {DEFAULT_SEED}, {seconds:g} s,"
                  f" {log.stat().st_size / 1e6:.1f} MB), simulated in "
                  f"{time.perf_counter() - t0:.1f} s (not part of the figures)")
        else:
            print(f"field log: {log} ({log.stat().st_size / 1e6:.1f} MB)")
        if args.base is not None:
            against(log.resolve(), args.base.resolve(), args.repeat)
            return
        read, read_rss = best_of(log, "read", args.repeat)
        mem, mem_rss = best_of(log, "memory", args.repeat)
        via, via_rss = best_of(log, "file", args.repeat)
        demo, demo_rss = best_of(log, "demo", args.repeat)
    dur = float(mem["log_s"])
    print(f"best of {args.repeat} fresh processes, one core (OpenCV and BLAS 1 thread); "
          f"load average {os.getloadavg()[0]:.1f}; {dur:.1f} s of log, "
          f"{mem['decisions']} decisions")
    print(f"baseline: read every record {read['wall_s']:.2f} s = {dur / read['wall_s']:.0f}x "
          f"real time, peak RSS {read_rss:.0f} MB")
    print(f"\nhil replay --da lsda, in memory: {mem['wall_s']:.2f} s wall, {mem['cpu_s']:.2f} s"
          f" CPU = {dur / mem['wall_s']:.1f}x real time wall, {dur / mem['cpu_s']:.1f}x CPU; "
          f"peak RSS {mem_rss:.0f} MB (+{mem_rss - read_rss:.0f} MB over reading the log); "
          f"OUT {mem['out_mb']:.1f} MB")
    print(f"  {'stage':12s} {'wall s':>7s} {'CPU s':>7s} {'x real time (wall)':>19s} "
          f"{'x real time (CPU)':>18s}")
    for g in GROUPS:
        w, c = mem["stages"].get(g, (0.0, 0.0))
        print(f"  {g:12s} {w:7.2f} {c:7.2f} {dur / max(w, 1e-9):19.1f} "
              f"{dur / max(c, 1e-9):18.1f}")
    ref = float(mem["reference_ms"])
    scale = ISSUE_REFERENCE_MS / ref
    print(f"machine reference (JPEG decode + grey + detectMarkers, plain OpenCV): {ref:.2f} ms "
          f"a frame now against the issue's {ISSUE_REFERENCE_MS} ms; the replay costs "
          f"{mem['cpu_s'] / (ref / 1e3) / dur:.1f} such frames per second of log, i.e. "
          f"{dur / (mem['cpu_s'] * scale):.1f}x real time (CPU) at the issue's machine speed "
          "(target 10x)")
    print(f"\nthrough a temporary decoded file: hil perceive {via['perceive_s']:.2f} s "
          f"({via['perceive_cpu_s']:.2f} s CPU) + hil replay {via['replay_s']:.2f} s "
          f"({via['replay_cpu_s']:.2f} s CPU) = {via['wall_s']:.2f} s wall, {via['cpu_s']:.2f} s "
          f"CPU ({dur / via['cpu_s']:.1f}x real time CPU), peak RSS {via_rss:.0f} MB; in "
          f"memory: {mem['cpu_s'] / via['cpu_s']:.2f} of that CPU time and "
          f"{mem['wall_s'] / via['wall_s']:.2f} of the wall time (and its output has the "
          "frames)")
    print(f"\nhil demo's pass (LSDA and NN from one run of the stages): {demo['wall_s']:.2f} s "
          f"wall, {demo['cpu_s']:.2f} s CPU = {dur / demo['wall_s']:.1f}x real time; peak RSS "
          f"{demo_rss:.0f} MB")
    for method, st in demo["slam"].items():
        print(f"  {method:5s} " + ", ".join(f"{k} {w:.2f} s" for k, (w, _) in st.items()))


if __name__ == "__main__":
    main()
