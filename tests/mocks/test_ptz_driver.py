"""The PTZ driver and the PTZ simulator on one manual time base, stepped 1 ms at a time.

The driver opens a real pty (``open_serial``) or a real UDP socket (``open_udp``) with a tap,
like ``hil record`` does; the simulator serves the other end. Each step moves simulated time,
then waits (in wall time) until every byte the driver wrote reached the simulator and every
byte the simulator wrote reached the driver, so the figures a test asserts are exact whatever
the machine's load. Blocking driver calls work too: the driver's injected ``sleep`` is
:meth:`Lockstep.sleep`, which steps the rig.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.ptz.driver import PtzDriver, PtzDriverConfig, PtzPosition
from drivers.ptz.udp import open_udp
from drivers.transport import open_serial
from hil_base.taps import CanMessageLike, Direction, Tap
from hil_mocks.sim.ptz import PtzPtySim, PtzSimConfig, ViscaUdpSim
from hil_mocks.sim.ptz_devices import PtzTiming
from hil_mocks.sim.ptz_faults import PtzFaultConfig
from hil_mocks.timebase import ManualTimebase

MS = 1_000_000
START_NS = 1_700_000_000_000_000_000
PROTOCOLS = ("visca", "pelco-d", "visca-ip")


@dataclass(frozen=True)
class Chunk:
    host_ns: int
    direction: Direction
    data: bytes


class CountingTap:
    """Counts (and keeps) every chunk; forwards to ``inner`` (e.g. a RecorderTap) if given."""

    def __init__(self, inner: Tap | None = None) -> None:
        self.inner = inner
        self.chunks: list[Chunk] = []
        self.bytes = {"rx": 0, "tx": 0}

    def on_can_frame(self, msg: CanMessageLike, direction: Direction, channel: str | None,
                     stamp_ns: int) -> None:  # pragma: no cover - serial only
        raise AssertionError("no CAN here")

    def on_serial_chunk(self, data: bytes, direction: Direction, port: str, host_ns: int | None,
                        topic_prefix: str | None) -> None:
        assert host_ns is not None
        self.chunks.append(Chunk(host_ns, direction, bytes(data)))
        self.bytes[direction] += len(data)
        if self.inner is not None:
            self.inner.on_serial_chunk(data, direction, port, host_ns, topic_prefix)

    def sent(self) -> bytes:
        return b"".join(c.data for c in self.chunks if c.direction == "tx")


class Lockstep:
    def __init__(self, protocol: str, tmp_path: Path, *, sim_config: PtzSimConfig | None = None,
                 tap: Tap | None = None, **driver_kw: Any) -> None:
        self.protocol = protocol
        self.tb = ManualTimebase(START_NS)
        if protocol == "visca-ip":
            cfg = sim_config or PtzSimConfig(protocol="visca-ip", timing=PtzTiming(baudrate=None))
            self.sim: PtzPtySim | ViscaUdpSim = ViscaUdpSim(cfg, timebase=self.tb)
            host, port = self.sim.address
            self.target = f"udp://{host}:{port}"
        else:
            cfg = sim_config or PtzSimConfig(protocol=protocol)  # type: ignore[arg-type]
            self.sim = PtzPtySim(cfg, link_path=tmp_path / "ttyPTZ", timebase=self.tb)
            self.target = self.sim.path
        self.tap = CountingTap(tap)
        self.fed = 0  # tx bytes the simulator has taken (or that were lost unplugged)
        self.rx_lost = 0  # bytes the simulator wrote that the driver will never read
        self.positions: list[PtzPosition] = []
        driver_kw.setdefault("poll_rate_hz", 0.0)
        self.config = PtzDriverConfig(protocol=protocol, **driver_kw)
        self.driver = PtzDriver(None, self.tb, self.config, port_factory=self.open,
                                on_event=self.positions.append, sleep=self.sleep)

    def open(self) -> Any:
        if self.protocol == "visca-ip":
            return open_udp(self.target, tap=self.tap, clock=self.tb, topic_prefix="/ptz")
        return open_serial(self.target, tap=self.tap, clock=self.tb, topic_prefix="/ptz",
                           timeout=0)

    # ------------------------------------------------------------------ stepping
    @property
    def now(self) -> int:
        return self.tb.now_ns()

    def ms(self, stamp_ns: int | None = None) -> float:
        return ((self.now if stamp_ns is None else stamp_ns) - START_NS) / MS

    def settle(self) -> None:
        """Deliver everything in flight both ways at the current simulated time."""
        for _ in range(1000):
            need = self.tap.bytes["tx"] - self.fed
            if need > 0:
                if self.sim.plugged or self.protocol == "visca-ip":
                    self.sim.service(2.0, min_bytes=need)
                self.fed = self.tap.bytes["tx"]
            else:
                self.sim.service(0.0)
            deadline = time.monotonic() + 5.0
            while self.tap.bytes["rx"] < self.sim.bytes_out - self.rx_lost:
                if time.monotonic() > deadline:
                    raise AssertionError("the driver did not receive what the simulator sent")
                self.driver.poll(0.05)
            self.driver.poll(0.0)
            if self.tap.bytes["tx"] == self.fed:
                return
        raise AssertionError("the exchange did not settle")

    def step(self, ms: int = 1) -> None:
        """Deliver what was written now, then advance ``ms`` steps of 1 ms."""
        self.settle()
        for _ in range(ms):
            self.tb.advance(0.001)
            self.settle()

    def sleep(self, seconds: float) -> None:
        """The driver's ``sleep``: step simulated time (at least one step)."""
        self.step(max(1, round(seconds * 1000)))

    def run_until(self, done: Callable[[], bool], max_ms: int = 10_000) -> float:
        self.settle()
        for _ in range(max_ms):
            if done():
                return self.ms()
            self.step()
        raise AssertionError(f"not done after {max_ms} ms; health {self.driver.health()}")

    def start(self) -> Lockstep:
        self.driver.activate()
        self.settle()
        self.run_until(lambda: self.driver.health().link_ready)
        return self

    def unplug(self) -> None:
        self.sim.unplug()
        if self.protocol != "visca-ip":  # what was in the pty's buffers is gone with it
            self.rx_lost = self.sim.bytes_out - self.tap.bytes["rx"]
            self.fed = self.tap.bytes["tx"]

    def replug(self) -> None:
        self.sim.replug()

    def close(self) -> None:
        self.driver.shutdown()
        self.sim.close()


