"""Compare two SLAM outputs (``hil replay`` OUT.mcap files) message by message.

    .venv/bin/python benchmarks/compare_slam_outputs.py A.mcap B.mcap [--tol 1e-9]

Per topic: the message counts, then each pair of messages in log-time order: the same log time,
publish time and schema, and either the same bytes or, decoded (``hil.*`` dataclasses,
protobuf messages as dicts), the same fields with every float within ``--tol`` (absolute, or
relative to the larger magnitude above 1). Prints one line per topic and a summary; exits 1 when
anything differs (the first differences of each topic are printed), 0 when all are equal.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any


def plain(value: Any) -> Any:
    """A decoded message as nested dicts, lists and scalars."""
    from google.protobuf.json_format import MessageToDict
    from google.protobuf.message import Message

    if isinstance(value, Message):
        return MessageToDict(value, preserving_proto_field_name=True,
                             always_print_fields_with_no_presence=True)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [plain(v) for v in value]
    return value


def differences(a: Any, b: Any, tol: float, where: str = "") -> list[str]:
    """Where ``a`` and ``b`` differ (floats within ``tol``)."""
    if isinstance(a, bool) or isinstance(b, bool):
        return [] if a == b else [f"{where}: {a!r} != {b!r}"]
    if isinstance(a, int | float) and isinstance(b, int | float):
        if isinstance(a, int) and isinstance(b, int):
            return [] if a == b else [f"{where}: {a} != {b}"]
        fa, fb = float(a), float(b)
        if math.isnan(fa) and math.isnan(fb):
            return []
        if fa == fb or abs(fa - fb) <= tol * max(1.0, abs(fa), abs(fb)):
            return []
        return [f"{where}: {fa!r} != {fb!r} (diff {fa - fb:.3g})"]
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            return [f"{where}: keys {sorted(a)} != {sorted(b)}"]
        return [d for k in a for d in differences(a[k], b[k], tol, f"{where}.{k}")]
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{where}: {len(a)} items != {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in
                differences(x, y, tol, f"{where}[{i}]")]
    return [] if a == b else [f"{where}: {a!r} != {b!r}"[:300]]


def by_topic(path: Path) -> dict[str, list[Any]]:
    from logs import read_messages

    out: dict[str, list[Any]] = defaultdict(list)
    with read_messages([path]) as stream:
        for rec in stream:
            out[rec.topic].append(rec)
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    p.add_argument("a", type=Path)
    p.add_argument("b", type=Path)
    p.add_argument("--tol", type=float, default=1e-9)
    p.add_argument("--show", type=int, default=3, help="differences shown per topic")
    args = p.parse_args()
    ta, tb = by_topic(args.a), by_topic(args.b)
    bad = 0
    worst = 0.0
    for topic in sorted(set(ta) | set(tb)):
        ra, rb = ta.get(topic, []), tb.get(topic, [])
        if len(ra) != len(rb):
            print(f"{topic}: {len(ra)} messages != {len(rb)}")
            bad += 1
            continue
        same_bytes = diff_msgs = 0
        shown: list[str] = []
        for x, y in zip(ra, rb):
            head = [(x.log_time_ns, x.publish_time_ns, x.schema_name),
                    (y.log_time_ns, y.publish_time_ns, y.schema_name)]
            if head[0] != head[1]:
                diff_msgs += 1
                shown.append(f"header {head[0]} != {head[1]}")
                continue
            if x.data == y.data:
                same_bytes += 1
                continue
            d = differences(plain(x.decode()), plain(y.decode()), args.tol)
            for line in d:  # the largest float difference seen
                if "(diff " in line:
                    worst = max(worst, abs(float(line.rsplit("(diff ", 1)[1][:-1])))
            if d:
                diff_msgs += 1
                shown += [f"@{x.log_time_ns}{line}" for line in d]
        status = "equal" if diff_msgs == 0 else f"{diff_msgs} DIFFER"
        print(f"{topic}: {len(ra)} messages, {same_bytes} byte-identical, {status}")
        for line in shown[:args.show]:
            print(f"    {line}")
        bad += diff_msgs > 0
    print(f"{'EQUAL' if bad == 0 else 'DIFFERENT'}: {len(set(ta) | set(tb))} topics, "
          f"{sum(len(v) for v in ta.values())} messages; {bad} topics differ")
    return 0 if bad == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
