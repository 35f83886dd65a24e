"""PTZ command-to-completion latency against the simulator, over a real pty and real UDP.

Run: .venv/bin/python benchmarks/bench_ptz.py [--commands 200] [--runs 5] [--skip-session]

The simulator serves in its thread on the host's monotonic clock; the host side is the
driver's sans-IO state machine (``ViscaSerialSession`` on the pty through
``drivers.transport.open_serial``, ``ViscaIpSession`` on a UDP socket) in a select() loop.
Latency = wall time from ``submit`` to the state machine's ``Completed`` (VISCA, a preset set:
it completes without motion, so only the protocol is timed) or ``Answered`` (Pelco-D position
query). Two simulator timings, same run:

- ``realistic``: the simulator's defaults (5 ms to ACK, 5 ms to completion, 8 ms to an inquiry
  answer, and on the pty each message's wire time at 9600 baud, 10 bits a byte);
- ``zero``: every latency 0 and no wire time: what the stack itself costs (kernel pty or UDP,
  the simulator thread, framing and the state machine).

``floor`` is what the realistic timing alone adds up to; ``excess`` = p50 - floor, which is
close to the zero-latency p50 when the stack cost simply adds. Figures: p50, p99 over
``--commands`` commands, from the best of ``--runs`` runs (best = lowest p50; N printed).

Second table, the driver (``drivers.ptz.driver.PtzDriver``) with its I/O thread, the port
opened tapped as ``hil record`` does, on the host's clock: latency = wall time from calling
the blocking ``preset("set", 1)`` (VISCA) or ``query()`` (Pelco-D: the three position queries)
to its return, position polling off; ``vs session`` = driver p50 - the state machine's p50 of
the same case measured in this run (what the thread, locks and event hand-off cost).
"""

from __future__ import annotations

import argparse
import select
import socket
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from drivers.ptz.driver import PtzDriver, PtzDriverConfig
from drivers.ptz.pelco import PelcoAxis, PelcoQuery
from drivers.ptz.pelco_session import PelcoSession
from drivers.ptz.session import Answered, Completed, Failed, Send
from drivers.ptz.udp import open_udp
from drivers.ptz.visca import Preset, PresetAction
from drivers.ptz.visca_session import ViscaIpSession, ViscaSerialSession
from drivers.transport import open_serial
from hil_base.clock import SystemClock
from hil_mocks.sim.ptz import PtzPtySim, PtzSimConfig, ViscaUdpSim
from hil_mocks.sim.ptz_devices import PtzTiming

REALISTIC = PtzTiming()
ZERO = PtzTiming(ack_latency_ms=0, inquiry_latency_ms=0, completion_latency_ms=0, baudrate=None)


def wire_ms(n_bytes: int, timing: PtzTiming) -> float:
    return timing.wire_ns(n_bytes) / 1e6


def floor_ms(kind: str, timing: PtzTiming) -> float:
    """The latency the simulator's timing alone gives (no stack cost)."""
    if kind == "pelco":  # 7-byte query in, inquiry latency, 7-byte response out
        return wire_ms(7, timing) + timing.inquiry_latency_ms + wire_ms(7, timing)
    # preset set: 7 bytes in, ACK (3 bytes) after ack latency, completion (3 bytes) after
    # the completion latency, serialised on the line
    ack_out = wire_ms(7, timing) + timing.ack_latency_ms + wire_ms(3, timing)
    completion = wire_ms(7, timing) + timing.ack_latency_ms + timing.completion_latency_ms
    return max(ack_out, completion) + wire_ms(3, timing)