def faults(**kw: Any) -> PtzFaultConfig:
    return PtzFaultConfig(**kw)


# ---------------------------------------------------------------------------------- tests
import math  # noqa: E402

from drivers.errors import ConfigError, TransportError  # noqa: E402
from drivers.ptz.errors import PtzCommandError, PtzTimeoutError  # noqa: E402
from drivers.ptz.pelco import PelcoDrive  # noqa: E402
from drivers.ptz.profiles import load_profile  # noqa: E402
from drivers.ptz.session import FailureReason  # noqa: E402
from drivers.ptz.visca import PanTiltAbsolute, PanTiltDrive, ZoomDrive  # noqa: E402
from drivers.ptz.visca_ip import ViscaIpPacket  # noqa: E402

D70 = load_profile("sony-evi-d70")
PELCO = load_profile("pelco-d-generic")
DEG = math.pi / 180


@pytest.fixture
def lockstep(tmp_path: Path) -> Any:
    made: list[Lockstep] = []

    def make(protocol: str, **kw: Any) -> Lockstep:
        rig = Lockstep(protocol, tmp_path, **kw)
        made.append(rig)
        return rig.start()

    yield make
    for rig in made:
        rig.close()


def _wire_ms(n_bytes: int) -> float:
    return n_bytes * 10 / 9600 * 1000


def test_config_rules_and_profile_checks() -> None:
    with pytest.raises(ConfigError, match="address must be 1..7"):
        PtzDriverConfig(protocol="visca", address=9)
    with pytest.raises(ConfigError, match="poll_rate_hz"):
        PtzDriverConfig(poll_rate_hz=-1)
    with pytest.raises(ConfigError, match="unknown keys"):
        PtzDriverConfig.from_config({"protocl": "visca"})
    with pytest.raises(ConfigError, match="is for pelco-d"):
        PtzDriverConfig(protocol="visca", profile="pelco-d-generic").load_profile()
    assert PtzDriverConfig(protocol="visca-ip").load_profile().name == "sony-evi-d70"
    assert PtzDriverConfig.from_config({"poll_rate_hz": 5}).poll_rate_hz == 5.0


