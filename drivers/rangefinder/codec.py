"""MaxBotix-style ASCII range frames: ``R`` + N decimal digits + CR. No I/O, no clock.

Format source: MaxBotix datasheets. HRXL-MaxSonar-WR/WRC (MB7360 family): serial output
"an ASCII capital R, followed by four ASCII character digits representing the range in
millimetres, followed by a carriage return (ASCII 13)", 9600 baud, 8N1; 300 mm is the minimum
reported range and 5000 (5 m models) or 9999 (10 m models) means no target detected.
XL-MaxSonar: R + 3 digits in centimetres; LV-MaxSonar-EZ: R + 3 digits in inches.
The RS232 output is inverted TTL on some models; that is a wiring matter, not a codec one.

Public API (stable)::

    RangeFrame(value: int, digits: int = 4)
        .encode() -> bytes                          # b"R1234\\r"
        RangeFrame.decode(data: bytes, *, digits: int | None = None) -> RangeFrame
    RangeStatus(StrEnum): ok, below_min, no_target, out_of_range, invalid
    RangefinderConfig(unit="mm", digits=4, baudrate=9600, min_range=300, max_range=4999,
                      no_target_codes=(5000, 9999), trigger_line=None, trigger_pulse_s=1e-4,
                      trigger_active_high=True)
        .classify(value: int | None) -> (range_m: float, RangeStatus)
        RangefinderConfig.from_config(config: Mapping) -> RangefinderConfig

``min_range``/``max_range``/``no_target_codes`` are in the frame's unit.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, Literal, Self

from drivers.errors import ConfigError, DecodeError

START_BYTE = b"R"
TERMINATOR = b"\r"

RangeUnit = Literal["mm", "cm", "in"]
UNIT_TO_M: dict[str, float] = {"mm": 1e-3, "cm": 1e-2, "in": 0.0254}  # inch exact


@dataclass(frozen=True, slots=True)
class RangeFrame:
    """One range reading as sent on the wire (value in the sensor's unit)."""

    value: int
    digits: int = 4

    def __post_init__(self) -> None:
        if not 1 <= self.digits <= 6:
            raise ValueError(f"digits must be 1..6, got {self.digits}")
        if not 0 <= self.value < 10**self.digits:
            raise ValueError(f"value {self.value} does not fit {self.digits} digits")

    def encode(self) -> bytes:
        return START_BYTE + f"{self.value:0{self.digits}d}".encode("ascii") + TERMINATOR

    @classmethod
    def decode(cls, data: bytes | bytearray | memoryview, *, digits: int | None = None) -> Self:
        """Decode exactly one frame ``R<digits>\\r``; anything else raises DecodeError."""
        if not isinstance(data, bytes | bytearray | memoryview):
            raise DecodeError(f"cannot decode a {type(data).__name__}")
        raw = bytes(data)
        if len(raw) < 3 or raw[:1] != START_BYTE or raw[-1:] != TERMINATOR:
            raise DecodeError(f"not an R...CR frame: {raw[:16]!r}")
        body = raw[1:-1]
        if not (body.isascii() and body.isdigit()):
            raise DecodeError(f"range frame has non-digit characters: {raw[:16]!r}")
        n = len(body)
        if digits is not None and n != digits:
            raise DecodeError(f"range frame has {n} digits, expected {digits}: {raw!r}")
        if n > 6:
            raise DecodeError(f"range frame has {n} digits (at most 6): {raw[:16]!r}")
        return cls(int(body), n)


class RangeStatus(StrEnum):
    OK = "ok"
    BELOW_MIN = "below_min"  # reading under min_range (the sensor clamps near objects)
    NO_TARGET = "no_target"  # the sensor's out-of-range code: nothing detected
    OUT_OF_RANGE = "out_of_range"  # above max_range but not a no-target code
    INVALID = "invalid"  # framed but undecodable


@dataclass(frozen=True, slots=True)
class RangefinderConfig:
    """Wire format, limits and trigger line of a MaxBotix-style sensor."""

    unit: RangeUnit = "mm"
    digits: int = 4
    baudrate: int = 9600
    min_range: int = 300  # in `unit`
    max_range: int = 4999  # in `unit`
    no_target_codes: tuple[int, ...] = (5000, 9999)  # in `unit`
    trigger_line: Literal["rts", "dtr"] | None = None
    trigger_pulse_s: float = 1e-4  # HRXL: hold pin 4 high > 20 us to range once
    trigger_active_high: bool = True

    def __post_init__(self) -> None:
        if self.unit not in UNIT_TO_M:
            raise ConfigError(f"unit must be one of {sorted(UNIT_TO_M)}, got {self.unit!r}")
        if not 1 <= self.digits <= 6:
            raise ConfigError(f"digits must be 1..6, got {self.digits}")
        if self.baudrate <= 0:
            raise ConfigError(f"baudrate must be > 0, got {self.baudrate}")
        if not 0 <= self.min_range <= self.max_range:
            raise ConfigError(f"need 0 <= min_range <= max_range, got {self.min_range}, "
                              f"{self.max_range}")
        if self.trigger_line not in (None, "rts", "dtr"):
            raise ConfigError(f"trigger_line must be 'rts', 'dtr' or none, got "
                              f"{self.trigger_line!r}")
        if self.trigger_pulse_s <= 0:
            raise ConfigError("trigger_pulse_s must be > 0")

    @property
    def frame_len(self) -> int:
        return self.digits + 2

    @property
    def metres_per_unit(self) -> float:
        return UNIT_TO_M[self.unit]

    def classify(self, value: int | None) -> tuple[float, RangeStatus]:
        """Range in metres (NaN when invalid) and its status."""
        if value is None:
            return math.nan, RangeStatus.INVALID
        range_m = value * self.metres_per_unit
        if value in self.no_target_codes:
            return range_m, RangeStatus.NO_TARGET
        if value < self.min_range:
            return range_m, RangeStatus.BELOW_MIN
        if value > self.max_range:
            return range_m, RangeStatus.OUT_OF_RANGE
        return range_m, RangeStatus.OK

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> RangefinderConfig:
        """Keys are the field names; ``no_target_codes`` may be one int or a list."""
        known = set(cls.__dataclass_fields__)
        unknown = set(config) - known - {"port", "url"}
        if unknown:
            raise ConfigError(f"rangefinder config: unknown keys {sorted(unknown)}")
        kw = {k: v for k, v in config.items() if k in known}
        codes = kw.get("no_target_codes")
        if codes is not None:
            kw["no_target_codes"] = (int(codes),) if isinstance(codes, int) else tuple(
                int(c) for c in codes)
        try:
            return cls(**kw)
        except TypeError as exc:
            raise ConfigError(f"rangefinder config: {exc}") from exc
