"""``hil can decode`` and ``hil can convert``: CAN logs in any python-can format or MCAP."""

from __future__ import annotations

import argparse
import json
import sys

from hil_mocks import can_tools


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("can", help="decode and convert CAN logs (python-can formats, .mcap)")
    can_sub = p.add_subparsers(dest="can_command", metavar="CAN_COMMAND", required=True)

    d = can_sub.add_parser("decode", help="print the DBC signals of every frame of a log")
    d.add_argument("log", help="CAN log: .mcap, .log (candump -L), .asc, .blf, .csv, .trc, ...")
    d.add_argument("--dbc", required=True, help="DBC file")
    d.add_argument("--messages", nargs="+", metavar="NAME_OR_ID",
                   help="only these messages (names, or ids such as 0x1D0)")
    d.add_argument("--json", action="store_true", help="one JSON object per line")
    d.add_argument("--limit", type=int, default=None, help="stop after N decoded frames")
    d.set_defaults(func=run_decode)

    c = can_sub.add_parser("convert", help="convert a CAN log between formats (.mcap too)")
    c.add_argument("input", help="input log")
    c.add_argument("output", help="output log (format from the suffix)")
    c.set_defaults(func=run_convert)


def run_decode(args: argparse.Namespace) -> int:
    db = can_tools.load_dbc(args.dbc)
    only = can_tools.select_messages(db, args.messages)
    report = can_tools.DecodeReport()
    shown = 0
    for frame in can_tools.decode_frames(can_tools.read_log(args.log), db, only, report):
        if args.limit is not None and shown >= args.limit:
            continue  # keep counting the rest of the log
        shown += 1
        if args.json:
            print(json.dumps({
                "timestamp_s": frame.timestamp_s, "id": frame.arbitration_id,
                "name": frame.name, "channel": frame.channel, "signals": frame.signals,
            }))
        else:
            print(can_tools.format_line(frame))
    unknown = sum(report.unknown_id.values())
    bad = sum(report.undecodable.values())
    summary = (f"hil can decode: {report.frames} frames, {report.decoded} decoded, "
               f"{report.filtered_out} filtered out, {unknown} not in the DBC "
               f"({len(report.unknown_id)} ids), {bad} undecodable")
    if report.undecodable:
        ids = ", ".join(f"0x{i:X}x{n}" for i, n in sorted(report.undecodable.items()))
        summary += f" ({ids})"
    print(summary, file=sys.stderr)
    return 0


def run_convert(args: argparse.Namespace) -> int:
    report = can_tools.convert_log(args.input, args.output)
    print(f"hil can convert: {args.input} -> {args.output}: {report.frames_in} frames read, "
          f"{report.frames_out} written")
    return 0