# ------------------------------------------------------------------- move, then query
def test_visca_pty_move_completes_on_the_completion_not_the_ack(lockstep: Any) -> None:
    rig = lockstep("visca")
    move = rig.driver.move_to_nowait(-30 * DEG, 10 * DEG)
    rig.run_until(lambda: move.done)
    result = move.wait()
    assert result.confirmed and result.sent_ns == result.submitted_ns
    # 15 bytes in (15.625 ms), pan 400 units = 30 deg at 100 deg/s (300 ms; tilt is shorter),
    # completion after 5 ms and its 3 bytes (3.125 ms): 323.75 ms -> seen at the 324th step
    assert (result.finished_ns - result.sent_ns) / MS == math.ceil(
        _wire_ms(15) + 300 + 5 + _wire_ms(3))
    acks = [c for c in rig.tap.chunks if c.direction == "rx" and c.data == b"\x90\x41\xff"]
    assert acks and acks[-1].host_ns - result.sent_ns == 24 * MS  # the ACK came long before
    position = rig.driver.query_nowait()
    rig.run_until(lambda: position.done)
    p = position.wait().position
    assert p is not None
    assert (p.pan_units, p.tilt_units, p.zoom_units) == (400, 133, 0)  # + is right on a D70
    assert p.pan_rad == pytest.approx(-30 * DEG) and p.tilt_rad == pytest.approx(9.975 * DEG)
    assert p.zoom_ratio == 1.0
    # stamped at the midpoint of the inquiry (5 bytes) and its answer (11 bytes, 8 ms later)
    assert p.host_ns - p.stamp_ns == pytest.approx(
        math.ceil(_wire_ms(5) + 8 + _wire_ms(11)) * MS / 2, abs=MS)
    assert rig.driver.pointing_at(p.stamp_ns).pan_rad == p.pan_rad
    assert rig.driver.health().fault_count() == 0


def test_visca_ip_move_and_query(lockstep: Any) -> None:
    rig = lockstep("visca-ip")
    move = rig.driver.move_to_nowait(-20 * DEG, -10 * DEG, 2.0)
    rig.run_until(lambda: move.done)
    result = move.wait()
    # pan 267 units at 100 deg/s = 200.25 ms, then 5 ms: both the pan-tilt and the zoom
    # (1/17 of the lens travel in 3 s = 176 ms) completions came: the 206th step
    assert (result.finished_ns - result.sent_ns) / MS == 206
    q = rig.driver.query_nowait()
    rig.run_until(lambda: q.done)
    p = q.wait().position
    assert p is not None
    assert (p.pan_units, p.tilt_units) == (267, -133)
    assert p.zoom_units == D70.zoom.to_units(2.0) and p.zoom_ratio == pytest.approx(2.0, abs=1e-3)
    assert all(len(ViscaIpPacket.decode(c.data).payload) > 0 for c in rig.tap.chunks)


def test_pelco_move_completes_when_the_polled_position_arrives(lockstep: Any) -> None:
    rig = lockstep("pelco-d")
    move = rig.driver.move_to_nowait(15 * DEG, 5 * DEG)  # 375 ms of pan at 40 deg/s
    rig.run_until(lambda: move.done)
    result = move.wait()
    assert result.confirmed  # confirmed by the position, as Pelco-D has no completion
    # arrival polls every 100 ms from the move on; the one sent at 400 ms (pan done at 382 ms)
    # finds it: 3 queries in, their answers out (8 ms each, serialised on the line)
    elapsed_ms = (result.finished_ns - result.submitted_ns) / MS
    assert 400 < elapsed_ms < 450
    p = rig.driver.latest
    assert p is not None and p.pan_rad == pytest.approx(15 * DEG)
    assert rig.positions[-1].pan_units == 36000 - 1500  # 15 deg left, counts run right
    assert rig.positions[-1].tilt_units == 36000 - 500  # 5 deg up, tilt counts run down


