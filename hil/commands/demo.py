"""``hil demo``: the main job on built-in data (grows as the stack grows)."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("demo", help="run the main job on built-in data")
    p.add_argument("-o", "--out", default="out/demo", help="output directory")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    print("hil demo: nothing wired yet")
    return 0
