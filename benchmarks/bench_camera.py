"""Camera pipeline: 640x480 frames through capture, JPEG encoding and logging to MCAP.

Run: .venv/bin/python benchmarks/bench_camera.py [--seconds 10] [--runs 3] [--quality 90]

What runs is what ``hil record`` runs for a ``[camera]`` table: a source read by
``drivers.camera.CameraDriver`` in its thread, each frame converted by
``hil.devices.camera.compressed_image`` (``cv2.imencode`` JPEG) and written by
``logs.Recorder`` (zstd chunks) on ``/camera/image``. Sources, same run:

- ``pattern@30``: the generated test pattern paced at 30 frames/s like a camera: a frame the
  pipeline is too slow to read within a frame period is overwritten and counted ``dropped``
  (the target: 30 frames/s logged with none dropped);
- ``file@30``: a 640x480 MJPG video written here, read by OpenCV ``VideoCapture`` at its
  30 frames/s (``rate`` 1), decoded on the way in;
- ``pattern, unpaced`` and ``file, unpaced``: as fast as the pipeline goes (the ceiling).

Per case: frames logged per second, frames dropped, MB/s written, and the per-frame cost of
each stage (median ms: source read incl. pattern rendering / video decoding, and for the
paced sources the wait for the next frame; JPEG encoding; MCAP write), best of ``--runs``
runs (best = most frames logged; N printed). The machine's load is printed with the
figures: the target is for 2 cores, shared here.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import cv2

from drivers.camera import CameraDriver, Frame, FrameSource
from drivers.camera.opencv import VideoCaptureSource
from drivers.camera.pattern import PatternSource
from hil.devices.camera import compressed_image
from hil_base.clock import SystemClock
from logs import Recorder

W, H = 640, 480


class Timed(FrameSource):
    """Wraps a source and times its reads (the stage cost)."""

    def __init__(self, inner: FrameSource) -> None:
        super().__init__(stale_check="none")
        self.inner = inner
        self.read_ms: list[float] = []

    def _read_frame(self, timeout_s: float | None) -> Frame | None:
        t0 = time.perf_counter()
        frame = self.inner.read(timeout_s)
        if frame is not None:
            self.read_ms.append((time.perf_counter() - t0) * 1e3)
        self.ended = self.inner.ended
        return frame

    def _close(self) -> None:
        self.inner.close()


def write_video(path: Path, frames: int) -> None:
    pattern = PatternSource(SystemClock(), width=W, height=H, fps=0)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (W, H))
    for n in range(frames):
        writer.write(pattern.render(n))
    writer.release()


def run(source: FrameSource, seconds: float, quality: int, out: Path) -> dict[str, Any]:
    timed = Timed(source)
    encode_ms: list[float] = []
    write_ms: list[float] = []
    written = [0, 0]  # frames, bytes
    with Recorder(out, overwrite=True) as recorder:
        def on_frame(frame: Frame) -> None:
            t0 = time.perf_counter()
            msg = compressed_image(frame, quality)
            t1 = time.perf_counter()
            recorder.write("/camera/image", msg, log_time_ns=frame.host_ns)
            t2 = time.perf_counter()
            encode_ms.append((t1 - t0) * 1e3)
            write_ms.append((t2 - t1) * 1e3)
            written[0] += 1
            written[1] += len(msg.data)

        driver = CameraDriver(timed, SystemClock(), on_event=on_frame)
        with driver:
            driver.start()
            t0 = time.monotonic()
            while time.monotonic() - t0 < seconds and not driver.health().ended:
                time.sleep(0.05)
            elapsed = time.monotonic() - t0
            driver.stop()
            health = driver.health()
    return {"fps": written[0] / elapsed, "frames": written[0], "dropped": health.dropped,
            "stale": health.stale, "mb_s": written[1] / elapsed / 1e6,
            "read": statistics.median(timed.read_ms or [0.0]),
            "encode": statistics.median(encode_ms or [0.0]),
            "write": statistics.median(write_ms or [0.0]), "jpeg_kb": written[1] /
            max(1, written[0]) / 1e3}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="seconds per run")
    ap.add_argument("--runs", type=int, default=3, help="runs per case; the best is printed")
    ap.add_argument("--quality", type=int, default=90, help="JPEG quality")
    args = ap.parse_args(argv)
    clock = SystemClock()
    with tempfile.TemporaryDirectory() as tmp:
        video = Path(tmp) / "clip.avi"
        write_video(video, int(30 * args.seconds) + 30)
        cases = [
            ("pattern@30", lambda: PatternSource(clock, width=W, height=H, fps=30.0)),
            ("file@30", lambda: VideoCaptureSource(str(video), clock, rate=1.0,
                                                   stale_check="none")),
            ("pattern, unpaced", lambda: PatternSource(clock, width=W, height=H, fps=0)),
            ("file, unpaced", lambda: VideoCaptureSource(str(video), clock, rate=0.0,
                                                         stale_check="none")),
        ]
        load = os.getloadavg()
        print(f"camera pipeline {W}x{H}, JPEG q{args.quality} -> MCAP, {args.seconds:g} s per "
              f"run, best of N={args.runs}; {os.cpu_count()} cores, load average "
              f"{load[0]:.1f} {load[1]:.1f} {load[2]:.1f}, OpenCV {cv2.__version__} "
              f"({cv2.getNumThreads()} threads)")
        print(f"{'source':<18}{'frames/s':>9}{'dropped':>9}{'MB/s':>7}{'JPEG kB':>9}"
              f"{'read ms':>9}{'encode ms':>11}{'write ms':>10}")
        for name, make in cases:
            best: dict[str, Any] | None = None
            for _ in range(args.runs):
                result = run(make(), args.seconds, args.quality, Path(tmp) / "cam.mcap")
                if best is None or result["frames"] > best["frames"]:
                    best = result
            assert best is not None
            print(f"{name:<18}{best['fps']:>9.1f}{best['dropped']:>9d}{best['mb_s']:>7.2f}"
                  f"{best['jpeg_kb']:>9.1f}{best['read']:>9.2f}{best['encode']:>11.2f}"
                  f"{best['write']:>10.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
