"""``hil ptz``: an operator's tool for a PTZ head (or ``hil mock ptz``).

    hil ptz --port /dev/ttyUSB0 --protocol visca query
    hil ptz --port /dev/ttyUSB0 --protocol pelco-d --profile pelco-d-generic move 30 -5
    hil ptz --port 192.168.0.90 --protocol visca-ip drive --pan 10 --duration 2
    hil ptz --port udp://127.0.0.1:52381 --protocol visca-ip preset recall 3

Angles in degrees (pan positive left, tilt positive up), speeds in deg/s, zoom as a ratio
(1 = wide end). ``query`` prints ``pan_deg <p> tilt_deg <t> zoom <z>`` (``--json``: one JSON
object). Every command waits for the head's completion (VISCA) or, for a Pelco-D move, for
the polled position to arrive; ``query`` neither moves nor stops the head, every other
command sends a stop when the tool exits. Errors are one line and exit 2.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from hil.config import ConfigFileError

PROTOCOLS = ("pelco-d", "visca", "visca-ip")


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("ptz", help="move, drive, stop, home, query or preset a PTZ head",
                       description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--port", required=True,
                   help="tty path or pyserial URL; visca-ip: host[:port] or udp://host:port")
    p.add_argument("--protocol", required=True, help="pelco-d | visca | visca-ip")
    p.add_argument("--profile", default=None,
                   help="model profile name or .toml path (default: sony-evi-d70 for VISCA, "
                        "pelco-d-generic for Pelco-D)")
    p.add_argument("--address", type=int, default=1, help="camera address (default 1)")
    p.add_argument("--baudrate", type=int, default=9600, help="serial baud rate (default 9600)")
    p.add_argument("--timeout", type=float, default=None, metavar="S",
                   help="seconds to wait for the command (default: the driver's)")
    ops = p.add_subparsers(dest="ptz_command", metavar="COMMAND", required=True)

    m = ops.add_parser("move", help="move to PAN TILT (deg) [--zoom RATIO]")
    m.add_argument("pan_deg", type=float)
    m.add_argument("tilt_deg", type=float)
    m.add_argument("--zoom", type=float, default=None, help="zoom ratio (1 = wide)")
    m.add_argument("--speed", type=float, default=None, help="deg/s (default: the fastest)")

    d = ops.add_parser("drive", help="drive at --pan/--tilt deg/s for --duration s, then stop")
    d.add_argument("--pan", type=float, default=0.0, help="deg/s, positive left")
    d.add_argument("--tilt", type=float, default=0.0, help="deg/s, positive up")
    d.add_argument("--zoom", type=float, default=None, help="-1 (wide) .. 1 (tele)")
    d.add_argument("--duration", type=float, required=True, help="seconds")

    ops.add_parser("stop", help="stop pan, tilt and zoom")
    ops.add_parser("home", help="pan 0, tilt 0 (VISCA Home)")
    q = ops.add_parser("query", help="print pan, tilt (deg) and the zoom ratio")
    q.add_argument("--json", action="store_true", help="one JSON object")

    pr = ops.add_parser("preset", help="set, recall or clear a preset")
    pr.add_argument("action", choices=("set", "recall", "clear"))
    pr.add_argument("number", type=int)
    p.set_defaults(func=run)


def _finite(name: str, value: float | None, *, positive: bool = False) -> None:
    if value is None:
        return
    if not math.isfinite(value) or (positive and value <= 0):
        need = "a finite number > 0" if positive else "a finite number"
        raise ConfigFileError(f"{name} must be {need}, got {value}")


def _check(args: argparse.Namespace) -> Any:
    """Every argument (and the profile) before the port is opened; returns the config."""
    from drivers.ptz.driver import PtzDriverConfig
    from drivers.ptz.udp import parse_udp_address

    if args.protocol not in PROTOCOLS:
        raise ConfigFileError(f"--protocol must be one of {', '.join(PROTOCOLS)}, "
                              f"got {args.protocol!r}")
    _finite("--timeout", args.timeout, positive=True)
    cmd = args.ptz_command
    if cmd == "move":
        for name in ("pan_deg", "tilt_deg", "zoom", "speed"):
            _finite(name, getattr(args, name), positive=name in ("zoom", "speed"))
    elif cmd == "drive":
        _finite("--pan", args.pan)
        _finite("--tilt", args.tilt)
        _finite("--zoom", args.zoom)
        _finite("--duration", args.duration)
        if args.duration < 0:
            raise ConfigFileError(f"--duration must be >= 0, got {args.duration}")
    quiet = cmd == "query"  # a query must not move or stop the head
    config = PtzDriverConfig(protocol=args.protocol, address=args.address,
                             profile=args.profile, baudrate=args.baudrate, poll_rate_hz=0.0,
                             stop_on_open=not quiet, stop_on_shutdown=not quiet)
    profile = config.load_profile()
    if args.protocol == "visca-ip":
        parse_udp_address(args.port)
    if cmd == "move":  # a target outside the head's range is refused before opening
        profile.pan.to_units(math.radians(args.pan_deg))
        profile.tilt.to_units(math.radians(args.tilt_deg))
        if args.zoom is not None:
            profile.zoom.to_units(args.zoom)
    if cmd == "preset":
        top = 255 if args.protocol == "pelco-d" else 127
        if not 0 <= args.number <= top:
            raise ConfigFileError(f"preset number must be 0..{top}, got {args.number}")
    return config


def run(args: argparse.Namespace) -> int:
    config = _check(args)
    from drivers.ptz.driver import PtzDriver
    from drivers.ptz.udp import open_udp
    from drivers.transport import open_serial
    from hil_base.clock import SystemClock

    def open_port() -> Any:
        if args.protocol == "visca-ip":
            return open_udp(args.port)
        import hil_mocks

        hil_mocks.install_serial_handlers()
        return open_serial(args.port, baudrate=args.baudrate, timeout=0,
                           write_timeout=config.write_timeout_s)

    port = open_port()  # a missing device: TransportError, one line, exit 2
    driver = PtzDriver(port, SystemClock(), config, port_factory=open_port,
                       label=f"PTZ head on {args.port}")
    with driver:
        driver.start()
        return _command(driver, args)


def _command(driver: Any, args: argparse.Namespace) -> int:
    cmd, timeout = args.ptz_command, args.timeout
    rad = math.radians
    if cmd == "query":
        p = driver.query(timeout_s=timeout)
        pan = round(math.degrees(p.pan_rad), 4) + 0.0  # no "-0.000"
        tilt = round(math.degrees(p.tilt_rad), 4) + 0.0
        if args.json:
            print(json.dumps({"pan_deg": round(pan, 4), "tilt_deg": round(tilt, 4),
                              "zoom": round(p.zoom_ratio, 4), "pan_units": p.pan_units,
                              "tilt_units": p.tilt_units, "zoom_units": p.zoom_units,
                              "stamp_ns": p.stamp_ns}))
        else:
            print(f"pan_deg {pan:.3f} tilt_deg {tilt:.3f} zoom {p.zoom_ratio:.3f}")
        return 0
    if cmd == "move":
        speed = None if args.speed is None else rad(args.speed)
        result = driver.move_to(rad(args.pan_deg), rad(args.tilt_deg), args.zoom,
                                speed_rad_s=speed, timeout_s=timeout)
    elif cmd == "drive":
        result = driver.drive(rad(args.pan), rad(args.tilt), args.zoom,
                              duration_s=args.duration, timeout_s=timeout)
    elif cmd == "stop":
        result = driver.stop_motion(timeout_s=timeout)
    elif cmd == "home":
        result = driver.home(timeout_s=timeout)
    else:
        result = driver.preset(args.action, args.number, timeout_s=timeout)
    took_ms = (result.finished_ns - result.submitted_ns) / 1e6
    note = "" if result.confirmed else " (sent; the protocol cannot confirm it)"
    print(f"hil ptz: {result.kind} done in {took_ms:.1f} ms{note}", file=sys.stderr)
    return 0
