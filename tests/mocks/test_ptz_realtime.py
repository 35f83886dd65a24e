"""The PTZ driver's blocking calls with its I/O thread, the simulator's thread and the host's
clock (what ``hil ptz`` and ``hil record`` run); ``hil mock ptz`` + ``hil ptz`` as processes;
``hil record`` with a ``[ptz]`` table. Real time on a shared machine: the assertions are exact
where the protocol makes them so (positions after a move) and bounded where they depend on
scheduling (how long a timed drive ran)."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
import tomllib
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from drivers.ptz.driver import PtzDriver, PtzDriverConfig, PtzHealth
from drivers.ptz.profiles import load_profile
from drivers.ptz.udp import open_udp
from drivers.transport import open_serial
from hil.cli import main
from hil.runtime import RecordPlan, RecordSession
from hil_base.clock import SystemClock
from hil_mocks.sim.ptz import PtzSimConfig, ViscaUdpSim, make_ptz_sim
from hil_mocks.sim.ptz_devices import PtzTiming
from logs import read_messages
from logs.schemas import PtzState

DEG = math.pi / 180
PROTOCOLS = ("visca", "pelco-d", "visca-ip")


@pytest.fixture
def head(tmp_path: Path) -> Iterator[Any]:
    made: list[Any] = []

    def make(protocol: str, **driver_kw: Any) -> tuple[Any, PtzDriver]:
        timing = PtzTiming(baudrate=None) if protocol == "visca-ip" else PtzTiming()
        sim = make_ptz_sim(PtzSimConfig(protocol=protocol, timing=timing),  # type: ignore[arg-type]
                           link_path=str(tmp_path / "ttyRT"))
        sim.start()
        if isinstance(sim, ViscaUdpSim):
            host, port = sim.address
            factory: Any = lambda: open_udp(f"{host}:{port}")  # noqa: E731
        else:
            factory = lambda: open_serial(sim.path, timeout=0)  # noqa: E731
        driver = PtzDriver(None, SystemClock(), PtzDriverConfig(protocol=protocol, **driver_kw),
                           port_factory=factory)
        driver.start()
        made.append((sim, driver))
        return sim, driver

    yield make
    for sim, driver in made:
        driver.shutdown()
        sim.close()
        assert sim.error is None


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_blocking_move_query_timed_drive_and_stop_on_shutdown(head: Any, protocol: str) -> None:
    sim, driver = head(protocol, poll_rate_hz=20.0)
    profile = load_profile("pelco-d-generic" if protocol == "pelco-d" else "sony-evi-d70")
    result = driver.move_to(-30 * DEG, 10 * DEG)
    assert result.finished_ns > result.submitted_ns
    p = driver.query()
    assert (p.pan_units, p.tilt_units) == (profile.pan.to_units(-30 * DEG),
                                           profile.tilt.to_units(10 * DEG))
    t0 = time.monotonic()
    driver.drive(20 * DEG, 0.0, duration_s=0.3)
    assert time.monotonic() - t0 >= 0.3
    _until(lambda: not sim.head.pan.moving)  # Pelco-D: the stop is done once written
    moved_deg = math.degrees(driver.query().pan_rad - p.pan_rad)
    speed = math.degrees(profile.pan.speed_rad_s(profile.pan.speed_code(20 * DEG)))
    # the 0.3 s asked, on the simulator's side of the line: its thread may take the drive
    # command later than the stop (up to the 50 ms allowed here on a loaded host; 6.15 deg
    # against 6.17 was seen once at load 5), less a unit; at most 0.3 s plus slack
    assert speed * (0.3 - 0.05) - profile.pan.degrees_per_unit <= moved_deg <= speed * 0.6
    # where did it point: the history answers between its samples
    latest = driver.latest
    assert latest is not None
    assert driver.pointing_at(latest.stamp_ns - 20_000_000).kind == "interpolated"
    driver.drive_nowait(0.0, -20 * DEG).wait()
    time.sleep(0.1)
    assert sim.head.tilt.moving
    driver.shutdown()  # sends the stop
    _until(lambda: not sim.head.tilt.moving)
    assert driver.health().fault_count() == 0


def _until(done: Any, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not done():
        assert time.monotonic() < deadline, "not done in time"
        time.sleep(0.005)


def _hil(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hil.cli", *args], capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.parametrize("protocol", ["visca", "visca-ip", "pelco-d"])
def test_hil_mock_ptz_prints_its_path_first_and_hil_ptz_query_works(protocol: str,
                                                                   tmp_path: Path) -> None:
    mock = subprocess.Popen([sys.executable, "-m", "hil.cli", "mock", "ptz", "--protocol",
                             protocol, "--link", str(tmp_path / "ttyMOCK")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert mock.stdout is not None
        first = mock.stdout.readline().strip()  # the first line: what to open
        if protocol == "visca-ip":
            assert first.startswith("udp://127.0.0.1:")
        else:
            assert first == str(tmp_path / "ttyMOCK") and os.path.islink(first)
        moved = _hil("ptz", "--port", first, "--protocol", protocol, "move", "12.5", "-4")
        assert moved.returncode == 0, moved.stderr
        q = _hil("ptz", "--port", first, "--protocol", protocol, "query", "--json")
        assert q.returncode == 0, q.stderr
        got = json.loads(q.stdout)
        step = 0.01 if protocol == "pelco-d" else 0.075
        assert got["pan_deg"] == pytest.approx(round(12.5 / step) * step, abs=1e-6)
        assert got["tilt_deg"] == pytest.approx(round(-4 / step) * step, abs=1e-6)
        text = _hil("ptz", "--port", first, "--protocol", protocol, "query")
        assert text.stdout.startswith("pan_deg 12.")
    finally:
        mock.send_signal(signal.SIGTERM)
        _, err = mock.communicate(timeout=20)
    assert mock.returncode == 0 and "stopped (SIGTERM)" in err
    assert not os.path.lexists(tmp_path / "ttyMOCK")


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["ptz", "--port", "x", "--protocol", "visca9", "query"], "--protocol must be one of"),
        (["ptz", "--port", "/dev/nonexistent-ptz", "--protocol", "visca", "query"],
         "cannot open serial port /dev/nonexistent-ptz"),
        (["ptz", "--port", "x", "--protocol", "visca", "move", "300", "0"],
         "outside the head's range"),
        (["ptz", "--port", "x", "--protocol", "visca", "move", "nan", "0"],
         "pan_deg must be a finite number"),
        (["ptz", "--port", "x", "--protocol", "visca", "--profile", "nope", "query"],
         "no PTZ profile named 'nope'"),
        (["ptz", "--port", "x", "--protocol", "visca", "--profile", "pelco-d-generic", "query"],
         "is for pelco-d"),
        (["ptz", "--port", "h:99999", "--protocol", "visca-ip", "query"], "port must be 1..65535"),
        (["ptz", "--port", "x", "--protocol", "visca", "preset", "set", "200"],
         "preset number must be 0..127"),
        (["ptz", "--port", "x", "--protocol", "visca", "drive", "--pan", "5", "--duration",
          "-1"], "--duration must be >= 0"),
        (["ptz", "--port", "x", "--protocol", "visca", "--address", "9", "query"],
         "address must be 1..7"),
        (["mock", "ptz", "--protocol", "rs485"], "--protocol must be one of"),
        (["mock", "rangefinder", "--protocol", "visca"], "--protocol is for the ptz simulator"),
        (["mock", "ptz", "--faults", "garble_rate"], "expected KEY=VALUE"),
        (["mock", "ptz", "--faults", "garble_rate=2"], "garble_rate must be in [0, 1]"),
        (["mock", "ptz", "--faults", "nosuch=1"], "unknown [ptz.faults] keys"),
        (["mock", "ptz", "--udp-port", "5000"], "--udp-port is for --protocol visca-ip"),
    ],
)
def test_cli_errors_are_one_line_exit_2(argv: list[str], needle: str,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1, err


PTZ_CONFIG = """
[record]
diagnostics_interval_s = 0.5
[ptz]
protocol = "{protocol}"
port = "{port}"
poll_rate_hz = 20.0
"""


@pytest.mark.parametrize(("protocol", "port"), [("visca", "sim:pty"), ("pelco-d", "sim:pty"),
                                                ("visca-ip", "sim:udp")])
def test_hil_record_logs_the_ptz_head(tmp_path: Path, protocol: str, port: str) -> None:
    out = tmp_path / "ptz.mcap"
    plan = RecordPlan.from_config(tomllib.loads(PTZ_CONFIG.format(protocol=protocol, port=port)))
    with RecordSession(plan, out) as session:
        time.sleep(1.5)
    health = session.devices["ptz"].health()  # after the stop sent at shutdown
    assert isinstance(health, PtzHealth)
    records = list(read_messages([out]))
    topics = Counter(r.topic for r in records)
    diag = json.loads([r.decode() for r in records if r.topic == "/diagnostics"][-1].message)
    ptz = diag["ptz"]
    assert topics["/ptz/state"] == health.positions >= 15  # 20 Hz for 1.5 s, minus start-up
    assert ptz["positions"] in (health.positions, health.positions - 1)  # (one at shutdown)
    rx = sum(len(r.decode().data) for r in records if r.topic == "/ptz/serial/rx")
    tx = sum(len(r.decode().data) for r in records if r.topic == "/ptz/serial/tx")
    assert (rx, tx) == (health.bytes_received, health.bytes_sent)  # every byte, both ways
    states = [r.decode() for r in records if r.topic == "/ptz/state"]
    assert all(isinstance(s, PtzState) and s.pan_rad == 0.0 and s.zoom == 1.0 for s in states)
    stamps = [r.log_time_ns for r in records if r.topic == "/ptz/state"]
    assert stamps == sorted(stamps)
    assert ptz["timeouts"] == 0 and diag["injected_faults"]["ptz"]["commands"] > 0


def test_hil_record_command_with_a_ptz_table(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "ptz.toml"
    cfg.write_text(PTZ_CONFIG.format(protocol="visca", port="sim:pty"))
    out = tmp_path / "run.mcap"
    assert main(["record", "--config", str(cfg), "-o", str(out), "--duration", "1"]) == 0
    assert "ptz_states" in capsys.readouterr().out


def test_record_ptz_config_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cases = [
        ('[ptz]\nport = "sim:udp"\nprotocol = "visca"\n', "does not run on sim:udp"),
        ('[ptz]\nport = "sim:pty"\nprofile = "nope"\n', "no PTZ profile named 'nope'"),
        ('[ptz]\nport = "sim:pty"\n[ptz.driver]\nreply_timeout_s = 0\n', "reply_timeout_s"),
        ('[ptz]\nport = "sim:pty"\nbaudrate = 9600\n[ptz.driver]\nbaudrate = 9600\n',
         "given in [ptz] and [ptz.driver]"),
        ('[ptz]\nprotocol = "visca"\n', "[ptz] needs port"),
        ('[ptz]\nport = "sim:pty"\n[ptz.faults]\ngarble_rate = 3\n', "garble_rate"),
    ]
    for text, needle in cases:
        cfg = tmp_path / "bad.toml"
        cfg.write_text(text)
        assert main(["record", "--config", str(cfg), "-o", str(tmp_path / "x.mcap")]) == 2
        err = capsys.readouterr().err
        assert needle in err, (text, err)


def _mock(*args: str) -> tuple[subprocess.Popen[str], str]:
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "mock", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    return proc, proc.stdout.readline().strip()


def test_hil_mock_rangefinder_and_encoders_serve_until_sigint() -> None:
    import can

    rf, path = _mock("rangefinder")
    try:
        with open_serial(path, timeout=3.0) as port:
            data = port.read(30)
        assert data.count(b"R") >= 2 and b"\r" in data  # MaxBotix frames, R####\r
    finally:
        rf.send_signal(signal.SIGINT)
        assert rf.wait(20) == 0
    enc, path = _mock("encoders", "--faults", "drop_rate=0.0")
    try:
        bus = can.Bus(interface="slcan", channel=path, bitrate=500_000, sleep_after_open=0)
        try:
            msg = bus.recv(5.0)
        finally:
            bus.shutdown()
        assert msg is not None and msg.arbitration_id in (0x101, 0x102)
    finally:
        enc.send_signal(signal.SIGINT)
        _, err = enc.communicate(timeout=20)
    assert enc.returncode == 0 and "stopped (SIGINT)" in err


def test_the_bundled_ptz_and_camera_config_records(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    from hil.commands.record import DEFAULT_CONFIG

    cfg = DEFAULT_CONFIG.parent / "record_ptz_camera.toml"
    out = tmp_path / "run.mcap"
    assert main(["record", "--config", str(cfg), "-o", str(out), "--duration", "1.5"]) == 0
    assert "ptz_states" in capsys.readouterr().out
    topics = Counter(r.topic for r in read_messages([out]))
    assert topics["/ptz/state"] >= 8 and topics["/camera/image"] >= 20
    assert topics["/camera/calibration"] == 1
    assert topics["/ptz/serial/rx"] > 0 and topics["/ptz/serial/tx"] > 0