# ------------------------------------------------------------------ drive then stop
@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_drive_then_stop_moves_speed_times_time(lockstep: Any, protocol: str) -> None:
    rig = lockstep(protocol)
    profile = PELCO if protocol == "pelco-d" else D70
    drive = rig.driver.drive_nowait(10 * DEG)  # left
    rig.run_until(lambda: drive.done)
    rig.step(500 - round((rig.now - drive.submitted_ns) / MS))
    stop = rig.driver.stop_motion_nowait()
    assert (stop.submitted_ns - drive.submitted_ns) == 500 * MS
    rig.run_until(lambda: stop.done)
    assert not rig.sim.head.pan.moving
    q = rig.driver.query_nowait()
    rig.run_until(lambda: q.done)
    p = q.wait().position
    assert p is not None
    code = profile.pan.speed_code(10 * DEG)  # VISCA 2 (8.33 deg/s), Pelco-D 16 (10.16 deg/s)
    moved_deg = math.degrees(profile.pan.speed_rad_s(code)) * 0.5  # drive and stop: same size
    assert math.degrees(p.pan_rad) == pytest.approx(
        round(moved_deg / profile.pan.degrees_per_unit) * profile.pan.degrees_per_unit)


def test_timed_drive_stops_in_finally(lockstep: Any) -> None:
    rig = lockstep("visca")
    result = rig.driver.drive(0.0, 30 * DEG, duration_s=0.2)  # blocking, on simulated time
    assert result.kind == "drive"
    sent = rig.tap.sent()
    stop = PanTiltDrive.stop().encode() + ZoomDrive(0).encode()
    assert sent.endswith(stop)
    assert not rig.sim.head.tilt.moving
    code = D70.tilt.speed_code(30 * DEG)
    assert math.degrees(rig.sim.head.tilt.position) == pytest.approx(
        math.degrees(D70.tilt.speed_rad_s(code)) * 0.2, abs=0.08)  # +-1 ms of 1 ms steps


def test_timed_drive_interrupted_still_stops(lockstep: Any) -> None:
    rig = lockstep("visca")

    def interrupted(seconds: float) -> None:
        rig.step(50)
        raise KeyboardInterrupt

    rig.driver._sleep = interrupted
    with pytest.raises(KeyboardInterrupt):
        rig.driver.drive(20 * DEG, 0.0, duration_s=5.0)
    rig.driver._sleep = rig.sleep
    rig.step(30)  # the stop, sent in finally, reaches the head
    assert not rig.sim.head.pan.moving
    assert rig.tap.sent().endswith(PanTiltDrive.stop().encode() + ZoomDrive(0).encode())


def test_timed_drive_whose_stop_cannot_go_out_raises(lockstep: Any) -> None:
    """The head is unplugged during a timed drive: the stop cannot be sent, so the drive must
    not report success (the head may still be moving); the caller gets the TransportError."""
    rig = lockstep("visca")

    def unplugged_midway(seconds: float) -> None:
        if rig.driver.health().completed and rig.sim.plugged:  # the drive went out
            rig.unplug()
        rig.sleep(seconds)

    rig.driver._sleep = unplugged_midway
    with pytest.raises(TransportError, match="stop could not be sent.*link is down"):
        rig.driver.drive(20 * DEG, 0.0, duration_s=0.5)
    rig.driver._sleep = rig.sleep
    h = rig.driver.health()
    assert (h.link_failures, h.port_open) == (1, False)


# ------------------------------------------------------------------ stop on shutdown
@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_stop_on_shutdown(lockstep: Any, protocol: str) -> None:
    rig = lockstep(protocol)
    drive = rig.driver.drive_nowait(-20 * DEG, 0.0)
    rig.run_until(lambda: drive.done)
    rig.step(50)
    assert rig.sim.head.pan.moving
    stops = rig.driver.health().stops_sent
    rig.driver.shutdown()  # the stop is sent (and, VISCA, its completion awaited)
    if rig.sim.plugged:
        rig.sim.service(2.0, min_bytes=rig.tap.bytes["tx"] - rig.fed)
    assert not rig.sim.head.pan.moving
    expected = ([PelcoDrive.stop(1).encode()] if protocol == "pelco-d"
                else [PanTiltDrive.stop().encode(), ZoomDrive(0).encode()])
    tail = rig.tap.sent()[-sum(len(e) + (8 if protocol == "visca-ip" else 0)
                               for e in expected):]
    for e in expected:
        assert e in tail
    assert rig.driver.health().stops_sent == stops + len(expected)


