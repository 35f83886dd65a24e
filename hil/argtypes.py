"""argparse ``type=`` checkers shared by the ``hil`` commands: a bad value is a usage error
(one line, exit 2) before any work starts.

Float options accept only finite numbers (``nan`` and ``inf`` are refused) unless a command
documents a meaning for them.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


class UsageError(ValueError):
    """Arguments that are wrong together (``--end`` before ``--start``, ...): one line, exit 2."""


def int_at_least(low: int) -> Callable[[str], int]:
    """An integer ``>= low``."""

    def parse(text: str) -> int:
        try:
            value = int(text, 10)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}, got {value}")
        return value

    parse.__name__ = f"integer >= {low}"
    return parse


def finite_float(*, above: float | None = None, at_least: float | None = None,
                 at_most: float | None = None) -> Callable[[str], float]:
    """A finite float, optionally ``> above`` or ``>= at_least``, and ``<= at_most``."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
        if above is not None and not value > above:
            raise argparse.ArgumentTypeError(f"must be > {above:g}, got {value:g}")
        if at_least is not None and not value >= at_least:
            raise argparse.ArgumentTypeError(f"must be >= {at_least:g}, got {value:g}")
        if at_most is not None and not value <= at_most:
            raise argparse.ArgumentTypeError(f"must be <= {at_most:g}, got {value:g}")
        return value

    parse.__name__ = "number"
    return parse


#: the common cases
non_negative_int = int_at_least(0)
positive_int = int_at_least(1)
positive_seconds = finite_float(above=0.0)
