"""Wheel frames from a user's own DBC: a signal mapping plus a cantools decoder.

Public API (stable)::

    WheelSignalMapping(message, left_signal, right_signal, kind, tick_modulus=65536,
                       speed_scale_mps=1.0, counter_signal=None, counter_modulus=16,
                       checksum_signal=None, checksum_algorithm=None,
                       time_signal=None, time_modulus_ms=65536)
    WheelSignalMapping.from_config(config: Mapping[str, Any]) -> WheelSignalMapping
    DbcWheelDecoder(dbc: str | Path | cantools Database, mapping)   # a WheelFrameDecoder
        .decode(msg: can.Message) -> WheelSample | None
        .checksum_ok(msg) -> bool

Config keys (TOML/JSON)::

    dbc = "honda_wheel_speeds_subset.dbc"
    message = "WHEEL_SPEEDS"            # name in the DBC
    left_signal = "WHEEL_SPEED_RL"
    right_signal = "WHEEL_SPEED_RR"
    kind = "speed"                      # "ticks" (counters) or "speed"
    speed_unit = "km/h"                 # m/s | km/h | kph | mph, or speed_scale_mps = <float>
    tick_modulus = 65536                # kind = "ticks": counter wrap
    counter_signal = "COUNTER"          # optional; counter_modulus default 2**bit length
    checksum_signal = "CHECKSUM"        # optional
    checksum_algorithm = "honda"        # "sum8" | "honda"
    time_signal = "BOARD_TIME_MS"       # optional sender clock in ms; time_modulus_ms

Checksums are computed over the payload with the checksum signal's bits zeroed (from the DBC
layout), see :mod:`drivers.checksums`. Signal values are read raw-scaled by cantools (DBC factor
and offset applied), then multiplied by ``speed_scale_mps`` for ``kind="speed"``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from drivers.checksums import CHECKSUM_ALGORITHMS
from drivers.dbc import (
    DbcLoadError,
    MessageDecoder,
    bit_positions,
    load_dbc,
    mapped_signals_problem,
)
from drivers.encoders.samples import WheelKind, WheelSample
from drivers.errors import ChecksumError, ConfigError, DecodeError
from drivers.transport import can_timestamp_ns
from hil_base.checks import Integer, Real, Text, check_fields, rule

#: unit name -> metres per second per unit
SPEED_UNITS_MPS: dict[str, float] = {
    "m/s": 1.0,
    "km/h": 1.0 / 3.6,
    "kph": 1.0 / 3.6,
    "mph": 0.44704,  # international mile / h, exact
}


_MAPPING_KEYS = frozenset({
    "message", "left_signal", "right_signal", "kind", "tick_modulus", "speed_unit",
    "speed_scale_mps", "counter_signal", "counter_modulus", "checksum_signal",
    "checksum_algorithm", "time_signal", "time_modulus_ms",
})


@dataclass(frozen=True, slots=True)
class WheelSignalMapping:
    """Which signals of which DBC message carry the left/right wheel, and how."""

    message: str = rule(Text())
    left_signal: str = rule(Text())
    right_signal: str = rule(Text())
    kind: WheelKind = rule(Text(choices=("ticks", "speed")))
    tick_modulus: int = rule(Integer("ticks", ge=2), 65536)
    #: m/s per unit of the speed signals (after the DBC's own factor); signs: the geometry's
    speed_scale_mps: float = rule(Real("m/s per unit", gt=0), 1.0)
    counter_signal: str | None = rule(Text(optional=True), None)
    counter_modulus: int | None = rule(Integer(ge=2, optional=True), None)
    checksum_signal: str | None = rule(Text(optional=True), None)
    checksum_algorithm: str | None = rule(
        Text(choices=tuple(sorted(CHECKSUM_ALGORITHMS)), optional=True), None)
    time_signal: str | None = rule(Text(optional=True), None)
    time_modulus_ms: int = rule(Integer("ms", ge=2), 65536)

    def __post_init__(self) -> None:
        check_fields(self, ConfigError, "wheel mapping")
        if (self.checksum_signal is None) != (self.checksum_algorithm is None):
            raise ConfigError("checksum_signal and checksum_algorithm go together")

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> WheelSignalMapping:
        """Build from a config table (keys in the module docstring); unknown keys refused."""
        unknown = set(config) - _MAPPING_KEYS
        if unknown:
            raise ConfigError(f"wheel mapping: unknown keys {sorted(unknown)}")
        for key in ("message", "left_signal", "right_signal"):
            if key not in config:
                raise ConfigError(f"wheel mapping: missing key {key!r}")
        scale = config.get("speed_scale_mps", 1.0)
        if "speed_unit" in config:
            unit = config["speed_unit"]
            if unit not in SPEED_UNITS_MPS:
                raise ConfigError(
                    f"wheel mapping: speed_unit must be one of {sorted(SPEED_UNITS_MPS)}, got "
                    f"{unit!r}"
                )
            try:
                scale = SPEED_UNITS_MPS[unit] * Real("m/s per unit", gt=0).check(scale)
            except ValueError as exc:
                raise ConfigError(f"wheel mapping: speed_scale_mps must be {exc}, got "
                                  f"{scale!r}") from None
        return cls(
            message=config["message"],
            left_signal=config["left_signal"],
            right_signal=config["right_signal"],
            kind=config.get("kind", "ticks"),
            tick_modulus=config.get("tick_modulus", 65536),
            speed_scale_mps=scale,
            counter_signal=config.get("counter_signal"),
            counter_modulus=config.get("counter_modulus"),
            checksum_signal=config.get("checksum_signal"),
            checksum_algorithm=config.get("checksum_algorithm"),
            time_signal=config.get("time_signal"),
            time_modulus_ms=config.get("time_modulus_ms", 65536),
        )


def _load_db(dbc: Any) -> tuple[Any, tuple[str, ...]]:
    """(database, what was relaxed to load it: :func:`drivers.dbc.load_dbc`)."""
    if isinstance(dbc, str | Path):
        try:
            loaded = load_dbc(dbc)
        except DbcLoadError as exc:
            raise ConfigError(str(exc)) from exc
        return loaded.db, loaded.notes
    return dbc, ()


class DbcWheelDecoder:
    """A :class:`~drivers.encoders.samples.WheelFrameDecoder` for a mapped message of a DBC."""

    def __init__(self, dbc: str | Path | Any, mapping: WheelSignalMapping) -> None:
        self.mapping = mapping
        self.db, self.dbc_notes = _load_db(dbc)
        try:
            self.message = self.db.get_message_by_name(mapping.message)
        except KeyError as exc:
            raise ConfigError(f"DBC has no message {mapping.message!r}") from exc
        names = {s.name: s for s in self.message.signals}
        wanted = [mapping.left_signal, mapping.right_signal, mapping.counter_signal,
                  mapping.checksum_signal, mapping.time_signal]
        for name in wanted:
            if name is not None and name not in names:
                raise ConfigError(f"DBC message {mapping.message} has no signal {name!r}")
        #: cantools' decode, or signal by signal where other signals of the message overlap
        self._signals = MessageDecoder(self.message, decode_choices=False)
        problem = mapped_signals_problem(self.message, [n for n in wanted if n is not None])
        if problem is not None:
            raise ConfigError(f"DBC message {mapping.message}: {problem}")
        #: mapped signals that only some frames hold (their multiplexer's values)
        self._muxed = tuple(n for n in wanted if n is not None and names[n].multiplexer_ids)
        pages = [{(names[n].multiplexer_signal, v) for v in names[n].multiplexer_ids}
                 for n in self._muxed]
        if pages and not set.intersection(*pages):
            raise ConfigError(f"DBC message {mapping.message}: signals {', '.join(self._muxed)} "
                              "are never in one frame (other multiplexer values)")
        self.frame_id: int = self.message.frame_id
        self.extended: bool = bool(self.message.is_extended_frame)
        self.length: int = self.message.length
        self._counter_modulus = mapping.counter_modulus or (
            1 << names[mapping.counter_signal].length if mapping.counter_signal else 16
        )
        self._checksum_fn = (CHECKSUM_ALGORITHMS[mapping.checksum_algorithm]
                             if mapping.checksum_algorithm else None)
        self._checksum_mask = bytearray([0xFF] * self.length)
        if mapping.checksum_signal:
            for bit in bit_positions(names[mapping.checksum_signal]):
                self._checksum_mask[bit // 8] &= ~(1 << (bit % 8)) & 0xFF
        self.kind: WheelKind = mapping.kind

    @property
    def arbitration_ids(self) -> frozenset[int]:
        return frozenset({self.frame_id})

    def _checksum(self, data: bytes) -> int:
        assert self._checksum_fn is not None
        zeroed = bytes(b & m for b, m in zip(data, self._checksum_mask))
        return self._checksum_fn(self.frame_id, zeroed, self.extended)

    def checksum_ok(self, msg: can.Message) -> bool:
        """Whether ``msg``'s checksum signal matches (True when no checksum is mapped)."""
        try:
            self.decode(msg)
        except ChecksumError:
            return False
        return True

    def encode(self, left: float, right: float, *, counter: int = 0, time_ms: int = 0,
               timestamp: float = 0.0, extra: Mapping[str, float] | None = None) -> can.Message:
        """A frame for this mapping (tests, simulators); fills checksum if mapped.

        ``left``/``right`` are in signal units (ticks, or the DBC's speed unit).
        """
        m = self.mapping
        values: dict[str, float] = {s.name: 0 for s in self.message.signals}
        values.update(extra or {})
        values[m.left_signal] = left
        values[m.right_signal] = right
        if m.counter_signal:
            values[m.counter_signal] = counter
        if m.time_signal:
            values[m.time_signal] = time_ms
        data = bytearray(self.message.encode(values, strict=False))
        if m.checksum_signal:
            values[m.checksum_signal] = self._checksum(bytes(data))
            data = bytearray(self.message.encode(values, strict=False))
        return can.Message(timestamp=timestamp, arbitration_id=self.frame_id,
                           is_extended_id=self.extended, data=bytes(data))

    def decode(self, msg: can.Message) -> WheelSample | None:
        if (msg.arbitration_id != self.frame_id or msg.is_extended_id != self.extended
                or msg.is_error_frame or msg.is_remote_frame):
            return None
        data = bytes(msg.data)
        if len(data) != self.length:
            raise DecodeError(f"{self.mapping.message} needs {self.length} bytes, got {len(data)}")
        try:
            sig = self._signals.decode(data)
        except Exception as exc:  # cantools raises several types; normalise to ours
            raise DecodeError(f"cannot decode {self.mapping.message}: {exc}") from exc
        m = self.mapping
        if self._muxed and any(n not in sig for n in self._muxed):  # another multiplexer value
            absent = ", ".join(n for n in self._muxed if n not in sig)
            raise DecodeError(f"{m.message} frame without {absent} (multiplexed)")
        if m.checksum_signal:
            expected = self._checksum(data)
            if int(sig[m.checksum_signal]) != expected:
                raise ChecksumError(f"{m.message} checksum {int(sig[m.checksum_signal])}, "
                                    f"expected {expected}")
        left, right = float(sig[m.left_signal]), float(sig[m.right_signal])
        if not (math.isfinite(left) and math.isfinite(right)):  # a float signal's NaN or inf
            raise DecodeError(f"{m.message}: wheel values {left}, {right} are not finite")
        if m.kind == "speed":
            left *= m.speed_scale_mps
            right *= m.speed_scale_mps
        else:
            left, right = int(left) % m.tick_modulus, int(right) % m.tick_modulus
        return WheelSample(
            frame_ns=can_timestamp_ns(msg), kind=m.kind, left=left, right=right,
            tick_modulus=m.tick_modulus,
            counter=int(sig[m.counter_signal]) if m.counter_signal else None,
            counter_modulus=self._counter_modulus,
            device_time_ms=int(sig[m.time_signal]) if m.time_signal else None,
            device_time_modulus_ms=m.time_modulus_ms, arbitration_id=self.frame_id,
        )
