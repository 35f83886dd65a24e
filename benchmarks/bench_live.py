"""``hil run`` latency from a camera frame's arrival to its pose update, p50 and p99, split into
the wait for the head's position, perception, the wait for the step order and the SLAM.

    .venv/bin/python benchmarks/bench_live.py [--seconds S] [--repeat N]

Each run is ``hil run``'s session (:class:`hil.pipeline.live.LiveSession`) on the shipped
simulator config (``hil/configs/run_sim.toml``: the yard's robot in real time, 640x480 at 15
frames/s, markers + blobs, LSDA), ``S`` seconds, N runs per setting, the best run by p50 kept
(noise only makes a run slower). Two settings of ``[live] pointing_after_s``: the default
(one poll period after the frame, as the replay: the pan's rate and curvature need a sample
either side) and 0 (any sample after the frame). Baselines measured on the same runs' logs:
the perception of one frame alone (JPEG decode + markers + blobs + robot frame, p50 over the
frames), and the head's poll period and reply delay (``/ptz/state`` log time - stamp), which
bound the pointing wait from below: ``after + period / 2 + reply delay`` on average.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _bench import parser  # noqa: E402

CONFIG = Path(__file__).resolve().parents[1] / "hil" / "configs" / "run_sim.toml"


def one_run(seconds: float, after_s: float | None, out: Path) -> dict[str, Any]:
    from hil.config import load_config
    from hil.pipeline.live import LiveSession, RunPlan

    cfg = load_config(CONFIG)
    if after_s is not None:
        cfg.setdefault("live", {})["pointing_after_s"] = after_s
    plan = RunPlan.from_config(cfg)
    with LiveSession(plan, out) as session:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            session.tick()
            time.sleep(0.01)
        session.close()
        assert session.pipeline is not None
        rep = session.pipeline.report()
    return {"latency": rep["latency"], "decisions": rep["pipeline"].get("decisions", 0),
            "frames": rep["pipeline"].get("frames", 0), "path": out}


def baselines(path: Path) -> dict[str, float]:
    """Per frame perception alone (p50 ms), the head's poll period and reply delay (p50 ms)."""
    import numpy as np

    from hil.pipeline.frames import FramePerception
    from hil.pipeline.stages import FieldReplay
    from logs import read_messages

    replay = FieldReplay(path)
    fp = FramePerception(replay.settings, poll_period_ns=100_000_000, has_head=False,
                         labelled=False)
    cal = None
    per_frame = []
    from drivers.camera.source import Frame

    for r in read_messages([path], topics=["/camera/calibration", "/camera/image"]):
        msg = r.decode()
        if r.topic == "/camera/calibration":
            cal = msg
            continue
        frame = Frame(r.log_time_ns, data=bytes(msg.data), format="jpeg")
        t0 = time.perf_counter()
        fp.perceive(frame, cal)
        per_frame.append(time.perf_counter() - t0)
    stamps, arrivals = [], []
    for r in read_messages([path], topics=["/ptz/state"]):
        stamps.append(r.decode().stamp_ns)
        arrivals.append(r.log_time_ns)
    s, a = np.asarray(stamps), np.asarray(arrivals)
    return {"perception_ms": 1e3 * float(np.median(per_frame)),
            "poll_period_ms": float(np.median(np.diff(s))) / 1e6,
            "reply_delay_ms": float(np.median(a - s)) / 1e6}


def main() -> None:
    p = parser(__doc__, repeat=3)
    p.add_argument("--seconds", type=float, default=15.0, help="seconds per run (default 15)")
    args = p.parse_args()
    settings = {"one poll period (default)": None, "any later sample (0 s)": 0.0}
    best: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeat):  # interleaved: both settings see the same load
            for name, after in settings.items():
                r = one_run(args.seconds, after, Path(tmp) / f"run-{i}-{after}.mcap")
                lat = r["latency"]["total"]
                print(f"run {i + 1}/{args.repeat}, pointing after {name}: {r['frames']} frames, "
                      f"{r['decisions']} decisions, p50 {lat.get('p50_ms', float('nan')):.1f} "
                      f"ms, p99 {lat.get('p99_ms', float('nan')):.1f} ms", flush=True)
                if name not in best or lat.get("p50_ms", 1e9) < best[name]["latency"][
                        "total"].get("p50_ms", 1e9):
                    best[name] = r
        base = baselines(best["one poll period (default)"]["path"])
    print(f"\nhil run on {CONFIG.name} ({args.seconds:g} s runs, best of {args.repeat} by p50);"
          f" baselines of the same runs: perception alone {base['perception_ms']:.1f} ms/frame "
          f"(p50), head polled every {base['poll_period_ms']:.0f} ms, reply delay "
          f"{base['reply_delay_ms']:.0f} ms")
    print("| pointing after | decisions | p50 ms | p99 ms | max ms | pointing wait p50 | "
          "perception p50 | order wait p50 | SLAM p50 | wait floor | wait / floor |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name, after in settings.items():
        r = best[name]
        lat = r["latency"]
        after_ms = base["poll_period_ms"] if after is None else 1e3 * after
        floor = after_ms + base["poll_period_ms"] / 2 + base["reply_delay_ms"]
        t = lat["total"]
        print(f"| {name} | {r['decisions']} | {t['p50_ms']:.1f} | {t['p99_ms']:.1f} | "
              f"{t['max_ms']:.1f} | {lat['pointing']['p50_ms']:.1f} | "
              f"{lat['perception']['p50_ms']:.1f} | {lat['order']['p50_ms']:.1f} | "
              f"{lat['slam']['p50_ms']:.1f} | {floor:.0f} | "
              f"{lat['pointing']['p50_ms'] / floor:.2f} |")


if __name__ == "__main__":
    main()
