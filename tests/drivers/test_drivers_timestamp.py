"""python-can float seconds -> integer ns: the one conversion of the stack."""

from __future__ import annotations

import can
import pytest

from drivers.errors import DecodeError
from drivers.transport import can_timestamp_ns


@pytest.mark.parametrize(
    ("seconds", "ns"),
    [
        (0.0, 0),
        (1.5, 1_500_000_000),
        (1700000000.123456, 1_700_000_000_123_456_000),
        (1700000000.1234567, 1_700_000_000_123_457_000),
        (0.000_000_4, 0),
    ],
)
def test_can_timestamp_to_ns(seconds: float, ns: int) -> None:
    assert can_timestamp_ns(can.Message(timestamp=seconds)) == ns


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_can_timestamp_rejects_non_finite(bad: object) -> None:
    with pytest.raises(DecodeError):
        can_timestamp_ns(can.Message(timestamp=bad))  # type: ignore[arg-type]
