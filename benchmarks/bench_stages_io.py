"""The replay stages without perception: the drivers on the replay backends, the readers, the
loop (``FieldReplay.messages()`` with each frame's perception left out), CPU s per stage.

    .venv/bin/python benchmarks/bench_stages_io.py --log FIELD.mcap --repeat 5
    .venv/bin/python benchmarks/bench_stages_io.py --log FIELD.mcap --base ../other --repeat 5
    .venv/bin/python benchmarks/bench_stages_io.py --log FIELD.mcap --jpeg --repeat 5

Each run is a fresh process (imports outside the figure). Stages: odometry (CAN replay, the
encoder driver, odometry), ptz (the PTZ driver on the replayed conversation), camera_read (the
image records), untimed (the loop, the event stream, the truth records, the diagnostics): the
total minus the three. ``digest``: a hash of every message yielded (topic, times, bytes or
repr) and the fault report, so two checkouts can be seen to give the same messages. With
``--base`` the other checkout (its own ``.venv``) and this one run in turn, best CPU of each
side (the host's speed drifts: compare only in turn).

``--jpeg``: the colour decode of every frame of the log (``Frame.image``), OpenCV's
``cv2.imdecode(IMREAD_UNCHANGED)`` and :func:`drivers.camera.jpeg.decode_unchanged` in turn in
this process, CPU ms a frame (best of N); how many frames took the fast path, and whether
every array equals OpenCV's.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _bench import parser  # noqa: E402


def child(path: str) -> None:
    """One measured run in this (fresh) process; prints JSON."""
    import hil.pipeline.stages as stages

    stages.FieldReplay._perceive = lambda self, frame: None  # type: ignore[method-assign]
    c0 = time.process_time()
    replay = stages.FieldReplay(path, copy_frames=True)
    out = list(replay.messages())
    cpu = time.process_time() - c0
    h = hashlib.sha256()
    for d in out:
        m = d.message
        if isinstance(m, stages.Encoded):
            body = m.data
        elif hasattr(m, "SerializeToString"):
            body = m.SerializeToString(deterministic=True)
        elif isinstance(m, bytes | bytearray):
            body = bytes(m)
        else:
            body = repr(m).encode()
        h.update(f"{d.topic}|{d.log_time_ns}|{d.publish_time_ns}|".encode() + body)
    h.update(json.dumps(replay.faults, sort_keys=True, default=str).encode())
    st = {k: v for k, v in replay.cpu_s.items() if k in ("odometry", "ptz", "camera_read")}
    st["untimed"] = cpu - sum(st.values())
    print(json.dumps({"cpu_s": cpu, "stages": st, "messages": len(out),
                      "digest": h.hexdigest()[:16]}))


def jpeg(path: Path, repeat: int) -> None:
    """``--jpeg`` (module docstring)."""
    import cv2
    import numpy as np

    from drivers.camera.jpeg import decode_fast, decode_unchanged
    from logs import RawFallback, read_messages

    cv2.setNumThreads(1)
    fallback = RawFallback()
    frames = [bytes(m.data) for r in read_messages([path], topics=["/camera/image"])
              if not isinstance(m := r.decode(fallback=fallback), bytes)]

    def opencv(b: bytes) -> np.ndarray | None:
        return cv2.imdecode(np.frombuffer(b, dtype=np.uint8), cv2.IMREAD_UNCHANGED)

    best = {"opencv": float("inf"), "decode_unchanged": float("inf")}
    for _ in range(repeat):
        for name, fn in (("opencv", opencv), ("decode_unchanged", decode_unchanged)):
            c0 = time.process_time()
            for b in frames:
                fn(b)
            best[name] = min(best[name], (time.process_time() - c0) / len(frames) * 1e3)
    fast = sum(decode_fast(b) is not None for b in frames)
    equal = all((a is None and c is None) or (a is not None and c is not None and a.shape
                == c.shape and bool(np.array_equal(a, c)))
                for a, c in ((opencv(b), decode_unchanged(b)) for b in frames))
    print(f"{len(frames)} frames, best of {repeat}: OpenCV {best['opencv']:.3f} ms a frame, "
          f"decode_unchanged {best['decode_unchanged']:.3f} ms ({fast} by the fast path); "
          f"arrays {'all equal' if equal else 'DIFFER'}")


def run_child(path: Path, checkout: Path | None) -> dict:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    cmd = [sys.executable, __file__]
    if checkout is not None:
        cmd = [str(checkout / ".venv" / "bin" / "python"), str(Path(__file__).resolve())]
        env.pop("PYTHONPATH", None)
    proc = subprocess.run([*cmd, "--child", str(path)], capture_output=True, text=True,
                          check=True, env=env, cwd=checkout)
    return dict(json.loads(proc.stdout.strip().splitlines()[-1]))


def main() -> None:
    if len(sys.argv) == 3 and sys.argv[1] == "--child":
        child(sys.argv[2])
        return
    p = parser(__doc__, repeat=5)
    p.add_argument("--log", type=Path, required=True, help="a raw field log (hil simulate)")
    p.add_argument("--base", type=Path, help="another checkout with its .venv: run in turn")
    p.add_argument("--jpeg", action="store_true",
                   help="the frames' colour decode: OpenCV against decode_unchanged")
    args = p.parse_args()
    if args.jpeg:
        jpeg(args.log, args.repeat)
        return
    sides = {"base": args.base, "this": None} if args.base else {"this": None}
    runs: dict[str, list[dict]] = {name: [] for name in sides}
    for k in range(args.repeat):
        for name, co in sides.items():
            r = run_child(args.log, co)
            runs[name].append(r)
            print(f"round {k + 1} {name:4s}: {r['cpu_s']:.3f} s CPU, {r['messages']} messages, "
                  f"digest {r['digest']}", flush=True)
    best = {n: min(rs, key=lambda r: r["cpu_s"]) for n, rs in runs.items()}
    print(f"\nbest of {args.repeat} (CPU s):", "  ".join(f"{n:>8s}" for n in best))
    for stage in ("odometry", "ptz", "camera_read", "untimed"):
        print(f"  {stage:12s}", "  ".join(f"{b['stages'].get(stage, 0.0):8.3f}"
                                       for b in best.values()))
    print(f"  {'all':12s}", "  ".join(f"{b['cpu_s']:8.3f}" for b in best.values()))
    digests = {r["digest"] for rs in runs.values() for r in rs}
    print("messages:", "the same on every run" if len(digests) == 1 else f"DIFFER {digests}")


if __name__ == "__main__":
    main()
