"""Time conversions: the one place where python-can's float seconds become integer ns."""

from __future__ import annotations

import math

from logs.errors import SchemaError


def can_timestamp_to_ns(timestamp_s: float) -> int:
    """python-can ``Message.timestamp`` (float seconds since the Unix epoch) -> integer ns.

    Rounded to the nearest microsecond first: a float64 near 1.7e9 s resolves about 0.24 us,
    so digits below 1 us are noise, and every interface python-can ships stamps in us or
    coarser. ``round(t * 1e9)`` would give ns values that differ from the device's by a few ns.
    """
    if not isinstance(timestamp_s, (int, float)) or not math.isfinite(timestamp_s):
        raise SchemaError(f"CAN timestamp must be finite seconds, got {timestamp_s!r}")
    return round(timestamp_s * 1_000_000) * 1000


def ns_to_s(stamp_ns: int) -> float:
    """Integer ns -> float seconds (for display only)."""
    return stamp_ns / 1e9
