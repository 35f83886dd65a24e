"""Model profiles (unit conversion, validation with file and key) and the pointing history."""

from __future__ import annotations

import bisect
import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.errors import ConfigError
from drivers.ptz.errors import PointingUnavailableError, ProfileError, PtzRangeError
from drivers.ptz.history import Pointing, PositionHistory, PtzSample
from drivers.ptz.profiles import BUILTIN_DIR, available_profiles, load_profile, read_profile

MS = 1_000_000
D70 = load_profile("sony-evi-d70")
D30 = load_profile("sony-evi-d30")
PELCO = load_profile("pelco-d-generic")


def test_bundled_profiles_load_and_name_their_sources() -> None:
    assert set(available_profiles()) >= {"sony-evi-d70", "sony-evi-d30", "pelco-d-generic"}
    for profile in (D70, D30, PELCO):
        assert profile.sources and all(len(s) > 20 for s in profile.sources)
    assert (D70.protocol, D30.protocol, PELCO.protocol) == ("visca", "visca", "pelco-d")


@pytest.mark.parametrize(
    ("angle_deg", "pan_hex", "tilt_hex"),
    [  # Sony EVI-D70/P Technical Manual, "Pan/Tilt Position (reference values)"
        (170, "08DB", None), (150, "07DB", None), (90, "04B0", "04B0"), (30, "0190", "0190"),
        (10, "0085", "0085"), (0.075, "0001", "0001"), (0, "0000", "0000"),
        (-0.075, "FFFF", "FFFF"), (-10, "FF7B", "FF7B"), (-30, "FE70", "FE70"),
        (-90, "FB50", None), (-150, "F830", None), (-170, "F725", None),
    ],
)
def test_evi_d70_matches_the_manuals_reference_table(
    angle_deg: float, pan_hex: str | None, tilt_hex: str | None
) -> None:
    def signed(text: str) -> int:
        v = int(text, 16)
        return v - 0x10000 if v >= 0x8000 else v

    if pan_hex is not None:
        # + in the manual = pan right; SI pan is positive to the left
        units = D70.pan.to_units(math.radians(-angle_deg))
        # the manual's +150 deg row (07DB = 2011 units = 150.8 deg) disagrees with its own
        # 0.075 deg/unit and with its -150 deg row (F830 = -2000): tolerated there only
        assert abs(units - signed(pan_hex)) <= (11 if angle_deg == 150 else 0)
    if tilt_hex is not None:
        assert D70.tilt.to_units(math.radians(angle_deg)) == signed(tilt_hex)


def test_ranges_and_speeds() -> None:
    assert math.degrees(D70.pan.max_rad) == pytest.approx(170.025)
    assert math.degrees(D70.tilt.min_rad) == pytest.approx(-30.0)
    with pytest.raises(PtzRangeError, match="outside the head's range"):
        D70.tilt.to_units(math.radians(-31))
    with pytest.raises(PtzRangeError):
        D30.pan.to_units(math.radians(101))
    assert D30.pan.to_units(math.radians(-100)) == 880  # right 100 deg = 0370h
    assert D70.pan.speed_code(math.radians(100)) == 24
    assert D70.pan.speed_code(math.radians(50)) == 12
    assert D70.pan.speed_code(0.0) == 1
    assert math.degrees(D70.pan.speed_rad_s(12)) == pytest.approx(50.0)
    with pytest.raises(PtzRangeError):
        D70.pan.speed_code(math.radians(101))


def test_pelco_units_wrap_around_the_circle() -> None:
    assert PELCO.pan.to_units(math.radians(-90)) == 9000  # 90 deg right = 90.00
    assert PELCO.pan.to_units(math.radians(90)) == 27000  # 90 deg left = 270.00
    assert math.degrees(PELCO.pan.to_rad(27000)) == pytest.approx(90.0)
    assert math.degrees(PELCO.pan.to_rad(35999)) == pytest.approx(0.01)
    assert PELCO.tilt.to_units(math.radians(10)) == 35000  # up 10 deg, counts run downwards
    assert math.degrees(PELCO.tilt.to_rad(4500)) == pytest.approx(-45.0)


