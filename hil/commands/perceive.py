"""``hil perceive FIELD.mcap -o DECODED.mcap``: the replay stages (:mod:`hil.pipeline.stages`)
over a field log, written with the offline recorder: ``/odometry/wheels``, ``/ptz/state``,
``/perception/landmarks``, the copied ``/groundtruth/*`` and ``/diagnostics`` (the stages'
fault counters once a second and at the end). What ``hil replay`` runs the SLAM on.

The output follows :mod:`hil.outputs`; the same input gives the same output bytes.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from hil.config import ConfigFileError
from hil.outputs import add_force_argument, atomic_output, check_output


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "perceive",
        help="replay a field log's raw topics to odometry, PTZ state and landmarks",
        description="Replay a field log (hil simulate, hil record) through the unchanged "
        "drivers on the MCAP replay backends and perception; write the decoded topics "
        "(/odometry/wheels, /ptz/state, /perception/landmarks), the truth (/groundtruth/*) "
        "and the stages' fault counters (/diagnostics). A log that already holds a decoded "
        "topic and not its raw one passes it through.")
    p.add_argument("log", help="input field log (.mcap)")
    p.add_argument("-o", "--out", required=True, help="output .mcap")
    p.add_argument("--config", default=None, metavar="FILE",
                   help="TOML overriding the log's pipeline settings: [mount], [markers], "
                   "[blobs], [ptz], [encoders] (docs/pipeline.md)")
    p.add_argument("--no-blobs", action="store_true",
                   help="markers only (no untagged-post extraction)")
    add_force_argument(p)
    p.set_defaults(func=run)


def perceive_to_mcap(log: Path, out: Path, *, overrides: dict[str, Any] | None = None,
                     blobs: bool | None = None) -> Any:
    """Run the stages over ``log`` into ``out`` (replaced); returns the :class:`FieldReplay`
    (its ``counts``, ``faults``, ``times_s``)."""
    from hil.pipeline.stages import FieldReplay
    from logs import Recorder

    replay = FieldReplay(log, overrides=overrides, blobs=False if blobs is False else None)
    meta = {"kind": "decoded", "source": log.name,
            "pipeline": replay.metadata.get("pipeline", "{}")}
    for key in ("world", "world_name", "seed"):
        if key in replay.metadata:
            meta[key] = replay.metadata[key]
    with Recorder(out, overwrite=True, mode="offline", metadata=meta) as rec:
        for m in replay.messages():
            rec.write(m.topic, m.message, log_time_ns=m.log_time_ns,
                      publish_time_ns=m.publish_time_ns)
    return replay


def run(args: argparse.Namespace) -> int:
    import tomllib

    log, out = Path(args.log), Path(args.out)
    if out.suffix.lower() != ".mcap":
        raise ConfigFileError(f"{out}: output must be a .mcap file")
    inputs: list[Path] = [log]
    overrides = None
    if args.config:
        cfg = Path(args.config)
        inputs.append(cfg)
        try:
            overrides = tomllib.loads(cfg.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise ConfigFileError(f"{cfg}: {exc}") from None
    check_output(out, force=args.force, inputs=inputs)
    from logs.reader import open_checked

    open_checked(log)  # a missing file, a directory, an empty or non-MCAP file: one line
    with atomic_output(out, force=args.force, inputs=inputs) as tmp:
        replay = perceive_to_mcap(log, tmp, overrides=overrides,
                                  blobs=False if args.no_blobs else None)
        if not replay.counts:  # the topics are there, but not one message could be read
            raise _nothing_read(log)
    c = replay.counts
    t = replay.times_s
    dur = replay.duration_s
    total = t.get("total", 0.0)
    print(f"hil perceive: {dur:.1f} s of log in {total:.1f} s "
          f"({dur / max(total, 1e-9):.1f}x real time): {c.get('/odometry/wheels', 0)} odometry, "
          f"{c.get('/ptz/state', 0)} PTZ states, {c.get('/perception/landmarks', 0)} frames "
          f"with {replay.faults.get('perception', {}).get('observations', 0)} observations")
    stages = ("odometry", "ptz", "camera_read", "jpeg_decode", "markers", "blobs",
              "robot_frame")
    print("hil perceive: time per stage (measured, not in the file): " + ", ".join(
        f"{k} {t.get(k, 0.0):.2f} s" for k in stages))
    faults = replay.fault_counts()
    print(f"hil perceive: faults {json.dumps(faults)}")
    log_state = replay.faults.get("log", {})
    if log_state.get("status") not in (None, "complete"):
        why = log_state.get("reason") or _dropped(log)
        print(f"hil perceive: the log is {log_state['status']}: {why}", file=sys.stderr)
    print(f"hil perceive: wrote {out}")
    return 0


def _read_report(log: Path) -> Any:
    """The reader's report of ``log`` read to the end (None if it gave none)."""
    from logs import read_messages

    with read_messages([log]) as stream:
        for _ in stream:
            pass
        return stream.reports[0] if stream.reports else None


def _dropped(log: Path) -> str:
    """What a damaged log lost (its report's ``reason`` is for a cut, not for dropped
    records): read again, only for this line."""
    report = _read_report(log)
    return f"{len(report.dropped)} record(s) dropped" if report is not None else "unread"


def _nothing_read(log: Path) -> Exception:
    """The error for a log whose channels name the topics to decode while none of their
    messages can be read (every chunk dropped, or channels without messages)."""
    from hil.pipeline.stages import PipelineError

    report = _read_report(log)
    if report is None or report.status == "complete":
        return PipelineError(f"{log}: nothing to decode (its channels hold no message)")
    return PipelineError(f"nothing to decode, no message could be read: "
                         f"{report.describe(hint=False)}")
