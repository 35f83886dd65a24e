"""Replay throughput of the mocks against python-can's own readers, measured in the same run.

    .venv/bin/python benchmarks/bench_mocks.py [candump.log]

Prints frames/s for: the candump reader (baseline), ``can.LogReader`` on the converted ``.mcap``
and the ``mcap`` replay interface (``recv`` at rate 0), with ratios to the baseline.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import can

from hil_mocks.can_tools import convert_log

DEFAULT = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "can" / (
    "civic_19_type_r_turnonanddrive.log")


def _rate(fn: object) -> tuple[int, float]:
    t0 = time.perf_counter()
    n = fn()  # type: ignore[operator]
    return n, n / (time.perf_counter() - t0)


def main() -> None:
    src = Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT
    with tempfile.TemporaryDirectory() as tmp:
        mcap = Path(tmp) / "run.mcap"
        convert_log(src, mcap)
        n0, base = _rate(lambda: sum(1 for _ in can.LogReader(src)))
        n1, reader = _rate(lambda: sum(1 for _ in can.LogReader(mcap)))

        def replay() -> int:
            with can.Bus(interface="mcap", channel=str(mcap)) as bus:
                return sum(1 for _ in iter(lambda: bus.recv(0.0), None))

        n2, bus = _rate(replay)
    print(f"frames: {n0} (.log), {n1} (.mcap reader), {n2} (mcap bus)")
    print(f"candump LogReader (baseline): {base:12,.0f} frames/s  1.00x")
    print(f"mcap LogReader:               {reader:12,.0f} frames/s  {reader / base:.2f}x")
    print(f"mcap replay bus recv(0):      {bus:12,.0f} frames/s  {bus / base:.2f}x "
          "(includes loading the log)")


if __name__ == "__main__":
    main()