# ---------------------------------------------------------------------------- timeout
def test_visca_timeout_fails_the_command_and_sends_a_stop(lockstep: Any) -> None:
    rig = lockstep("visca")
    rig.sim.faults.config = faults(no_reply_rate=1.0)
    move = rig.driver.move_to_nowait(5 * DEG, 0.0)
    rig.run_until(lambda: move.done)
    with pytest.raises(PtzTimeoutError) as info:
        move.wait()
    assert info.value.reason is FailureReason.TIMEOUT
    failed_at = rig.now
    assert failed_at - move.submitted_ns == 250 * MS  # the reply timeout, exactly
    stop = PanTiltDrive.stop().encode()
    after = b"".join(c.data for c in rig.tap.chunks if c.direction == "tx"
                     and c.host_ns == failed_at)
    assert stop in after  # stop on error, at once
    h = rig.driver.health()
    assert (h.timeouts, h.failed, h.failures_by_reason["timeout"]) == (1, 1, 1)


def test_pelco_query_timeout(lockstep: Any) -> None:
    rig = lockstep("pelco-d")
    rig.sim.faults.config = faults(no_reply_rate=1.0)
    q = rig.driver.query_nowait()
    rig.run_until(lambda: q.done)
    with pytest.raises(PtzTimeoutError):
        q.wait()
    assert rig.now - q.submitted_ns == 250 * MS
    h = rig.driver.health()
    assert (h.timeouts, h.position_failures) == (3, 1)  # pan, tilt and zoom queries


def test_visca_ip_timeout_after_retransmissions(lockstep: Any) -> None:
    rig = lockstep("visca-ip", reply_timeout_s=0.1, ip_retransmits=2)
    rig.sim.faults.config = faults(no_reply_rate=1.0)
    move = rig.driver.move_to_nowait(0.0, 5 * DEG)
    rig.run_until(lambda: move.done)
    with pytest.raises(PtzTimeoutError):
        move.wait()
    assert rig.now - move.submitted_ns == 300 * MS
    wire = PanTiltAbsolute(0, D70.tilt.to_units(5 * DEG), 24, 23).encode()
    datagrams = [c.data for c in rig.tap.chunks if c.direction == "tx" and wire in c.data]
    assert len(datagrams) == 3 and len(set(datagrams)) == 1  # the same sequence number
    assert rig.driver.health().retransmits == 2


# ------------------------------------------------------------------------ buffer full
@pytest.mark.parametrize("protocol", ["visca", "visca-ip"])
def test_buffer_full_is_retried_then_refused(lockstep: Any, protocol: str) -> None:
    rig = lockstep(protocol)
    rig.sim.faults.config = faults(buffer_full_rate=1.0)
    move = rig.driver.move_to_nowait(5 * DEG, 0.0)
    rig.run_until(lambda: move.done)
    with pytest.raises(PtzCommandError) as info:
        move.wait()
    assert info.value.reason is FailureReason.BUFFER_FULL and info.value.status == 3
    h = rig.driver.health()
    assert (h.retries, h.refusals) == (3, 1)
    wire = PanTiltAbsolute(D70.pan.to_units(5 * DEG), 0, 24, 23).encode()
    sent = [c.data for c in rig.tap.chunks if c.direction == "tx"]
    assert sum(wire in d for d in sent) == 4  # the first send and 3 retries, same bytes
    assert rig.sim.faults.counts.buffer_full >= 4


def test_pelco_has_no_buffer_full_and_never_waits(lockstep: Any) -> None:
    rig = lockstep("pelco-d")
    drive = rig.driver.drive_nowait(0.0, 5 * DEG)
    assert drive.done and drive.wait().confirmed is False  # written; nothing can confirm it


