"""``hil camera grab``: frames from a camera (device, URL, video file, test pattern or a log)
to an MCAP log, as ``hil record`` would log them.

    hil camera grab --source 0 --frames 100 -o cam.mcap
    hil camera grab --source run.mp4 -o cam.mcap            # every frame of the file
    hil camera grab --source pattern:640x480@30 --frames 90 -o pattern.mcap
    hil camera grab --source replay:cam.mcap -o copy.mcap   # frames as logged, not re-encoded

Writes ``/camera/image`` (JPEG ``foxglove.CompressedImage``) and, with ``--calibration``
(``fx,fy,cx,cy[,k1,k2,p1,p2,k3]`` in pixels) or from a replayed log, ``/camera/calibration``.
Stops after ``--frames`` frames, ``--duration`` seconds, at the end of a file or log, or on
Ctrl-C (the log is complete). Refuses an existing output file unless ``--force``. Prints one
summary line: frames written, stale frames skipped, frames the source dropped, frames/s.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from typing import Any

from hil.config import ConfigFileError
from hil.outputs import atomic_output, check_live_output, part_path


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("camera", help="grab camera frames to MCAP")
    cam = p.add_subparsers(dest="camera_command", metavar="CAMERA_COMMAND", required=True)
    g = cam.add_parser("grab", help="frames from a source to an MCAP log", description=__doc__,
                       formatter_class=argparse.RawTextHelpFormatter)
    g.add_argument("--source", required=True,
                   help="device index or /dev/videoN, URL, video file, pattern:WxH@FPS, "
                        "replay:LOG.mcap")
    g.add_argument("--frames", type=int, default=None, help="stop after N frames")
    g.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    g.add_argument("-o", "--output", required=True, help="output .mcap file")
    g.add_argument("--force", action="store_true", help="replace the output if it exists")
    g.add_argument("--quality", type=int, default=90, help="JPEG quality 1..100 (default 90)")
    g.add_argument("--width", type=int, default=None, help="ask a device for this width")
    g.add_argument("--height", type=int, default=None, help="ask a device for this height")
    g.add_argument("--fps", type=float, default=None, help="ask a device for this frame rate")
    g.add_argument("--rate", type=float, default=0.0,
                   help="files and logs: 0 as fast as possible (default), 1 real time")
    g.add_argument("--calibration", default=None, metavar="FX,FY,CX,CY[,D...]",
                   help="intrinsics to log with the frames (pixels)")
    g.set_defaults(func=run_grab)


def _check(args: argparse.Namespace) -> Any:
    """The arguments as a ``[camera]`` table, checked (one line, exit 2) before opening."""
    from hil.devices.camera import CameraSpec

    if args.frames is not None and args.frames < 1:
        raise ConfigFileError(f"--frames must be >= 1, got {args.frames}")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise ConfigFileError(f"--duration must be a finite number > 0, got {args.duration}")
    out = Path(args.output)
    if out.suffix.lower() != ".mcap":
        raise ConfigFileError(f"{out}: output must be a .mcap file")
    if not out.parent.is_dir():
        raise ConfigFileError(f"{out.parent}: no such directory")
    if args.source.startswith("replay:") and Path(args.source[7:]).resolve() == out.resolve():
        raise ConfigFileError("the output cannot be the log being replayed")
    check_live_output(out, force=args.force, inputs=_inputs(args.source))
    table: dict[str, Any] = {"source": args.source, "quality": args.quality, "rate": args.rate}
    for key in ("width", "height", "fps"):
        if getattr(args, key) is not None:
            table[key] = getattr(args, key)
    if args.calibration is not None:
        try:
            values = [float(v) for v in args.calibration.split(",")]
        except ValueError:
            raise ConfigFileError(f"--calibration {args.calibration!r}: expected numbers "
                                  "FX,FY,CX,CY[,D...]") from None
        if len(values) < 4:
            raise ConfigFileError("--calibration needs at least FX,FY,CX,CY")
        table["calibration"] = dict(zip(("fx", "fy", "cx", "cy"), values[:4]), d=values[4:])
    return CameraSpec(table, "camera grab")


def _inputs(source: str) -> list[str]:
    """The files a source reads (a replayed log, a video file): never an output."""
    path = source[len("replay:"):] if source.startswith("replay:") else source
    return [path] if Path(path).is_file() else []


def run_grab(args: argparse.Namespace) -> int:
    spec = _check(args)
    from drivers.camera.driver import CameraDriver
    from drivers.camera.source import FrameSourceError
    from hil.devices.camera import CameraPublisher
    from hil_base.clock import SystemClock
    from logs import Recorder

    clock = SystemClock()
    out = Path(args.output)
    written = {"frames": 0}
    source = spec.open(clock)  # a missing device: one line, exit 2
    start = time.monotonic()
    inputs = _inputs(args.source)
    # written to OUT.part (a live log: what a SIGKILL leaves is recoverable), renamed at the
    # end; a grab without a frame leaves no file (and an old OUT as it was)
    with atomic_output(out, force=args.force, inputs=inputs, tmp=part_path(out)) as part:
        with Recorder(part, overwrite=True) as recorder:
            def publish(topic: str, message: Any, *, log_time_ns: int,
                        publish_time_ns: int | None = None) -> bool:
                recorder.write(topic, message, log_time_ns=log_time_ns,
                               publish_time_ns=publish_time_ns)
                if topic == "/camera/image":
                    written["frames"] += 1
                return True

            sink = CameraPublisher(publish, spec.quality)
            driver = CameraDriver(source, clock, on_event=sink.frame,
                                  on_calibration=sink.calibration, label=spec.describe())
            with driver:
                interrupted = _grab(driver, args, written, start)
                health = driver.health()
        if written["frames"] == 0:
            raise FrameSourceError("no frame came from the source")
    elapsed = max(time.monotonic() - start, 1e-9)
    n = written["frames"]
    print(f"hil camera grab: wrote {out} ({n} frames, {health.calibrations} calibrations; "
          f"{health.stale} stale skipped, {health.dropped} dropped by the source, "
          f"{health.decode_failures} undecodable; {n / elapsed:.1f} frames/s)"
          + (" - stopped by Ctrl-C, log complete" if interrupted else ""))
    return 0


def _grab(driver: Any, args: argparse.Namespace, written: dict[str, int], start: float) -> bool:
    """Poll ``driver`` until --frames, --duration, the end of the source or its loss; True when
    Ctrl-C (or SIGTERM/SIGHUP) stopped it."""
    try:
        while True:
            if args.frames is not None and written["frames"] >= args.frames:
                return False
            if args.duration is not None and time.monotonic() - start >= args.duration:
                return False
            h = driver.health()
            if h.ended:
                return False
            if not h.source_open and h.reopen_failures:  # gone and not coming back
                return False
            driver.poll(0.2)
    except KeyboardInterrupt:
        return True
