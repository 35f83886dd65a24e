"""Scaling of `hil batch info` with Dask workers: the same batch on 1 and 2 worker processes.

    .venv/bin/python benchmarks/bench_batch.py [--logs 40] [--frames 100000] [--repeat 3]

Writes, in a temporary directory, LOGS copies of one log of FRAMES random CAN frames (about
3 MB at 100000), starts one LocalCluster per worker count (processes, one thread each; start-up
timed apart) and times the whole `info` batch (`hil.batch.run_batch`, force: every log read
again) in this process, on 1 and on 2 workers, in interleaved rounds (all three see the same
background load), best of N. Prints logs/s and MB/s, the throughput ratio 2:1 with the
in-process run (no Dask) as the baseline, the CPU the workers got in one more run (cores busy =
their CPU seconds / wall seconds, of 1 or 2 possible: on a loaded machine 2 workers get less
than 2), and each worker's peak RSS, also after one log BIG_FACTOR times larger (a log is
streamed, never held whole: the peak does not grow with it). The files sit in the page cache:
this measures the CPU side, not the disk.
"""

from __future__ import annotations

import contextlib
import logging
import random
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

from _bench import interleaved_best, parser

T0 = 1_700_000_000_000_000_000


def write_log(path: Path, frames: int) -> None:
    from logs import Recorder
    from logs.schemas import CanFrame

    rng = random.Random(0)
    with Recorder(path, mode="offline") as rec:
        for i in range(frames):
            t = T0 + i * 1_000_000
            rec.write("/can/rx", CanFrame(0x100 + i % 16, rng.randbytes(8), dlc=8,
                                          channel="can0", stamp_ns=t), log_time_ns=t)


def build_logs(d: Path, n_logs: int, frames: int) -> list[Path]:
    first = d / "log_000.mcap"
    write_log(first, frames)
    paths = [first]
    for k in range(1, n_logs):
        paths.append(d / f"log_{k:03d}.mcap")
        shutil.copyfile(first, paths[-1])
    return paths


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main() -> None:
    p = parser(__doc__, repeat=3)
    p.add_argument("--logs", type=int, default=40, help="logs in the batch (default 40)")
    p.add_argument("--frames", type=int, default=100_000,
                   help="CAN frames per log (default 100000, about 3 MB)")
    p.add_argument("--big-factor", type=int, default=10,
                   help="the memory figure: one log this many times larger (default 10)")
    args = p.parse_args()

    from distributed import Client, LocalCluster

    from hil import batch

    logging.getLogger("distributed").setLevel(logging.CRITICAL)  # closed heartbeats at exit
    quiet = lambda items, total: items  # noqa: E731 (no progress bar in the figures)
    with tempfile.TemporaryDirectory(prefix="bench_batch_") as tmp:
        root = Path(tmp)
        logs_dir = root / "logs"
        logs_dir.mkdir()
        paths = build_logs(logs_dir, args.logs, args.frames)
        total_mb = sum(q.stat().st_size for q in paths) / 1e6
        print(f"{len(paths)} logs of {paths[0].stat().st_size / 1e6:.2f} MB "
              f"({args.frames} CAN frames each), {total_mb:.1f} MB; best of {args.repeat}")

        def once(**kw: object) -> None:
            rep = batch.run_batch("info", [str(logs_dir)], root / "out", force=True,
                                  progress=quiet, **kw)  # type: ignore[arg-type]
            assert rep.counts[batch.OK] == len(paths), rep.counts

        with contextlib.ExitStack() as stack:
            clusters = {}
            for n in (1, 2):
                t0 = time.perf_counter()
                clusters[n] = stack.enter_context(LocalCluster(
                    n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                    silence_logs=logging.CRITICAL))
                print(f"  LocalCluster of {n}: start-up {time.perf_counter() - t0:.1f} s "
                      "(not in the figures)")
            # interleaved rounds: every configuration sees the same background load
            results = interleaved_best({
                "in process": lambda: once(workers=0),
                "1 worker(s)": lambda: once(scheduler=clusters[1].scheduler_address),
                "2 worker(s)": lambda: once(scheduler=clusters[2].scheduler_address),
            }, args.repeat)
            rss: dict[str, list[float]] = {}
            cores: dict[str, float] = {}
            for n, cluster in clusters.items():  # one more run: the CPU the workers got
                with Client(cluster) as client:
                    cpu0 = sum(client.run(time.process_time).values())
                    t0 = time.perf_counter()
                    once(scheduler=cluster.scheduler_address)
                    wall = time.perf_counter() - t0
                    cpu = sum(client.run(time.process_time).values()) - cpu0
                    cores[f"{n} worker(s)"] = cpu / wall
                    rss[f"{n} worker(s)"] = sorted(client.run(_peak_rss_mb).values())
        for name, secs in results.items():
            extra = ""
            if name in rss:
                extra = (f"; workers busy {cores[name]:.2f} cores; peak RSS "
                         + ", ".join(f"{v:.0f}" for v in rss[name]) + " MB")
            print(f"  {name:<12} {secs:6.2f} s  {len(paths) / secs:6.1f} logs/s  "
                  f"{total_mb / secs:6.1f} MB/s{extra}")
        big_dir = root / "big"
        big_dir.mkdir()
        write_log(big_dir / "big.mcap", args.frames * args.big_factor)
        big_mb = (big_dir / "big.mcap").stat().st_size / 1e6
        worst = 0.0
        for _ in range(2):  # worst of 2, each on a fresh worker
            with LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                              dashboard_address=":0", silence_logs=logging.CRITICAL) as cluster, \
                    Client(cluster) as client:
                batch.run_batch("info", [str(big_dir)], root / "out_big", force=True,
                                progress=quiet, scheduler=cluster.scheduler_address)
                worst = max(worst, *client.run(_peak_rss_mb).values())
        print(f"  memory: a worker's peak RSS after one {big_mb:.0f} MB log: {worst:.0f} MB "
              f"(worst of 2; after the {paths[0].stat().st_size / 1e6:.1f} MB logs: "
              f"{max(rss['1 worker(s)']):.0f} MB)")
        ratio = results["1 worker(s)"] / results["2 worker(s)"]
        print(f"throughput ratio 2 workers : 1 worker = {ratio:.2f} "
              f"(in process : 1 worker = {results['1 worker(s)'] / results['in process']:.2f})")
        sys.stdout.flush()


if __name__ == "__main__":
    main()
