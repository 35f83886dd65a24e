"""TUM trajectory files (the format of the TUM RGB-D benchmark, read by evo): one pose per line,
8 fields separated by one space, ``timestamp tx ty tz qx qy qz qw``, the timestamp in seconds;
lines starting with ``#`` are comments (one header line here).

:func:`poses_from_log` reads ``foxglove.PoseInFrame`` messages of a topic (``/slam/pose``,
``/groundtruth/pose``) from an MCAP log; the time is the message's ``timestamp`` (the log time
when it is unset); a pose evo could not use (non-finite, not a unit quaternion, a stamp not
after the previous one) is left out and counted. :func:`format_tum` writes the seconds with
all nine decimals of the integer nanoseconds and the numbers with Python's shortest round-trip
repr, so nothing is rounded.
"""

from __future__ import annotations

import math
import os
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

from logs import read_messages

POSE_SCHEMA = "foxglove.PoseInFrame"
HEADER = "# timestamp tx ty tz qx qy qz qw"
UNIT_TOLERANCE = 1e-6  #: |norm - 1| of a quaternion still taken as a rotation


class TumExportError(ValueError):
    """The log has nothing to export on the topic, or something else there."""


@dataclass(frozen=True)
class StampedPose:
    stamp_ns: int
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]  #: qx, qy, qz, qw


def seconds(stamp_ns: int) -> str:
    """Integer ns as seconds with nine decimals, exactly (no float in between)."""
    sign = "-" if stamp_ns < 0 else ""
    n = abs(stamp_ns)
    return f"{sign}{n // 1_000_000_000}.{n % 1_000_000_000:09d}"


def format_tum(poses: Iterable[StampedPose]) -> Iterator[str]:
    """The lines of a TUM file (with its newline), header first."""
    yield HEADER + "\n"
    for p in poses:
        numbers = (*p.position, *p.orientation)
        yield seconds(p.stamp_ns) + " " + " ".join(repr(float(v)) for v in numbers) + "\n"


def pose_problem(pose: StampedPose, last_ns: int | None) -> str | None:
    """Why evo could not use ``pose`` after one stamped ``last_ns`` (None: it can). evo's
    check wants finite numbers, unit quaternions (to 1e-6 here) and ascending stamps."""
    if not all(math.isfinite(v) for v in (*pose.position, *pose.orientation)):
        return "non-finite position or orientation"
    if abs(math.sqrt(sum(v * v for v in pose.orientation)) - 1.0) > UNIT_TOLERANCE:
        return "orientation not a unit quaternion"
    if last_ns is not None and pose.stamp_ns <= last_ns:
        return "stamp not after the previous pose"
    return None


def poses_from_log(path: str | os.PathLike[str], topic: str,
                   left_out: Counter[str] | None = None) -> Iterator[StampedPose]:
    """The ``foxglove.PoseInFrame`` messages of ``topic``, in log-time order; a pose that
    :func:`pose_problem` refuses is left out and counted in ``left_out`` by reason."""
    seen = False
    last_ns: int | None = None
    with read_messages([path], topics=[topic]) as stream:
        for record in stream:
            if record.schema_name != POSE_SCHEMA:
                raise TumExportError(f"{path}: {topic} carries {record.schema_name}, not "
                                     f"{POSE_SCHEMA}")
            msg = record.decode()
            seen = True
            t = msg.timestamp.ToNanoseconds() if msg.HasField("timestamp") else 0
            q, p = msg.pose.orientation, msg.pose.position
            pose = StampedPose(t or record.log_time_ns, (p.x, p.y, p.z), (q.x, q.y, q.z, q.w))
            why = pose_problem(pose, last_ns)
            if why is not None:
                if left_out is not None:
                    left_out[why] += 1
                continue
            last_ns = pose.stamp_ns
            yield pose
    if not seen:
        raise TumExportError(f"{path}: no messages on {topic}")
