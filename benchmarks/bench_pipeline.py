"""Replay throughput of the stages from the field to the decoded topics, as a multiple of real
time, per stage, with peak memory; against reading the same log's records (decoding nothing)
and JPEG-decoding its frames alone, measured in the same run.

    .venv/bin/python benchmarks/bench_pipeline.py [--seconds S] [--world yard] [--repeat N]

A field log of the world (default: the yard, 640x480 at 15 frames/s) is simulated offline
first (its time is printed, not part of the figures). Each measured run is a fresh process
with OpenCV and BLAS held to one thread (one core): ``hil.pipeline.stages.FieldReplay`` over
the log with the world's perception settings (markers + the untagged posts' blobs) and with
markers only; best of N by total wall time; peak RSS of the process. Stages: odometry (CAN
replay + decode + odometry), PTZ (the driver on the replayed conversation), camera read (the
image records), JPEG decode, markers, blobs, robot frame (+ truth labels). Target: 10x real
time on one core for these stages (docs/pipeline.md).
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

STAGES = ("odometry", "ptz", "camera_read", "jpeg_decode", "markers", "blobs", "robot_frame")


def child(path: str, mode: str) -> None:
    """One measured run in this (fresh) process; prints JSON."""
    import resource

    import cv2

    cv2.setNumThreads(1)
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
    from hil.pipeline.stages import FieldReplay
    from logs import read_messages

    t0, c0 = time.perf_counter(), time.process_time()
    out: dict[str, object] = {}
    if mode == "read":
        n = sum(1 for _ in read_messages([path]))
        out["records"] = n
    elif mode == "jpeg":
        import numpy as np

        n = 0
        for r in read_messages([path], topics=["/camera/image"]):
            cv2.imdecode(np.frombuffer(r.decode().data, np.uint8), cv2.IMREAD_COLOR)
            n += 1
        out["frames"] = n
    else:
        replay = FieldReplay(path, blobs=False if mode == "markers" else None)
        n = sum(1 for _ in replay.messages())
        out["messages"] = n
        out["times_s"] = dict(replay.times_s)
        out["stage_cpu_s"] = dict(replay.cpu_s)
        out["duration_s"] = replay.duration_s
        out["frames"] = replay.faults.get("perception", {}).get("frames", 0)
        out["observations"] = replay.faults.get("perception", {}).get("observations", 0)
    out["wall_s"] = time.perf_counter() - t0
    out["cpu_s"] = time.process_time() - c0
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps(out))


def run_child(path: Path, mode: str) -> dict:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, __file__, "--child", str(path), mode],
                          capture_output=True, text=True, check=True, env=env)
    return dict(json.loads(proc.stdout.strip().splitlines()[-1]))


def best_of(path: Path, mode: str, repeat: int) -> tuple[dict, float]:
    runs = [run_child(path, mode) for _ in range(repeat)]
    best = min(runs, key=lambda r: r["wall_s"])
    return best, max(r["peak_rss_mb"] for r in runs)


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        child(sys.argv[2], sys.argv[3])
        return
    p = parser(__doc__, repeat=3)
    p.add_argument("--seconds", type=float, default=20.0, help="simulated seconds (default 20)")
    p.add_argument("--world", default="yard", help="world name or file (default yard)")
    args = p.parse_args()
    from hil.pipeline.field import FieldSession
    from hil_mocks.sim.field_world import resolve_world

    world = resolve_world(args.world)
    cam = world.camera
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "field.mcap"
        t0 = time.perf_counter()
        FieldSession(world, log, seed=0, duration_s=args.seconds).run()
        sim_s = time.perf_counter() - t0
        size_mb = log.stat().st_size / 1e6
        print(f"field log: world {world.name}, {args.seconds:g} s, {cam.width_px}x{cam.height_px}"
              f" at {cam.fps:g} frames/s, {size_mb:.1f} MB; simulated in {sim_s:.1f} s "
              f"({args.seconds / sim_s:.1f}x real time, not part of the figures)")
        read, read_rss = best_of(log, "read", args.repeat)
        jpeg, _ = best_of(log, "jpeg", args.repeat)
        full, full_rss = best_of(log, "full", args.repeat)
        markers, markers_rss = best_of(log, "markers", args.repeat)
    dur = float(full["duration_s"])
    frames = int(full["frames"])
    print(f"best of {args.repeat} fresh processes, one core (OpenCV and BLAS 1 thread); "
          f"load average {os.getloadavg()[0]:.1f}")
    print(f"baseline: read every record (no decoding) {read['wall_s']:.2f} s = "
          f"{dur / read['wall_s']:.0f}x real time, peak RSS {read_rss:.0f} MB; JPEG decode of "
          f"the {jpeg['frames']} frames alone {jpeg['wall_s']:.2f} s "
          f"({1e3 * jpeg['wall_s'] / max(1, int(jpeg['frames'])):.2f} ms/frame)")
    for name, r, rss in (("markers + blobs", full, full_rss),
                         ("markers only", markers, markers_rss)):
        t, c = r["times_s"], r["stage_cpu_s"]
        print(f"\nstages, {name}: {r['wall_s']:.2f} s wall, {r['cpu_s']:.2f} s CPU for "
              f"{dur:.1f} s of log = {dur / r['wall_s']:.1f}x real time wall, "
              f"{dur / r['cpu_s']:.1f}x CPU; {r['frames']} frames, {r['observations']} "
              f"observations; peak RSS {rss:.0f} MB (+{rss - read_rss:.0f} MB over reading "
              "the log)")
        print(f"  {'stage':12s} {'wall s':>7s} {'CPU s':>7s} {'x real time (CPU)':>18s} "
              f"{'CPU ms/frame':>13s}")
        for stage in STAGES:
            w, cpu = float(t.get(stage, 0.0)), float(c.get(stage, 0.0))
            if w == 0.0:
                continue
            per = f"{1e3 * cpu / max(1, frames):.2f}" if stage not in ("odometry", "ptz") else ""
            print(f"  {stage:12s} {w:7.2f} {cpu:7.2f} {dur / max(cpu, 1e-9):18.1f} {per:>13s}")
        other_w = float(t.get("total", r["wall_s"])) - sum(float(t.get(k, 0.0)) for k in STAGES)
        other_c = float(c.get("total", r["cpu_s"])) - sum(float(c.get(k, 0.0)) for k in STAGES)
        print(f"  {'other':12s} {other_w:7.2f} {other_c:7.2f} {dur / max(other_c, 1e-9):18.1f}"
              "               (the loop, reading events, ordering the output)")


if __name__ == "__main__":
    main()