def test_zoom_table() -> None:
    assert D70.zoom.to_ratio(0) == 1.0 and D70.zoom.to_ratio(0x4000) == 18.0
    assert D70.zoom.to_ratio(0x2000) == pytest.approx(9.5)
    assert D70.zoom.to_units(9.5) == 0x2000
    with pytest.raises(PtzRangeError):
        D70.zoom.to_ratio(0x7AC0)  # digital zoom: not in the table
    with pytest.raises(PtzRangeError):
        D70.zoom.to_units(0.5)


@given(st.floats(-170.0, 170.0))
@settings(deadline=None)
def test_pan_round_trip_within_half_a_unit(angle_deg: float) -> None:
    for profile in (D70, PELCO):
        rad = math.radians(angle_deg)
        back = profile.pan.to_rad(profile.pan.to_units(rad))
        assert abs(math.degrees(back - rad)) <= profile.pan.degrees_per_unit / 2 + 1e-9


GOOD = (BUILTIN_DIR / "sony-evi-d70.toml").read_text()


@pytest.mark.parametrize(
    ("edit", "where"),
    [
        (("degrees_per_unit = 0.075", "degrees_per_unit = -1"), "[pan] degrees_per_unit"),
        (('positive = "right"', 'positive = "sideways"'), "[pan] positive"),
        (("min_units = -400", "min_units = 1300"), "[tilt] min_units"),
        (("speed_codes = [1, 24]", "speed_codes = [1, 200]"), "[pan] speed_codes"),
        (("table = [[0, 1.0], [16384, 18.0]]", "table = [[0, 1.0], [0, 18.0]]"), "[zoom] table"),
        (('protocol = "visca"', 'protocol = "rs485"'), "protocol"),
        (("max_units = 2267", "max_units = 2267\nmax_unit = 3"), "[pan]"),
        (("[zoom]", "[zoomm]"), "unknown keys ['zoomm']"),
        (('name = "sony-evi-d70"', "name = 3"), "name"),
    ],
)
def test_bad_profiles_name_file_and_key(tmp_path: Path, edit: tuple[str, str], where: str) -> None:
    path = tmp_path / "bad.toml"
    assert edit[0] in GOOD
    path.write_text(GOOD.replace(edit[0], edit[1], 1))
    with pytest.raises(ProfileError) as info:
        read_profile(path)
    assert str(path) in str(info.value) and where in str(info.value)
    assert isinstance(info.value, ConfigError)


def test_unreadable_and_unknown_profiles(tmp_path: Path) -> None:
    (tmp_path / "x.toml").write_text("name = [")
    with pytest.raises(ProfileError, match="not valid TOML"):
        read_profile(tmp_path / "x.toml")
    with pytest.raises(ProfileError, match="cannot read"):
        read_profile(tmp_path / "missing.toml")
    with pytest.raises(ProfileError, match="no PTZ profile named 'evi-d99'"):
        load_profile("evi-d99")


def test_a_users_profile_directory_adds_and_overrides(tmp_path: Path) -> None:
    mine = GOOD.replace('name = "sony-evi-d70"', 'name = "my-head"').replace(
        "max_speed_deg_s = 100.0", "max_speed_deg_s = 60.0")
    (tmp_path / "my-head.toml").write_text(mine)
    assert load_profile("my-head", [tmp_path]).pan.max_speed_deg_s == 60.0
    assert load_profile(tmp_path / "my-head.toml").name == "my-head"
    assert available_profiles([tmp_path])["sony-evi-d70"] == BUILTIN_DIR / "sony-evi-d70.toml"
    (tmp_path / "sony-evi-d70.toml").write_text(GOOD.replace("100.0", "99.0"))
    assert load_profile("sony-evi-d70", [tmp_path]).pan.max_speed_deg_s == 99.0


# ---------------------------------------------------------------------------- history
def _history() -> PositionHistory:
    h = PositionHistory(max_gap_ns=200 * MS, max_extrapolation_ns=50 * MS)
    for t_ms, pan, tilt, zoom in [(0, 0.0, 0.0, 1.0), (100, 0.1, -0.05, 2.0), (200, 0.3, 0.0, 2.0)]:
        assert h.add(PtzSample(t_ms * MS, pan, tilt, zoom))
    return h


def test_history_interpolates_and_extrapolates_within_limits() -> None:
    h = _history()
    p = h.at(150 * MS)
    assert (p.kind, p.pan_rad, p.tilt_rad, p.zoom_ratio) == pytest.approx(
        ("interpolated", 0.2, -0.025, 2.0))
    assert h.at(100 * MS).kind == "exact"
    e = h.at(240 * MS)
    assert e.kind == "extrapolated" and e.pan_rad == pytest.approx(0.38)
    b = h.at(-20 * MS)
    assert b.kind == "extrapolated" and b.pan_rad == pytest.approx(-0.02)
    with pytest.raises(PointingUnavailableError, match="after the last sample"):
        h.at(251 * MS)
    assert h.get(-51 * MS) is None