# -------------------------------------------------------------------- unplug, replug
@pytest.mark.parametrize("protocol", ["visca", "pelco-d"])
def test_pty_unplug_and_replug(lockstep: Any, protocol: str) -> None:
    rig = lockstep(protocol, poll_rate_hz=10.0)
    rig.step(300)
    before = rig.driver.health()
    assert before.positions >= 2 and before.fault_count() == 0
    rig.unplug()
    rig.step(20)
    h = rig.driver.health()
    assert (h.link_failures, h.read_errors, h.port_open) == (1, 1, False)
    with pytest.raises(TransportError, match="link is down"):
        rig.driver.move_to_nowait(0.0, 0.0)
    rig.step(1000)  # reopen attempts at +0.1, +0.3, +0.7 s fail: the tty is gone
    assert rig.driver.health().reopen_failures == 3
    rig.replug()
    rig.run_until(lambda: rig.driver.health().link_ready, 2000)
    h = rig.driver.health()
    assert (h.reopen_count, h.resets) == (1, 3)  # open, link lost, reopen
    move = rig.driver.move_to_nowait(-10 * DEG, 0.0)
    rig.run_until(lambda: move.done)
    move.wait()
    rig.step(250)
    assert rig.positions[-1].pan_rad == pytest.approx(
        (PELCO if protocol == "pelco-d" else D70).pan.to_rad(rig.positions[-1].pan_units))
    assert math.degrees(rig.positions[-1].pan_rad) == pytest.approx(-10, abs=0.05)


def test_udp_unplug_and_replug(lockstep: Any) -> None:
    rig = lockstep("visca-ip", poll_rate_hz=10.0, reply_timeout_s=0.1, ip_retransmits=0,
                   max_consecutive_timeouts=2)
    rig.step(200)
    rig.unplug()  # the camera goes silent: only timeouts tell
    rig.step(400)
    h = rig.driver.health()
    assert h.link_failures == 1 and h.timeouts == 2
    rig.step(500)
    assert not rig.driver.health().link_ready  # reopened, control RESET unanswered
    rig.replug()
    rig.run_until(lambda: rig.driver.health().link_ready, 1000)
    move = rig.driver.move_to_nowait(0.0, 20 * DEG)
    rig.run_until(lambda: move.done)
    move.wait()
    rig.step(250)
    assert rig.positions[-1].tilt_units == D70.tilt.to_units(20 * DEG)
    h = rig.driver.health()  # while silent, each reopen's stops time out too: reopened again
    assert h.reopen_count >= 1 and h.reopen_count == h.link_failures