class Host:
    """The driver side: a state machine and a file descriptor, in a select() loop."""

    def __init__(self, session: Any, fileno: int, read: Callable[[], bytes],
                 write: Callable[[bytes], None]) -> None:
        self.session, self.fileno, self.read, self.write = session, fileno, read, write

    def roundtrip(self, command: Any, timeout_s: float = 2.0) -> float:
        t0 = time.monotonic_ns()
        sub = self.session.submit(command, t0)
        if sub.data:
            self.write(sub.data)
        deadline = t0 + int(timeout_s * 1e9)
        while True:
            now = time.monotonic_ns()
            if now > deadline:
                raise RuntimeError(f"no completion for {command}")
            ready, _, _ = select.select([self.fileno], [], [], 0.05)
            now = time.monotonic_ns()
            events = self.session.feed(self.read(), now) if ready else []
            events += self.session.poll(now)
            for e in events:
                if isinstance(e, Send):
                    self.write(e.data)
                elif isinstance(e, Completed | Answered) and e.ticket == sub.ticket:
                    return (now - t0) / 1e6
                elif isinstance(e, Failed) and e.ticket == sub.ticket:
                    raise RuntimeError(f"{command} failed: {e.reason}")


def measure(host: Host, command: Any, n: int) -> list[float]:
    host.roundtrip(command)  # warm up
    return [host.roundtrip(command) for _ in range(n)]


def run_pty(protocol: str, timing: PtzTiming, n: int, tmp: Path) -> list[float]:
    config = PtzSimConfig(protocol=protocol, timing=timing)  # type: ignore[arg-type]
    with PtzPtySim(config, link_path=tmp / "ttyBENCH") as sim:
        sim.start()
        with open_serial(sim.path, baudrate=9600, timeout=0) as port:
            if protocol == "pelco-d":
                session: Any = PelcoSession(1)
                command: Any = PelcoQuery(1, PelcoAxis.PAN)
            else:
                session, command = ViscaSerialSession(), Preset(PresetAction.SET, 1)
            host = Host(session, port.fileno(), lambda: port.read(4096), port.write)
            return measure(host, command, n)


def run_udp(timing: PtzTiming, n: int) -> list[float]:
    config = PtzSimConfig(protocol="visca-ip", timing=timing)
    with ViscaUdpSim(config) as sim:
        sim.start()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        sock.setblocking(False)

        def read() -> bytes:  # one datagram per feed: the IP session takes one at a time
            try:
                return sock.recv(2048)
            except BlockingIOError:
                return b""

        def write(datagram: bytes) -> None:
            if datagram:
                sock.sendto(datagram, sim.address)

        host = Host(ViscaIpSession(), sock.fileno(), read, write)
        try:
            return measure(host, Preset(PresetAction.SET, 1), n)
        finally:
            sock.close()


class _NullTap:
    """A tap that only counts (the driver's port is tapped in production)."""

    def __init__(self) -> None:
        self.chunks = 0

    def on_can_frame(self, *args: Any) -> None:  # pragma: no cover - serial only
        pass

    def on_serial_chunk(self, *args: Any) -> None:
        self.chunks += 1


def run_driver(protocol: str, timing: PtzTiming, n: int, tmp: Path) -> list[float]:
    """Blocking driver calls against the simulator; ms per call."""
    config = PtzSimConfig(protocol=protocol, timing=timing)  # type: ignore[arg-type]
    tap = _NullTap()
    clock = SystemClock()
    if protocol == "visca-ip":
        sim: Any = ViscaUdpSim(config)
        host, port = sim.address
        factory: Callable[[], Any] = lambda: open_udp(f"{host}:{port}", tap=tap,  # noqa: E731
                                                      clock=clock, topic_prefix="/ptz")
    else:
        sim = PtzPtySim(config, link_path=tmp / "ttyBENCHDRV")
        factory = lambda: open_serial(sim.path, tap=tap, clock=clock,  # noqa: E731
                                      topic_prefix="/ptz", timeout=0)
    with sim:
        sim.start()
        driver = PtzDriver(None, clock, PtzDriverConfig(protocol=protocol, poll_rate_hz=0.0),
                           port_factory=factory)
        with driver:
            driver.start()
            deadline = time.monotonic() + 5
            while not driver.health().link_ready and time.monotonic() < deadline:
                time.sleep(0.005)

            def call() -> None:
                if protocol == "pelco-d":
                    driver.query()
                else:
                    driver.preset("set", 1)

            call()  # warm up
            out = []
            for _ in range(n):
                t0 = time.monotonic_ns()
                call()
                out.append((time.monotonic_ns() - t0) / 1e6)
            assert driver.health().fault_count() == 0, driver.health()
            return out


