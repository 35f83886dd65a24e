"""Encoder driver over python-can's virtual bus and over scripted fault buses."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from drivers.encoders.codec import EncoderStatus, EncoderTicks
from drivers.encoders.driver import EncoderDriver, EncoderDriverConfig
from drivers.encoders.odometry import DiffDriveGeometry, OdometryEvent
from drivers.errors import ConfigError, LifecycleError
from drivers.lifecycle import LifecycleState
from drivers.transport import open_can
from hil_base.clock import ManualClock, SystemClock

GEOM = DiffDriveGeometry(wheel_radius_m=0.05, track_width_m=0.3, ticks_per_rev_left=1000,
                         ticks_per_rev_right=1000)
CONFIG = EncoderDriverConfig(geometry=GEOM)


def ticks_msg(k: int, *, left: int | None = None, status: int = 0) -> can.Message:
    return EncoderTicks((10 * k if left is None else left) % 65536, (20 * k) % 65536,
                        (10 * k) % 65536, status, k % 16).to_message()


@pytest.fixture
def channel(request: pytest.FixtureRequest) -> Iterator[tuple[str, can.BusABC]]:
    name = f"enc-{request.node.name}"
    peer = open_can(f"virtual:{name}")
    yield name, peer
    peer.shutdown()


def test_virtual_bus_events_and_counters(channel: tuple[str, can.BusABC]) -> None:
    name, peer = channel
    got: list[OdometryEvent] = []
    statuses: list[EncoderStatus] = []
    driver = EncoderDriver(open_can(f"virtual:{name}"), ManualClock(5), CONFIG,
                           on_event=got.append, on_status=statuses.append)
    with driver:
        assert driver.state is LifecycleState.ACTIVE
        for k in range(10):
            peer.send(ticks_msg(k))
        bad = bytearray(ticks_msg(10).data)
        bad[0] ^= 0xFF
        peer.send(can.Message(arbitration_id=0x101, data=bytes(bad), is_extended_id=False))
        for k in (13, 14):  # 10 (corrupt), 11, 12 missing
            peer.send(ticks_msg(k, status=0b0100))
        peer.send(EncoderStatus(11800, 31, 0, 1, 42, 3).to_message())
        peer.send(can.Message(arbitration_id=0x555, data=b"x", is_extended_id=False))
        events = driver.poll(0.5)
        h = driver.health()
        fast_errors = driver.frame_error_count()
    assert driver.state is LifecycleState.FINALIZED
    assert fast_errors == h.frame_error_count() == 4  # 1 checksum failure + 3 frames lost
    assert events == got and len(events) == 11
    assert all(e.host_ns == 5 for e in events)
    assert events[0].d_left_m == pytest.approx(10 * GEOM.metres_per_tick_left)
    assert events[-2].missed_frames == 3 and events[-2].status == 0b0100
    assert statuses == [EncoderStatus(11800, 31, 0, 1, 42, 3)]
    # 0x555 is filtered out by the bus filters the driver sets
    assert (h.frames, h.decoded, h.events, h.checksum_failures, h.counter_gaps) == (
        14, 13, 11, 1, 3)
    assert h.board_fault_frames == 2 and h.board_status == statuses[0]
    assert h.bus_state == "active" and h.ignored == 0
    assert h.as_dict()["checksum_failures"] == 1
    driver.shutdown()  # idempotent


def test_thread_mode_with_tap(channel: tuple[str, can.BusABC]) -> None:
    name, peer = channel
    seen: list[tuple[str, int]] = []

    class Tap:
        def on_can_frame(self, msg: can.Message, direction: str, ch: str, stamp_ns: int) -> None:
            seen.append((direction, msg.arbitration_id))

        def on_serial_chunk(self, *args: object) -> None:  # pragma: no cover - CAN only
            raise AssertionError

    done = threading.Event()
    got: list[OdometryEvent] = []

    def on_event(e: OdometryEvent) -> None:
        got.append(e)
        if len(got) == 20:
            done.set()

    driver = EncoderDriver(open_can(f"virtual:{name}", tap=Tap()), SystemClock(), CONFIG,
                           on_event=on_event)
    driver.poll_interval_s = 0.01
    with driver:
        driver.start()
        assert driver.running
        for k in range(21):
            peer.send(ticks_msg(k))
        assert done.wait(5.0)
        driver.stop()
        assert not driver.running
    assert len(got) == 20 and seen == [("rx", 0x101)] * 21


def test_user_dbc_driver(channel: tuple[str, can.BusABC], third_party_data: Path) -> None:
    from drivers.encoders.mapping import DbcWheelDecoder

    name, peer = channel
    cfg = EncoderDriverConfig.from_config({
        "geometry": {"wheel_radius_m": 0.08, "track_width_m": 0.4},
        "dbc": str(third_party_data / "can/comma_body.dbc"),
        "mapping": {"message": "MOTORS_DATA", "left_signal": "SPEED_L",
                    "right_signal": "SPEED_R", "kind": "speed", "speed_scale_mps": 0.01,
                    "counter_signal": "COUNTER", "checksum_signal": "CHECKSUM",
                    "checksum_algorithm": "sum8"},
    })
    enc = DbcWheelDecoder(cfg.dbc_path or "", cfg.mapping)  # type: ignore[arg-type]
    with EncoderDriver(open_can(f"virtual:{name}"), ManualClock(), cfg) as driver:
        for k in range(5):
            peer.send(enc.encode(100, 100, counter=k, timestamp=1000.0 + 0.01 * k))
        events = driver.poll(0.5)
        # the virtual bus stamps frames at send time: 1 m/s over each measured interval
        assert len(events) == 4
        for e in events:
            assert e.v_left_mps == pytest.approx(1.0) and e.d_left_m == pytest.approx(e.dt_s)
        assert driver.health().checksum_failures == 0


class ScriptedBus(can.BusABC):
    """A bus that replays a script: messages, exceptions, or 'bus_off' (state -> ERROR).

    Does not model timing (recv never blocks), filters, arbitration or transmission.
    """

    def __init__(self, script: list[object]) -> None:
        self.script = list(script)
        self._bus_state = can.BusState.ACTIVE
        self.shutdowns = 0
        super().__init__(channel="scripted")

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self.script:
            return None, True
        item = self.script.pop(0)
        if isinstance(item, Exception):
            raise item
        if item == "bus_off":
            self._bus_state = can.BusState.ERROR
            return None, True
        assert isinstance(item, can.Message)
        return item, True

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("read-only")

    @property
    def state(self) -> can.BusState:
        return self._bus_state

    @state.setter
    def state(self, new_state: can.BusState) -> None:
        self._bus_state = new_state

    def shutdown(self) -> None:
        if not self._is_shutdown:
            self.shutdowns += 1
        super().shutdown()


def test_bus_off_reopens_with_exponential_backoff() -> None:
    clock = ManualClock(1_000_000_000)
    first = ScriptedBus([ticks_msg(0), ticks_msg(1), "bus_off"])
    opened: list[ScriptedBus] = []
    attempts: list[int] = []

    def factory() -> can.BusABC:
        attempts.append(clock.now_ns())
        if len(attempts) <= 2:
            raise can.CanInitializationError("adapter gone")
        bus = ScriptedBus([ticks_msg(5), ticks_msg(6)])
        opened.append(bus)
        return bus

    cfg = EncoderDriverConfig(geometry=GEOM, reopen_initial_s=0.1, reopen_max_s=1.0)
    driver = EncoderDriver(first, clock, cfg, bus_factory=factory)
    with driver:
        assert len(driver.poll()) == 1
        h = driver.health()
        assert h.bus_state == "closed" and h.bus_off_events == 1 and first.shutdowns == 1
        t0 = clock.now_ns()
        events: list[OdometryEvent] = []
        while not opened:
            events += driver.poll()
            clock.advance(1_000_000)  # 1 ms steps
            assert clock.now_ns() - t0 < 2_000_000_000
        schedule_ms = [round((a - t0) / 1e6) for a in attempts]
        assert schedule_ms == [100, 300, 700]  # 0.1, then 0.2, then 0.4 s later
        events += driver.poll()
        # the outage 1 -> 5 is bridged from the board's absolute counters, then 5 -> 6
        assert [e.bridged_gap_s for e in events] == [pytest.approx(0.04), 0.0]
        assert events[0].d_left_m == pytest.approx(40 * GEOM.metres_per_tick_left)
        assert events[0].missed_frames == 3
        assert events[1].d_left_m == pytest.approx(10 * GEOM.metres_per_tick_left)
        h = driver.health()
    assert (h.reopen_count, h.reopen_failures, h.fatal_errors) == (1, 2, 1)
    assert (h.outages, h.bridged_outages, h.resyncs, h.counter_gaps) == (1, 1, 0, 3)
    assert h.bus_state == "active"
    assert opened[0].shutdowns == 1


def test_recoverable_errors_then_fatal() -> None:
    clock = ManualClock()
    err = can.CanOperationError("rx overflow")
    bus = ScriptedBus([ticks_msg(0), err, ticks_msg(1), err, err, err, ticks_msg(2)])
    reopened: list[ScriptedBus] = []

    def factory() -> can.BusABC:
        reopened.append(ScriptedBus([]))
        return reopened[-1]

    with EncoderDriver(bus, clock, CONFIG, bus_factory=factory) as driver:
        assert driver.poll() == []  # frame 0, then one error: poll returns early
        assert len(driver.poll()) == 1  # frame 1
        driver.poll()  # second error in a row
        assert driver.health().fatal_errors == 0
        driver.poll()  # third error in a row: fatal
        h = driver.health()
        assert (h.recv_errors, h.fatal_errors, h.bus_state) == (4, 1, "closed")
        clock.advance(100_000_000)
        driver.poll()
        assert driver.health().reopen_count == 1 and reopened


def test_error_frames_passive_and_bus_off() -> None:
    passive = can.Message(arbitration_id=0x04, is_error_frame=True, is_extended_id=True,
                          data=bytes([0, 0x20, 0, 0, 0, 0, 0, 0]))
    busoff = can.Message(arbitration_id=0x40, is_error_frame=True, is_extended_id=True,
                         data=bytes(8))
    bus = ScriptedBus([ticks_msg(0), passive, ticks_msg(1), busoff])
    with EncoderDriver(bus, ManualClock(), CONFIG, bus_factory=lambda: ScriptedBus([])) as d:
        assert len(d.poll()) == 1
        h = d.health()
    assert (h.error_frames, h.error_passive_frames, h.bus_off_events) == (2, 1, 1)
    assert h.fatal_errors == 1


def test_passive_state_reported() -> None:
    bus = ScriptedBus([ticks_msg(0)])
    bus._bus_state = can.BusState.PASSIVE
    with EncoderDriver(bus, ManualClock(), CONFIG) as d:
        d.poll()
        assert d.health().bus_state == "passive"


def test_callback_errors_are_counted(channel: tuple[str, can.BusABC]) -> None:
    name, peer = channel

    def boom(event: OdometryEvent) -> None:
        raise RuntimeError("consumer down")

    with EncoderDriver(open_can(f"virtual:{name}"), ManualClock(), CONFIG, on_event=boom) as d:
        for k in range(3):
            peer.send(ticks_msg(k))
        assert len(d.poll(0.5)) == 2
        assert d.health().callback_errors == 2


def test_frame_age_limit() -> None:
    clock = ManualClock(2_000_000_000)
    old = EncoderTicks(0, 0, 0, 0, 0).to_message(timestamp=1.0)
    new = EncoderTicks(1, 1, 10, 0, 1).to_message(timestamp=1.99)
    cfg = EncoderDriverConfig(geometry=GEOM, max_frame_age_s=0.5)
    with EncoderDriver(ScriptedBus([old, new]), clock, cfg) as d:
        d.poll()
        assert d.health().stale == 1


def test_lifecycle_rules() -> None:
    with pytest.raises(ConfigError):
        EncoderDriver(None, ManualClock(), CONFIG)
    d = EncoderDriver(ScriptedBus([]), ManualClock(), CONFIG)
    with pytest.raises(LifecycleError):
        d.poll()
    d.configure()
    with pytest.raises(LifecycleError):
        d.configure()
    d.activate()
    d.deactivate()
    assert d.state is LifecycleState.INACTIVE
    d.shutdown()
    d.shutdown()
    with pytest.raises(LifecycleError):
        d.activate()
    with pytest.raises(ConfigError):
        EncoderDriverConfig(geometry=GEOM, dbc_path="x.dbc")


def test_thread_survives_poll_exceptions(monkeypatch: pytest.MonkeyPatch,
                                         caplog: pytest.LogCaptureFixture) -> None:
    d = EncoderDriver(ScriptedBus([]), ManualClock(), CONFIG)
    d.poll_interval_s = 0.005
    calls = {"n": 0}

    def broken(timeout_s: float) -> list[OdometryEvent]:
        calls["n"] += 1
        raise ValueError("bug")

    monkeypatch.setattr(d, "_poll", broken)
    with d:
        d.start()
        deadline = time.monotonic() + 2
        while calls["n"] < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert d.running
    assert d.health().loop_errors >= 3
    # the traceback once, then one line per 10 s (it was a traceback per poll)
    lines = [r for r in caplog.records if "receive loop error" in r.getMessage()]
    assert [r.exc_info is not None for r in lines] == [True, False]
    assert lines[1].getMessage().endswith("ValueError: bug")


@pytest.mark.parametrize("period_s, gaps", [(None, 0), (0.02, 49)])
def test_a_dbc_message_without_cycle_time_guesses_no_lost_frames(
        third_party_data: Path, period_s: float | None, gaps: int) -> None:
    """The Honda WHEEL_SPEEDS subset has no cycle time and no counter is mapped: a 1 s silence
    is one outage, and no lost frames are counted from a guessed period (the built-in board's
    10 ms gave 4503 on the real Civic log); a configured period counts round(1 / 0.02) - 1."""
    from drivers.encoders.mapping import DbcWheelDecoder

    cfg = EncoderDriverConfig.from_config({
        "geometry": {"wheel_radius_m": 0.33, "track_width_m": 1.6},
        "dbc": str(third_party_data / "can/honda_wheel_speeds_subset.dbc"),
        "mapping": {"message": "WHEEL_SPEEDS", "left_signal": "WHEEL_SPEED_FL",
                    "right_signal": "WHEEL_SPEED_FR", "kind": "speed", "speed_unit": "km/h",
                    "checksum_signal": "CHECKSUM", "checksum_algorithm": "honda"},
        **({} if period_s is None else {"nominal_period_s": period_s}),
    })
    enc = DbcWheelDecoder(cfg.dbc_path or "", cfg.mapping)  # type: ignore[arg-type]
    assert not enc.message.cycle_time
    frames = [enc.encode(3.6, 3.6, timestamp=1000.0 + t) for t in (0.0, 0.02, 1.02, 1.04)]
    with EncoderDriver(ScriptedBus(list(frames)), ManualClock(), cfg) as driver:
        events = driver.poll()
        h = driver.health()
    assert h.decoded == 4 and h.outages == 1 and h.counter_gaps == gaps
    assert len(events) >= 2 and h.checksum_failures == 0


def test_a_car_dbc_loaded_with_relaxations_is_warned_and_decodes(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """A DBC whose mapped message holds overlapping signals (other readings of its bytes, as
    real cars' DBCs have): the driver says at configure what was relaxed, once, and decodes
    the mapped wheels from their own bits (cantools alone decodes nothing of such a message)."""
    dbc = tmp_path / "car.dbc"
    dbc.write_text('VERSION ""\n\nBU_: XXX\n\nBO_ 464 WHEEL: 8 XXX\n'
                   ' SG_ RL : 0|16@1+ (0.01,0) [0|655.35] "km/h" XXX\n'
                   ' SG_ RR : 16|16@1+ (0.01,0) [0|655.35] "km/h" XXX\n'
                   ' SG_ ALT : 8|16@1+ (1,0) [0|65535] "" XXX\n')
    cfg = EncoderDriverConfig.from_config({
        "geometry": {"wheel_radius_m": 0.33, "track_width_m": 1.6}, "dbc": str(dbc),
        "nominal_period_s": 0.02,
        "mapping": {"message": "WHEEL", "left_signal": "RL", "right_signal": "RR",
                    "kind": "speed", "speed_unit": "km/h"}})
    speed = (360).to_bytes(2, "little")  # 3.60 km/h = 1 m/s
    frames = [can.Message(timestamp=1000.0 + 0.02 * k, arbitration_id=464,
                          is_extended_id=False, data=speed + speed + bytes(4))
              for k in range(4)]
    with EncoderDriver(ScriptedBus(list(frames)), ManualClock(), cfg) as driver:
        events = driver.poll()
        h = driver.health()
    warned = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"
              and "strict checks" in r.getMessage()]
    assert len(warned) == 1 and str(dbc) in warned[0]
    assert h.decoded == 4 and h.decode_errors == 0
    assert events and all(e.v_left_mps == pytest.approx(1.0) for e in events)