# ---------------------------------------------------------------------- polled history
def test_polling_fills_the_history_at_the_configured_rate(lockstep: Any) -> None:
    rig = lockstep("visca", poll_rate_hz=20.0)
    start = rig.now
    drive = rig.driver.drive_nowait(20 * DEG)
    rig.step(1000)
    assert drive.done
    stamps = [p.stamp_ns for p in rig.positions if p.stamp_ns > start]
    assert len(stamps) in (19, 20)  # one every 50 ms
    assert all(0 < b - a <= 75 * MS for a, b in zip(stamps, stamps[1:]))
    # pan grows at the drive speed between samples; interpolation agrees at a midpoint
    a, b = rig.positions[-2], rig.positions[-1]
    mid = rig.driver.pointing_at((a.stamp_ns + b.stamp_ns) // 2)
    assert mid.kind == "interpolated"
    assert mid.pan_rad == pytest.approx((a.pan_rad + b.pan_rad) / 2)
    with pytest.raises(LookupError):
        rig.driver.pointing_at(b.stamp_ns + 200 * MS)  # beyond the extrapolation limit


# ------------------------------------------------------------------ replay determinism
from hil_mocks.errors import ReplayMismatchError  # noqa: E402
from hil_mocks.sim.ptz_replay import PtzReplayPort  # noqa: E402
from logs import Recorder, read_messages  # noqa: E402
from logs.taps import RecorderTap  # noqa: E402


class ReplayRig(Lockstep):
    """The same driver, stepped the same way, on a :class:`PtzReplayPort` of a recording."""

    def __init__(self, protocol: str, log: Path, **driver_kw: Any) -> None:  # noqa: D107
        self.protocol = protocol
        self.log = log
        self.tb = ManualTimebase(START_NS)
        self.tap = CountingTap()
        self.positions = []
        self.replay: PtzReplayPort | None = None
        driver_kw.setdefault("poll_rate_hz", 0.0)
        self.config = PtzDriverConfig(protocol=protocol, **driver_kw)
        self.driver = PtzDriver(None, self.tb, self.config, port_factory=self.open,
                                on_event=self.positions.append, sleep=self.sleep)

    def open(self) -> Any:
        self.replay = PtzReplayPort(self.log, timebase=self.tb, rate=1.0,
                                    datagrams=self.protocol == "visca-ip")
        return self.replay

    def settle(self) -> None:
        for _ in range(100):
            assert self.replay is not None
            before = (self.replay.written, self.driver.health().bytes_received)
            self.driver.poll(0.0)
            if (self.replay.written, self.driver.health().bytes_received) == before:
                return
        raise AssertionError("the replay did not settle")

    def close(self) -> None:
        self.driver.shutdown()


def _script(rig: Lockstep) -> None:
    """Commands at fixed simulated times (the same live and in replay)."""
    rig.step(100)
    move = rig.driver.move_to_nowait(-20 * DEG, 5 * DEG, 1.5)
    rig.run_until(lambda: move.done)
    rig.step(100)
    rig.driver.drive_nowait(15 * DEG, -10 * DEG)
    rig.step(300)
    rig.driver.stop_motion_nowait()
    rig.step(300)


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_replay_gives_the_same_position_events(tmp_path: Path, protocol: str) -> None:
    log = tmp_path / f"ptz_{protocol}.mcap"
    with Recorder(log, overwrite=True) as recorder:
        live = Lockstep(protocol, tmp_path, tap=RecorderTap(recorder), poll_rate_hz=20.0)
        live.start()
        _script(live)
        live.close()
    assert len(live.positions) > 15
    recorded_rx = [r for r in read_messages(log, topics=["/ptz/serial/rx"])]
    assert sum(len(r.decode().data) for r in recorded_rx) == live.tap.bytes["rx"]
    runs = []
    for _ in range(2):
        replay = ReplayRig(protocol, log, poll_rate_hz=20.0).start()
        _script(replay)
        replay.close()
        assert replay.replay is not None and replay.replay.exhausted
        assert replay.replay.mismatches == 0  # strict: every byte the driver wrote matched
        runs.append(replay.positions)
    assert runs[0] == runs[1] == live.positions  # values and stamps, event by event


def test_replay_port_gates_answers_on_the_questions(tmp_path: Path) -> None:
    log = tmp_path / "conv.mcap"
    tb = ManualTimebase(START_NS)
    with Recorder(log, overwrite=True) as recorder:
        tap = RecorderTap(recorder)
        tap.on_serial_chunk(b"Q1", "tx", "p", START_NS, "/ptz")
        tap.on_serial_chunk(b"A1", "rx", "p", START_NS + 10 * MS, "/ptz")
        tap.on_serial_chunk(b"Q2", "tx", "p", START_NS + 20 * MS, "/ptz")
        tap.on_serial_chunk(b"A2", "rx", "p", START_NS + 30 * MS, "/ptz")
    port = PtzReplayPort(log, timebase=tb)
    tb.advance(1.0)  # long past both answers' times: still nothing before the question
    assert port.read(10) == b"" and port.in_waiting == 0
    port.write(b"Q1")
    assert port.read(10) == b"A1" and port.read(10) == b""
    with pytest.raises(ReplayMismatchError, match="byte 3"):
        port.write(b"QX")
    port.write(b"Q2")
    assert port.read(10) == b"A2" and port.exhausted
    paced = PtzReplayPort(log, timebase=ManualTimebase(START_NS), rate=1.0)
    paced.write(b"Q1")
    assert paced.read(10) == b""  # asked, but its answer is 10 ms away (timeout 0)
    paced.timeout = 0.05
    assert paced.read(10) == b"A1"  # waited on the time base


@settings(max_examples=100, deadline=None)
@given(st.data())
def test_health_as_dict_is_dataclasses_asdict(data: st.DataObject) -> None:
    import dataclasses

    from drivers.ptz.driver import PtzHealth

    values: dict[str, object] = {}
    for f in dataclasses.fields(PtzHealth):
        if f.name == "failures_by_reason":
            values[f.name] = data.draw(st.dictionaries(st.text(max_size=5),
                                                       st.integers(0, 99), max_size=3))
        elif f.type in ("bool", bool):
            values[f.name] = data.draw(st.booleans())
        else:
            values[f.name] = data.draw(st.integers(0, 2**40))
    h = PtzHealth(**values)  # type: ignore[arg-type]
    d = h.as_dict()
    assert d == dataclasses.asdict(h) and list(d) == list(dataclasses.asdict(h))
    assert d["failures_by_reason"] is not h.failures_by_reason  # a copy, as asdict's
