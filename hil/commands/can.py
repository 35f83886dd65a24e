"""``hil can decode`` and ``hil can convert``: CAN logs in any python-can format or MCAP.

A log without frames (an empty file, or a header only) is a one-line warning: ``decode``
prints its summary, ``convert`` writes no output file; both exit 0. A non-empty text file in
which python-can finds no frame is not a log of that format: an error (exit 2).
"""

from __future__ import annotations

import argparse
import json
import sys

from hil.argtypes import non_negative_int
from hil.outputs import add_force_argument, atomic_output, check_output

TZ_HELP = ("time zone of an .asc log's header date (IANA name; default UTC, as python-can "
           "reads .blf and .trc start times)")


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("can", help="decode and convert CAN logs (python-can formats, .mcap)")
    can_sub = p.add_subparsers(dest="can_command", metavar="CAN_COMMAND", required=True)

    d = can_sub.add_parser("decode", help="print the DBC signals of every frame of a log",
                           description="Print the DBC signals of every frame of a log. The "
                           "summary on stderr counts frames not in the DBC and, per message "
                           "id, frames the DBC cannot decode with the reason.")
    d.add_argument("log", help="CAN log: .mcap, .log (candump -L), .asc, .blf, .csv, .trc, ...")
    d.add_argument("--dbc", required=True,
                   help="DBC file (loaded as the drivers load it: overlapping signals refused)")
    d.add_argument("--messages", nargs="+", metavar="NAME_OR_ID",
                   help="only these messages (names, or ids such as 0x1D0)")
    d.add_argument("--json", action="store_true", help="one JSON object per line")
    d.add_argument("--limit", type=non_negative_int, default=None, metavar="N",
                   help="print at most N decoded frames (the summary still counts all)")
    d.add_argument("--tz", default="UTC", metavar="ZONE", help=TZ_HELP)
    d.set_defaults(func=run_decode)

    c = can_sub.add_parser("convert", help="convert a CAN log between formats (.mcap too)")
    c.add_argument("input", help="input log")
    c.add_argument("output", help="output log (format from the suffix)")
    c.add_argument("--tz", default="UTC", metavar="ZONE", help=TZ_HELP)
    add_force_argument(c)
    c.set_defaults(func=run_convert)


def _skipped_note(skipped: list[str], times: str = "") -> str:
    note = f"; {times}" if times else ""
    if not skipped:
        return note
    return note + f"; python-can skipped {len(skipped)} unreadable lines (first: {skipped[0]})"


def run_decode(args: argparse.Namespace) -> int:
    from hil_mocks import can_tools
    from hil_mocks.errors import EmptyCanLogError

    can_tools.check_zone(args.tz)
    dbc_notes: list[str] = []
    db = can_tools.load_dbc(args.dbc, dbc_notes)
    for note in dbc_notes:
        print(f"hil can decode: note: {args.dbc}: {note}", file=sys.stderr)
    only = can_tools.select_messages(db, args.messages)
    report = can_tools.DecodeReport()
    stats = can_tools.ReadStats()
    shown = 0
    empty: EmptyCanLogError | None = None
    frames = can_tools.decode_frames(can_tools.read_log(args.log, stats, tz=args.tz), db,
                                     only, report)
    try:
        for frame in frames:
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
    except EmptyCanLogError as exc:
        empty = exc
    unknown = sum(report.unknown_id.values())
    bad = sum(report.undecodable.values())
    summary = (f"hil can decode: {report.frames} frames, {report.decoded} decoded, "
               f"{report.filtered_out} filtered out, {unknown} not in the DBC "
               f"({len(report.unknown_id)} ids), {bad} undecodable"
               + _skipped_note(stats.skipped, stats.times))
    sys.stdout.flush()
    if empty is not None:
        print(f"hil can decode: warning: {empty}", file=sys.stderr)
    print(summary, file=sys.stderr)
    for line in can_tools.undecodable_lines(report):
        print(f"hil can decode: {line}", file=sys.stderr)
    return 0


def run_convert(args: argparse.Namespace) -> int:
    from hil_mocks import can_tools
    from hil_mocks.errors import EmptyCanLogError

    check_output(args.output, force=args.force, inputs=[args.input])
    can_tools.check_output_format(args.output)
    can_tools.check_zone(args.tz)
    stats = can_tools.ReadStats()
    try:
        with atomic_output(args.output, force=args.force, inputs=[args.input]) as tmp:
            report = can_tools.convert_log(args.input, tmp, stats, tz=args.tz)
    except EmptyCanLogError as exc:
        print(f"hil can convert: warning: {exc}; {args.output} not written", file=sys.stderr)
        return 0
    print(f"hil can convert: {args.input} -> {args.output}: {report.frames_in} frames read, "
          f"{report.frames_out} written" + _skipped_note(stats.skipped, stats.times))
    if report.not_written:
        why = ", ".join(f"{n} ({reason})" for reason, n in report.not_written.most_common())
        print(f"hil can convert: warning: {sum(report.not_written.values())} frames not "
              f"written, the output format cannot hold them: {why}", file=sys.stderr)
    return 0