def test_history_gap_out_of_order_and_wrap() -> None:
    h = PositionHistory(max_gap_ns=100 * MS)
    h.add(PtzSample(0, math.radians(179), 0.0, 1.0))
    h.add(PtzSample(50 * MS, math.radians(-179), 0.0, 1.0))  # crossed +-180 deg going left
    assert math.degrees(h.at(25 * MS).pan_rad) == pytest.approx(-180.0)
    assert not h.add(PtzSample(40 * MS, 0.0, 0.0, 1.0)) and h.rejected == 1
    h.add(PtzSample(400 * MS, 0.0, 0.0, 1.0))
    with pytest.raises(PointingUnavailableError, match="350.0 ms apart"):
        h.at(300 * MS)
    with pytest.raises(PointingUnavailableError, match="no PTZ position samples"):
        PositionHistory().at(0)


def test_history_capacity_bounds_memory() -> None:
    h = PositionHistory(capacity=10, max_gap_ns=10 * MS)
    for i in range(1000):
        h.add(PtzSample(i * MS, i * 1e-3, 0.0, 1.0))
    assert len(h) <= 20
    assert h.at(995 * MS + MS // 2).pan_rad == pytest.approx(0.9955)
    assert h.get(800 * MS) is None  # forgotten


def _reference_at(h: PositionHistory, stamp_ns: int) -> Pointing:
    """``PositionHistory.at`` of 27f46b3 (it copied the last ``capacity`` samples per call),
    the reference of the in-place window."""
    samples = h._samples[-h.capacity:]
    stamps = h._stamps[-h.capacity:]
    if not samples:
        raise PointingUnavailableError("no PTZ position samples yet")
    i = bisect.bisect_left(stamps, stamp_ns)
    if i < len(stamps) and stamps[i] == stamp_ns:
        s = samples[i]
        return Pointing(stamp_ns, s.pan_rad, s.tilt_rad, s.zoom_ratio, "exact")
    if 0 < i < len(stamps):
        a, b = samples[i - 1], samples[i]
        if b.stamp_ns - a.stamp_ns > h.max_gap_ns:
            raise PointingUnavailableError("gap")
        return PositionHistory._line(a, b, stamp_ns, "interpolated")
    edge = 0 if i == 0 else len(samples) - 1
    if abs(stamp_ns - stamps[edge]) > h.max_extrapolation_ns:
        raise PointingUnavailableError("far")
    neighbour = 1 if i == 0 else len(samples) - 2
    if 0 <= neighbour < len(samples) and abs(stamps[neighbour] - stamps[edge]) <= h.max_gap_ns:
        a, b = sorted((samples[edge], samples[neighbour]), key=lambda s: s.stamp_ns)
        return PositionHistory._line(a, b, stamp_ns, "extrapolated")
    s = samples[edge]
    return Pointing(stamp_ns, s.pan_rad, s.tilt_rad, s.zoom_ratio, "extrapolated")


@settings(max_examples=300, deadline=None)
@given(steps=st.lists(st.integers(1, 300), min_size=0, max_size=40),
       capacity=st.integers(2, 6), queries=st.lists(st.integers(-400, 9000), max_size=12))
def test_at_equals_the_copying_reference(steps: list[int], capacity: int,
                                         queries: list[int]) -> None:
    """The window read in place gives what the copy of the last ``capacity`` samples gave,
    the errors included, also after trims (capacity 2..6, up to 40 samples)."""
    h = PositionHistory(capacity, max_gap_ns=150 * MS, max_extrapolation_ns=60 * MS)
    t = 0
    for k, dt in enumerate(steps):
        t += dt * MS
        h.add(PtzSample(t, 0.1 * k, -0.05 * k, 1.0 + k))
    for q in queries:
        stamp = q * MS
        try:
            want: Pointing | str = _reference_at(h, stamp)
        except PointingUnavailableError:
            want = "unavailable"
        try:
            got: Pointing | str = h.at(stamp)
        except PointingUnavailableError:
            got = "unavailable"
        assert got == want