def p(values: list[float], q: float) -> float:
    return statistics.quantiles(values, n=100, method="inclusive")[int(q) - 1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--commands", type=int, default=200, help="commands per run")
    ap.add_argument("--runs", type=int, default=5, help="runs per case; the best is printed")
    ap.add_argument("--skip-session", action="store_true",
                    help="only the driver table (the session p50s are then not compared)")
    args = ap.parse_args(argv)
    cases: list[tuple[str, str, PtzTiming, Callable[[PtzTiming, int, Path], list[float]]]] = [
        ("visca / pty", "visca", REALISTIC, lambda t, n, d: run_pty("visca", t, n, d)),
        ("visca / pty", "visca", ZERO, lambda t, n, d: run_pty("visca", t, n, d)),
        ("pelco-d / pty", "pelco", REALISTIC, lambda t, n, d: run_pty("pelco-d", t, n, d)),
        ("pelco-d / pty", "pelco", ZERO, lambda t, n, d: run_pty("pelco-d", t, n, d)),
        ("visca-ip / udp", "visca", PtzTiming(baudrate=None), lambda t, n, d: run_udp(t, n)),
        ("visca-ip / udp", "visca", ZERO, lambda t, n, d: run_udp(t, n)),
    ]
    session_p50: dict[tuple[str, str], float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        if not args.skip_session:
            print(f"PTZ command-to-completion latency, {args.commands} commands per run, best "
                  f"of N={args.runs} runs (lowest p50); VISCA: preset set -> Completed, "
                  f"Pelco-D: pan query -> Answered")
            print(f"{'transport':<16}{'timing':<11}{'p50 ms':>8}{'p99 ms':>8}{'floor ms':>10}"
                  f"{'excess ms':>11}")
        for name, kind, timing, fn in [] if args.skip_session else cases:
            best: list[float] | None = None
            for _ in range(args.runs):
                values = fn(timing, args.commands, Path(tmp))
                if best is None or statistics.median(values) < statistics.median(best):
                    best = values
            assert best is not None
            label = "zero" if timing.ack_latency_ms == 0 else "realistic"
            floor = floor_ms(kind, timing)
            p50 = statistics.median(best)
            session_p50[(name.split(" /")[0], label)] = p50
            print(f"{name:<16}{label:<11}{p50:>8.2f}{p(best, 99):>8.2f}{floor:>10.2f}"
                  f"{p50 - floor:>11.2f}")
        print(f"\nPtzDriver, blocking call to its return, {args.commands} calls per run, best of "
              f"N={args.runs}; VISCA: preset(set) (completion), Pelco-D: query() (3 answers)")
        print(f"{'transport':<16}{'timing':<11}{'p50 ms':>8}{'p99 ms':>8}{'vs session':>12}")
        driver_cases = [("visca", "visca / pty", REALISTIC), ("visca", "visca / pty", ZERO),
                        ("pelco-d", "pelco-d / pty", REALISTIC),
                        ("pelco-d", "pelco-d / pty", ZERO),
                        ("visca-ip", "visca-ip / udp", PtzTiming(baudrate=None)),
                        ("visca-ip", "visca-ip / udp", ZERO)]
        for protocol, name, timing in driver_cases:
            best = None
            for _ in range(args.runs):
                values = run_driver(protocol, timing, args.commands, Path(tmp))
                if best is None or statistics.median(values) < statistics.median(best):
                    best = values
            assert best is not None
            label = "zero" if timing.ack_latency_ms == 0 else "realistic"
            p50 = statistics.median(best)
            ref = session_p50.get((protocol, label))
            # the session table times one Pelco-D query, the driver three: not comparable
            vs = "" if ref is None or protocol == "pelco-d" else f"{p50 - ref:+.2f} ms"
            print(f"{name:<16}{label:<11}{p50:>8.2f}{p(best, 99):>8.2f}{vs:>12}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
