"""Compare two MCAP outputs message by message (e.g. ``hil replay`` or ``hil perceive`` of the
same log by two versions of the code): the same topics with the same counts, and per topic
the same messages in order (log and publish times and schema equal, every field equal, floats
within a relative and absolute tolerance, ``/diagnostics`` JSON equal but for float timings).

    .venv/bin/python benchmarks/compare_outputs.py A.mcap B.mcap [--tol 1e-9]

Prints one line per topic (count, byte-identical records, largest float difference) and
exits 1 when anything differs beyond the tolerance.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

from google.protobuf.json_format import MessageToDict

from logs import read_messages


def _plain(record: Any) -> Any:
    """A record as plain Python data (dicts, lists, numbers, strings)."""
    from mcap_protobuf.decoder import DecoderFactory

    schema = record.channel.schema
    dec = _DECODERS.get(id(schema))
    if dec is None:
        dec = DecoderFactory().decoder_for(record.message_encoding, schema)
        _DECODERS[id(schema)] = dec
    msg = dec(record.data)
    out = MessageToDict(msg, preserving_proto_field_name=True,
                        always_print_fields_with_no_presence=True)
    if record.topic == "/diagnostics" and "message" in out:
        with contextlib.suppress(ValueError):
            out["message"] = json.loads(out["message"])
    return out


_DECODERS: dict[int, Any] = {}


def _diff(a: Any, b: Any, tol: float, where: str, worst: list[float]) -> str | None:
    """The first difference of two plain values (None: equal within tol); the largest float
    difference seen goes to worst[0]."""
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            return f"{where}: keys {sorted(set(a) ^ set(b))}"
        for k in a:
            d = _diff(a[k], b[k], tol, f"{where}.{k}", worst)
            if d:
                return d
        return None
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return f"{where}: {len(a)} vs {len(b)} items"
        for i, (x, y) in enumerate(zip(a, b)):
            d = _diff(x, y, tol, f"{where}[{i}]", worst)
            if d:
                return d
        return None
    if isinstance(a, float) or isinstance(b, float):
        if not (isinstance(a, (int, float)) and isinstance(b, (int, float))):
            return f"{where}: {a!r} vs {b!r}"
        if math.isnan(a) and math.isnan(b):
            return None
        err = abs(a - b)
        worst[0] = max(worst[0], err / max(1.0, abs(a)))
        if err > tol * max(1.0, abs(a)):
            return f"{where}: {a!r} vs {b!r}"
        return None
    if a != b:
        return f"{where}: {a!r} vs {b!r}"
    return None


def compare(path_a: Path, path_b: Path, tol: float) -> bool:
    per_a: dict[str, list[Any]] = defaultdict(list)
    per_b: dict[str, list[Any]] = defaultdict(list)
    for path, per in ((path_a, per_a), (path_b, per_b)):
        with read_messages([path]) as stream:
            for rec in stream:
                per[rec.topic].append(rec)
    ok = True
    if set(per_a) != set(per_b):
        print(f"topics differ: only in A {sorted(set(per_a) - set(per_b))}, "
              f"only in B {sorted(set(per_b) - set(per_a))}")
        ok = False
    for topic in sorted(set(per_a) & set(per_b)):
        ra, rb = per_a[topic], per_b[topic]
        same_bytes = sum(1 for x, y in zip(ra, rb) if x.data == y.data)
        worst = [0.0]
        problem = None if len(ra) == len(rb) else f"{len(ra)} vs {len(rb)} messages"
        for i, (x, y) in enumerate(zip(ra, rb)):
            if problem:
                break
            if (x.log_time_ns, x.publish_time_ns) != (y.log_time_ns, y.publish_time_ns):
                problem = f"message {i}: times {x.log_time_ns}/{x.publish_time_ns} vs " \
                          f"{y.log_time_ns}/{y.publish_time_ns}"
            elif x.schema_name != y.schema_name:
                problem = f"message {i}: schema {x.schema_name} vs {y.schema_name}"
            elif x.data != y.data:
                problem = _diff(_plain(x), _plain(y), tol, f"message {i}", worst)
        status = "OK" if problem is None else f"DIFFERS ({problem})"
        print(f"{topic:32s} {len(ra):6d} messages, {same_bytes:6d} byte-identical, "
              f"largest relative float difference {worst[0]:.1e}: {status}")
        ok &= problem is None
    return ok


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    p.add_argument("a", type=Path)
    p.add_argument("b", type=Path)
    p.add_argument("--tol", type=float, default=1e-9,
                   help="float tolerance, relative above 1 and absolute below (default 1e-9)")
    args = p.parse_args()
    ok = compare(args.a, args.b, args.tol)
    print("same" if ok else "DIFFERENT")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
