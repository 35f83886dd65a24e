"""Every field of every driver config dataclass is checked: type, nan/inf, range, with the key
and its unit in a one-line ConfigError."""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import math
import pkgutil
from typing import Any

import pytest

import drivers
from drivers.camera import CameraConfig
from drivers.encoders.driver import EncoderDriverConfig
from drivers.encoders.mapping import WheelSignalMapping
from drivers.encoders.odometry import DiffDriveGeometry, DiffDriveOdometry, WheelNoise
from drivers.errors import ConfigError
from drivers.lifecycle import Backoff, ReopenPolicy
from drivers.ptz.driver import PtzDriverConfig
from drivers.ptz.visca_session import ViscaSessionConfig
from drivers.rangefinder.codec import RangefinderConfig
from hil_base.checks import Real, field_rules

GEOM = DiffDriveGeometry(0.05, 0.3)
MAPPING = WheelSignalMapping("M", "L", "R", "speed")
VALID: dict[type, dict[str, Any]] = {
    EncoderDriverConfig: {"geometry": GEOM},
    DiffDriveGeometry: {"wheel_radius_m": 0.05, "track_width_m": 0.3},
    WheelNoise: {},
    WheelSignalMapping: {"message": "M", "left_signal": "L", "right_signal": "R",
                         "kind": "speed"},
    RangefinderConfig: {},
    ReopenPolicy: {},
    ViscaSessionConfig: {},
    PtzDriverConfig: {},
    CameraConfig: {},
}
# a mapping and dbc go together: give both when checking either
PAIRED = {(EncoderDriverConfig, "dbc_path"): {"mapping": MAPPING},
          (EncoderDriverConfig, "mapping"): {"dbc_path": "x.dbc"}}


def _cases() -> list[Any]:
    out = []
    for cls, base in VALID.items():
        for name, r in field_rules(cls).items():
            for value in r.invalid_examples():
                out.append(pytest.param(cls, base, name, value,
                                        id=f"{cls.__name__}.{name}={value!r}"))
    return out


def test_valid_bases_build() -> None:
    for cls, base in VALID.items():
        cls(**base)


@pytest.mark.parametrize(("cls", "base", "name", "value"), _cases())
def test_every_field_refuses_bad_values(cls: type, base: dict[str, Any], name: str,
                                        value: Any) -> None:
    kwargs = {**base, **PAIRED.get((cls, name), {}), name: value}
    with pytest.raises(ConfigError) as info:
        cls(**kwargs)
    message = str(info.value)
    assert name in message and "\n" not in message, message
    r = field_rules(cls)[name]
    if isinstance(r, Real) and r.unit:
        assert r.unit in message, message


def test_every_driver_config_dataclass_is_covered() -> None:
    """A new config dataclass in drivers/ must join VALID (and so declare a rule per field)."""
    found = set()
    for info in pkgutil.walk_packages(drivers.__path__, "drivers."):
        module = importlib.import_module(info.name)
        for _, obj in inspect.getmembers(module, dataclasses.is_dataclass):
            if inspect.isclass(obj) and obj.__module__ == info.name and (
                    obj.__name__.endswith(("Config", "Geometry", "Noise", "Mapping", "Policy"))):
                found.add(obj)
    assert found == set(VALID)


def test_ints_become_floats_and_good_values_pass() -> None:
    cfg = EncoderDriverConfig(geometry=GEOM, max_gap_s=1, reopen_initial_s=1, reopen_max_s=2)
    assert isinstance(cfg.max_gap_s, float) and cfg.max_gap_s == 1.0
    assert RangefinderConfig(no_target_codes=[5000]).no_target_codes == (5000,)


def test_from_config_reports_the_key_and_unit() -> None:
    table = {"geometry": {"wheel_radius_m": 0.05, "track_width_m": 0.3}}
    with pytest.raises(ConfigError, match=r"reopen_initial_s must be a finite number > 0 s, "
                                          r"got 0$"):
        EncoderDriverConfig.from_config({**table, "reopen_initial_s": 0})
    with pytest.raises(ConfigError, match="max_gap_s must be a finite number > 0 s, got nan"):
        EncoderDriverConfig.from_config({**table, "max_gap_s": math.nan})
    with pytest.raises(ConfigError, match="max_gap_s .* got '0.5'"):
        EncoderDriverConfig.from_config({**table, "max_gap_s": "0.5"})
    with pytest.raises(ConfigError, match="reopen_max_s must be >= reopen_initial_s"):
        EncoderDriverConfig.from_config({**table, "reopen_initial_s": 2.0, "reopen_max_s": 1.0})
    with pytest.raises(ConfigError, match=r"unknown keys \['max_gap'\]"):
        EncoderDriverConfig.from_config({**table, "max_gap": 1.0})
    with pytest.raises(ConfigError, match="wheel_radius_m must be a finite number > 0 m"):
        DiffDriveGeometry.from_config({"wheel_radius_m": -0.05, "track_width_m": 0.3})
    with pytest.raises(ConfigError, match="ticks_per_rev_left must be an integer >= 1"):
        DiffDriveGeometry.from_config({"wheel_radius_m": 0.05, "track_width_m": 0.3,
                                       "ticks_per_rev": 0})
    with pytest.raises(ConfigError, match="var_per_m must be a finite number >= 0 m"):
        DiffDriveGeometry.from_config({"wheel_radius_m": 0.05, "track_width_m": 0.3,
                                       "noise": {"var_per_m": math.inf}})
    with pytest.raises(ConfigError, match="noise must be a table"):
        DiffDriveGeometry.from_config({"wheel_radius_m": 0.05, "track_width_m": 0.3,
                                       "noise": 1e-4})
    with pytest.raises(ConfigError, match="speed_scale_mps must be"):
        WheelSignalMapping.from_config({"message": "M", "left_signal": "L",
                                        "right_signal": "R", "speed_unit": "km/h",
                                        "speed_scale_mps": "fast"})
    with pytest.raises(ConfigError, match="trigger_pulse_s must be a finite number > 0 s"):
        RangefinderConfig.from_config({"trigger_pulse_s": -1e-4})
    with pytest.raises(ConfigError, match="baudrate must be an integer >= 1 baud, got 9600.0"):
        RangefinderConfig.from_config({"baudrate": 9600.0})


def test_backoff_and_odometry_arguments_are_checked() -> None:
    with pytest.raises(ConfigError, match="initial_s must be a finite number > 0 s, got 0"):
        Backoff(0, 1.0)
    with pytest.raises(ConfigError, match="max_s must be >= initial_s"):
        Backoff(2.0, 1.0)
    with pytest.raises(ConfigError, match="factor must be a finite number >= 1"):
        Backoff(0.1, 1.0, math.nan)
    for bad in (0, -1.0, math.nan, math.inf):
        with pytest.raises(ConfigError, match="max_gap_s"):
            DiffDriveOdometry(GEOM, max_gap_s=bad)
        with pytest.raises(ConfigError, match="max_wheel_speed_mps"):
            DiffDriveOdometry(GEOM, max_wheel_speed_mps=bad)
