"""``hil mock ptz|rangefinder|encoders``: a device simulator to try the drivers with no hardware.

The simulator starts on a pseudo-terminal (the PTZ head with ``--protocol visca-ip``: a UDP
port on 127.0.0.1) and the path (or ``udp://host:port``) to open is the FIRST line on stdout;
then it serves until SIGINT or SIGTERM (exit 0). Notes go to stderr. Examples::

    hil mock ptz --protocol visca              # prints e.g. /tmp/hil-0/sim-.../ttyPTZ0
    hil ptz --port /tmp/hil-0/sim-.../ttyPTZ0 --protocol visca query
    hil mock ptz --protocol visca-ip --udp-port 52381 --faults no_reply_rate=0.1
    hil mock rangefinder --faults garbage_rate=0.2
    hil mock encoders                          # an SLCAN adapter: slcan:<path>@500000

``--faults KEY=VALUE``: the device's fault table (docs/mocks.md; the PTZ head's
``hil_mocks.sim.ptz_faults.PtzFaultConfig``), values in TOML syntax (``unplug=[[5,2]]``).
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import tomllib
from pathlib import Path
from types import FrameType
from typing import Any

from hil.config import ConfigFileError

PTZ_PROTOCOLS = ("pelco-d", "visca", "visca-ip")


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("mock", help="run a device simulator on a pty (or UDP) until Ctrl-C",
                       description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("device", choices=("ptz", "rangefinder", "encoders"))
    p.add_argument("--protocol", default=None,
                   help="ptz: pelco-d | visca (default) | visca-ip")
    p.add_argument("--profile", default="", help="ptz: model profile name or .toml path")
    p.add_argument("--address", type=int, default=1, help="ptz: camera address (default 1)")
    p.add_argument("--udp-port", type=int, default=0,
                   help="ptz visca-ip: UDP port (default: a free one; cameras use 52381)")
    p.add_argument("--link", default=None,
                   help="the path to create for the pty (a symlink; default: in a temp dir)")
    p.add_argument("--faults", nargs="+", default=[], metavar="KEY=VALUE",
                   help="fault injection settings (TOML values)")
    p.add_argument("--seed", type=int, default=None, help="fault injection seed")
    p.set_defaults(func=run)


def parse_faults(items: list[str], seed: int | None) -> dict[str, Any]:
    """``["no_reply_rate=0.1", "unplug=[[5, 2]]"]`` -> a faults table."""
    out: dict[str, Any] = {}
    for item in items:
        key, eq, value = item.partition("=")
        key = key.strip()
        if not eq or not key or not value.strip():
            raise ConfigFileError(f"--faults {item!r}: expected KEY=VALUE")
        try:
            out[key] = tomllib.loads(f"v = {value.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            out[key] = value.strip()  # a bare word: keep it as text, the table checks it
    if seed is not None:
        out["seed"] = seed
    return out


def _check(args: argparse.Namespace) -> None:
    """Every argument, before anything starts (one line, exit 2)."""
    if args.device == "ptz":
        protocol = args.protocol or "visca"
        if protocol not in PTZ_PROTOCOLS:
            raise ConfigFileError(f"--protocol must be one of {', '.join(PTZ_PROTOCOLS)}, "
                                  f"got {protocol!r}")
        args.protocol = protocol
        if not 0 <= args.udp_port <= 65535:
            raise ConfigFileError(f"--udp-port must be 0..65535, got {args.udp_port}")
        if args.udp_port and protocol != "visca-ip":
            raise ConfigFileError("--udp-port is for --protocol visca-ip")
    else:
        for name, given in (("--protocol", args.protocol), ("--profile", args.profile),
                            ("--udp-port", args.udp_port)):
            if given:
                raise ConfigFileError(f"{name} is for the ptz simulator, not {args.device}")
    if args.link is not None:
        link = Path(args.link)
        if link.exists() and not link.is_symlink():
            raise ConfigFileError(f"--link {link}: exists and is not a symlink")
        if not link.parent.is_dir():
            raise ConfigFileError(f"--link {link}: no directory {link.parent}")


class _Stop:
    """SIGINT/SIGTERM end the wait (and nothing else)."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signal: int | None = None

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        self.signal = signum
        self.event.set()


def _serve(target: str, hint: str, stop: _Stop) -> None:
    print(target, flush=True)
    print(f"hil mock: serving on {target}; {hint}; Ctrl-C to stop", file=sys.stderr, flush=True)
    while not stop.event.wait(0.2):
        pass


def run(args: argparse.Namespace) -> int:
    _check(args)
    faults = parse_faults(args.faults, args.seed)
    stop = _Stop()
    previous = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        if args.device == "ptz":
            _run_ptz(args, faults, stop)
        else:
            _run_rig(args, faults, stop)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    print(f"hil mock: stopped ({signal.Signals(stop.signal).name if stop.signal else 'done'})",
          file=sys.stderr)
    return 0


def _run_ptz(args: argparse.Namespace, faults: dict[str, Any], stop: _Stop) -> None:
    import shutil

    from hil_mocks.sim.ptz import PtzSimConfig, ViscaUdpSim, make_ptz_sim
    from hil_mocks.sim.rig import make_rig_dir

    table: dict[str, Any] = {"protocol": args.protocol, "profile": args.profile,
                             "address": args.address, "faults": faults}
    if args.protocol == "visca-ip":
        table["timing"] = {"baudrate": None}
    config = PtzSimConfig.from_mapping(table)
    config.load_profile()  # a bad profile is an error now
    # the per-user runtime directory of the simulators: a SIGKILLed mock's directory is
    # removed by the next simulator that starts (hil_mocks.sim.rig.clean_stale)
    tmp = make_rig_dir()
    try:
        link = args.link or str(tmp / "ttyPTZ0")
        sim = make_ptz_sim(config, link_path=link, port=args.udp_port)
        with sim:
            sim.start()
            if isinstance(sim, ViscaUdpSim):
                host, port = sim.address
                target = f"udp://{host}:{port}"
            else:
                target = sim.path
            _serve(target, f"{args.protocol} head, profile {sim.profile.name}", stop)
            if sim.error is not None:
                raise RuntimeError(f"the simulator stopped: {sim.error}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _run_rig(args: argparse.Namespace, faults: dict[str, Any], stop: _Stop) -> None:
    from hil_base.clock import SystemClock
    from hil_mocks.sim.rig import SimRig

    with SimRig({}, start_ns=SystemClock().now_ns(), encoder_backend=None) as rig:
        if args.device == "rangefinder":
            path = rig.add_rangefinder({}, faults)
            hint = "MaxBotix-style rangefinder, 9600 baud"
        else:
            rig.add_encoder_board("sim:slcan", {}, faults)
            path = rig.can_config()["channel"]
            hint = f"encoder board behind an SLCAN adapter: open slcan:{path}@500000"
        target = path
        if args.link is not None:
            link = Path(args.link)
            if link.is_symlink():
                link.unlink()
            link.symlink_to(path)
            target = str(link)
        rig.start()
        try:
            _serve(target, hint, stop)
        finally:
            if args.link is not None:
                Path(args.link).unlink(missing_ok=True)
        if rig.runner.error is not None:
            raise RuntimeError(f"the simulator stopped: {rig.runner.error}")
