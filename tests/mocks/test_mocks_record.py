"""``hil record``: simulators -> drivers -> taps -> MCAP, fault counts, bad config, Ctrl-C."""

from __future__ import annotations

import json
import logging
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
import serial
from foxglove_schemas_protobuf.Log_pb2 import Log

from drivers.device import Device
from drivers.lifecycle import ReopeningDriver
from drivers.transport import open_serial
from hil.cli import main
from hil.commands._live import session_loop
from hil.commands.record import DEFAULT_CONFIG
from hil.devices import DEVICE_KINDS, DeviceContext, DeviceKind
from hil.runtime import RecordPlan, RecordSession
from hil_base.clock import Clock
from logs import read_messages
from logs.errors import RecorderError
from logs.schemas import UltrasoundRange

FAULTY = DEFAULT_CONFIG.read_text().replace(
    "drop_rate = 0.0\nbad_checksum_rate = 0.0", "drop_rate = 0.03\nbad_checksum_rate = 0.03"
).replace("garbage_rate = 0.0", "garbage_rate = 0.2")


def _last_diagnostics(path: Path) -> dict:  # type: ignore[type-arg]
    logs = [r.decode() for r in read_messages([path], topics=["/diagnostics"])]
    return json.loads(logs[-1].message)


@pytest.mark.parametrize("can_backend", ["sim:slcan", "sim:virtual"])
def test_record_simulators_with_faults(tmp_path: Path, can_backend: str,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "rec.toml"
    cfg.write_text(FAULTY.replace('can = "sim:slcan"', f'can = "{can_backend}"'))
    out = tmp_path / "run.mcap"
    assert main(["record", "--config", str(cfg), "-o", str(out), "--duration", "1.5"]) == 0
    assert "hil record: wrote" in capsys.readouterr().out
    topics = Counter(r.topic for r in read_messages([out]))
    diag = _last_diagnostics(out)
    enc, us, inj = diag["encoders"], diag["rangefinder"], diag["injected_faults"]
    board, sensor = inj["encoder_board"], inj["rangefinder"]
    # everything the simulators sent reached the drivers and the log
    assert topics["/can/rx"] == enc["frames"] == board["frames_sent"] > 100
    assert board.get("adapter_closed_drops", 0) == 0
    assert topics["/odometry/wheels"] == enc["events"] > 100
    assert topics["/ultrasound/range"] == us["frames"] == sensor["readings_sent"] >= 10
    assert sum(len(r.decode().data) for r in read_messages(
        [out], topics=["/ultrasound/serial/rx"])) == us["bytes_received"]
    assert topics["/diagnostics"] >= 2
    # and the drivers counted exactly the faults the simulators injected
    assert enc["checksum_failures"] == board["bad_checksum"] > 0
    assert enc["counter_gaps"] == board["dropped"] + board["bad_checksum"]
    assert us["junk_bytes"] == sensor["garbage_bytes"] > 0
    assert us["invalid"] == 0 and us["frames"] == us["ok"] + us["below_min"] + us["no_target"]


@pytest.mark.parametrize(
    ("config", "needle"),
    [
        (None, "no such config file"),
        ("[encoders]\ncan = 3\n", "[encoders] needs can"),
        ("[encoderz]\n", "unknown config tables"),
        ("[encoders]\ncan = \"sim:slcan\"\n[encoders.driver.geometry]\nwheel_radius_m = -1\n"
         "track_width_m = 0.3\n", "wheel_radius_m"),
        ("[sim.robot]\nspeed = 1\n[ultrasound]\nport = \"sim:pty\"\n", "unknown [robot] keys"),
        ("[ultrasound]\nport = \"sim:pty\"\n[ultrasound.faults]\ndrop_rate = 2\n", "drop_rate"),
        ("this is = not toml [", "cannot parse config"),
        ("[encoders]\ncan = \"nosuchbus:x\"\n[encoders.driver.geometry]\nwheel_radius_m = 0.05\n"
         "track_width_m = 0.3\n", "unknown CAN interface 'nosuchbus'"),
        ("[encoders]\ncan = \"virtual\"\n", "missing table 'geometry'"),
        ("[encoders]\ncan = \"virtual\"\n[encoders.driver.geometry]\nwheel_radius_m = 0.05\n"
         "track_width_m = 0.3\n", "expected 'interface:channel"),
        # issue 13/4: was a bare ValueError, exit 1
        ("[encoders]\ncan = \"sim:virtual\"\n[encoders.driver]\nreopen_initial_s = 0\n"
         "[encoders.driver.geometry]\nwheel_radius_m = 0.05\ntrack_width_m = 0.3\n",
         "reopen_initial_s must be a finite number > 0 s, got 0"),
        ("[encoders]\ncan = \"sim:virtual\"\n[encoders.driver]\nmax_gap_s = nan\n"
         "[encoders.driver.geometry]\nwheel_radius_m = 0.05\ntrack_width_m = 0.3\n",
         "max_gap_s must be a finite number > 0 s, got nan"),
        ("[record]\ndiagnostics_interval_s = inf\n[ultrasound]\nport = \"sim:pty\"\n",
         "[record] diagnostics_interval_s must be a finite number > 0 s, got inf"),
        ("[ultrasound]\nport = \"sim:pty\"\noptional = 1\n", "optional must be true or false"),
        ("[ultrasound]\nport = \"sim:pty\"\nbaudrate = \"fast\"\n",
         "baudrate must be an integer >= 1 baud"),
        ("[ultrasound]\nport = \"sim:pty\"\n[ultrasound.faults]\nunplug = [[0.5, -1]]\n",
         "faults: unplug must be a list of [start_s >= 0 s, duration_s > 0 s]"),
    ],
)
def test_bad_config_is_one_line_exit_2(config: str | None, needle: str, tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "bad.toml"
    if config is not None:
        cfg.write_text(config)
    rc = main(["record", "--config", str(cfg), "-o", str(tmp_path / "x.mcap"),
               "--duration", "0.3"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and err[0].startswith("hil: error:") and needle in err[0], err


def test_bad_output_name(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["record", "-o", str(tmp_path / "x.txt"), "--duration", "0.1"]) == 2
    assert "must be a .mcap" in capsys.readouterr().err


def test_ctrl_c_shuts_down_cleanly(tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "record", "-o", str(out),
                             "--duration", "60"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stderr is not None
        deadline = time.monotonic() + 30
        for line in proc.stderr:
            if "odometry" in line and " 0.0/" not in line or time.monotonic() > deadline:
                break
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, stderr
    assert "stopped by Ctrl-C, log complete" in stdout
    stream = read_messages([out])
    topics = Counter(r.topic for r in stream)
    assert stream.reports[0].has_footer and topics["/can/rx"] > 0 and topics["/diagnostics"] >= 1


# ------------------------------------------------------------- missing devices (issue 7/5)
GEOMETRY = "[encoders.driver.geometry]\nwheel_radius_m = 0.05\ntrack_width_m = 0.3\n"
MISSING_CAN = '[encoders]\ncan = "slcan:/nonexistent/ttyACM9@500000"\n'
SIM_ULTRASOUND = '[ultrasound]\nport = "sim:pty"\n'


@pytest.mark.parametrize(
    ("config", "device"),
    [(MISSING_CAN + GEOMETRY + SIM_ULTRASOUND, "CAN bus slcan:/nonexistent/ttyACM9"),
     ('[ultrasound]\nport = "/nonexistent/ttyUSB9"\n', "serial port /nonexistent/ttyUSB9")],
    ids=["can", "serial"],
)
def test_missing_device_at_start_is_exit_2(config: str, device: str, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "rec.toml"
    cfg.write_text(config)
    rc = main(["record", "--config", str(cfg), "-o", str(tmp_path / "x.mcap"),
               "--duration", "0.5"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and err[0].startswith("hil: error: [") and device in err[0], err
    assert "optional = true" in err[0]


def test_optional_missing_device_warns_and_is_retried(tmp_path: Path,
                                                      caplog: pytest.LogCaptureFixture) -> None:
    cfg = tmp_path / "rec.toml"
    cfg.write_text(MISSING_CAN + "optional = true\n" + GEOMETRY + SIM_ULTRASOUND)
    out = tmp_path / "run.mcap"
    with caplog.at_level(logging.DEBUG, logger="drivers"):
        assert main(["record", "--config", str(cfg), "-o", str(out), "--duration", "1.0"]) == 0
    loud = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING
            and r.name.startswith("drivers")]
    assert len(loud) == 1 and loud[0].startswith(
        "[encoders] CAN bus slcan:/nonexistent/ttyACM9@500000 down (open failed: cannot open "
        "CAN bus slcan:/nonexistent/ttyACM9"), loud
    diag = _last_diagnostics(out)
    # retried with back-off: at 0, 0.1, 0.3, 0.7 s of the 1 s
    assert diag["encoders"]["reopen_failures"] >= 3 and diag["encoders"]["frames"] == 0
    assert diag["encoders"]["bus_state"] == "closed"
    topics = Counter(r.topic for r in read_messages([out]))
    assert topics["/ultrasound/range"] == diag["rangefinder"]["frames"] > 0


# ------------------------------------------------ diagnostics on their own clock (issue 7/18)
class _FakeTime:
    def __init__(self) -> None:
        self.t = 100.0

    def monotonic(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        assert seconds >= 0
        self.t += seconds


class _DiagCounter:
    def __init__(self, clock: _FakeTime) -> None:
        self.clock = clock
        self.at: list[float] = []

    def write_diagnostics(self) -> None:
        self.at.append(round(self.clock.t - 100.0, 9))


def test_record_loop_runs_diagnostics_at_their_own_interval() -> None:
    clock = _FakeTime()
    diag = _DiagCounter(clock)
    progress: list[float] = []
    session_loop(diag, 9.0, diagnostics_interval_s=1.0, progress_interval_s=3.0,  # type: ignore[arg-type]
                on_progress=progress.append, monotonic=clock.monotonic, sleep=clock.sleep)
    assert diag.at == [1, 2, 3, 4, 5, 6, 7, 8]  # + the final one at close: 9 in 9 s
    assert progress == [0, 3, 6]
    assert clock.t - 100.0 == pytest.approx(9.0)


def test_record_loop_skips_ticks_missed_while_stalled() -> None:
    clock = _FakeTime()
    diag = _DiagCounter(clock)

    def slow_progress(elapsed_s: float) -> None:
        if elapsed_s == 0:
            clock.t += 2.5  # the process stalled for 2.5 s

    session_loop(diag, 5.0, diagnostics_interval_s=1.0, progress_interval_s=10.0,  # type: ignore[arg-type]
                on_progress=slow_progress, monotonic=clock.monotonic, sleep=clock.sleep)
    assert diag.at == [2.5, 3, 4]  # one late tick, then back on the 1 s schedule


def test_record_writes_diagnostics_at_their_interval_not_the_progress_rate(
        tmp_path: Path) -> None:
    """0.25 s diagnostics, 0.75 s progress, 2.25 s: 8 on schedule + 1 at close (was 3)."""
    cfg = tmp_path / "rec.toml"
    cfg.write_text(DEFAULT_CONFIG.read_text().replace(
        "diagnostics_interval_s = 1.0", "diagnostics_interval_s = 0.25").replace(
        "progress_interval_s = 0.5", "progress_interval_s = 0.75"))
    out = tmp_path / "run.mcap"
    assert main(["record", "--config", str(cfg), "-o", str(out), "--duration", "2.25"]) == 0
    n = sum(1 for _ in read_messages([out], topics=["/diagnostics"]))
    assert 7 <= n <= 10, n


# --------------------------------------------------------------- the device seam (issue 13/4)
class _ProbeHealth:
    def __init__(self, chunks: int, faults: int) -> None:
        self.chunks, self.faults = chunks, faults

    def fault_count(self) -> int:
        return self.faults

    def activity(self) -> int:
        return self.chunks

    def as_dict(self) -> dict[str, Any]:
        return {"chunks": self.chunks, "faults": self.faults}


class _ProbeDriver(ReopeningDriver[bytes, serial.SerialBase]):
    """Writes a ping to a pyserial ``loop://`` port and publishes what comes back."""

    link_name = "probe port"

    def __init__(self, port: serial.SerialBase | None, clock: Clock, factory: Any,
                 publish: Any, faults: int) -> None:
        super().__init__(port, clock, factory=factory)
        self.publish, self.faults, self.chunks = publish, faults, 0
        self.poll_interval_s = 0.02

    def _release_transport(self, transport: serial.SerialBase) -> None:
        transport.close()

    def _poll(self, timeout_s: float) -> list[bytes]:
        port = self._link_transport()
        if port is None:
            return []
        port.write(b"R0042\r")
        data = port.read(6)
        if data:
            self.chunks += 1
            now = self._clock.now_ns()
            self.publish("/probe/range", UltrasoundRange(stamp_ns=now, range_m=0.042),
                         log_time_ns=now)
        return [data]

    def health(self) -> _ProbeHealth:
        return _ProbeHealth(self.chunks, self.faults)


class _Probe(DeviceKind[serial.SerialBase]):
    table = "probe"
    health_key = "probe"
    keys = frozenset({"url", "faults"})
    topics = {"/probe/range": "probe readings"}

    def describe(self) -> str:
        return f"probe {self.cfg['url']}"

    def open_transport(self, ctx: DeviceContext) -> serial.SerialBase:
        return open_serial(self.cfg["url"], tap=ctx.tap, clock=ctx.clock, topic_prefix="/probe",
                           timeout=0.05)

    def build(self, ctx: DeviceContext, transport: serial.SerialBase | None) -> Device:
        return _ProbeDriver(transport, ctx.clock, lambda: self.open_transport(ctx), ctx.publish,
                            int(self.cfg.get("faults", 0)))


@pytest.mark.parametrize("faults", [0, 2])
def test_a_new_device_is_one_registered_entry(faults: int, tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    """A device kind registered once is recorded, counted and diagnosed with no change to the
    session; the WARNING level comes from the device's own fault_count()."""
    monkeypatch.setitem(DEVICE_KINDS, "probe", _Probe)
    plan = RecordPlan.from_config({"probe": {"url": "loop://", "faults": faults},
                                   "ultrasound": {"port": "sim:pty"}})
    out = tmp_path / "probe.mcap"
    with RecordSession(plan, out) as session:
        time.sleep(0.5)
    topics = Counter(r.topic for r in read_messages([out]))
    assert topics["/probe/range"] == session.counts["probe readings"] > 5
    assert topics["/probe/serial/tx"] > 0 and topics["/probe/serial/rx"] > 0  # through the tap
    assert topics["/ultrasound/range"] == session.counts["ranges"] > 0
    logs = [r.decode() for r in read_messages([out], topics=["/diagnostics"])]
    report = json.loads(logs[-1].message)
    assert report["probe"] == {"chunks": session.counts["probe readings"], "faults": faults}
    assert report["session"]["probe readings"] == session.counts["probe readings"]
    expected = Log.Level.WARNING if faults else Log.Level.INFO
    assert logs[-1].level == expected


def test_write_errors_are_counted_and_logged_rate_limited(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    plan = RecordPlan.from_config({"ultrasound": {"port": "sim:pty"}})
    session = RecordSession(plan, tmp_path / "w.mcap").open()
    try:
        assert session.recorder is not None
        real_write = session.recorder.write

        def failing_write(topic: str, message: Any, **kw: Any) -> None:
            if topic == "/ultrasound/range":
                raise RecorderError("disk full")
            real_write(topic, message, **kw)

        session.recorder.write = failing_write  # type: ignore[method-assign]
        with caplog.at_level(logging.WARNING, logger="hil.runtime"):
            time.sleep(0.6)
    finally:
        session.close()
    assert session.counts["ranges"] == 0 and session.counts["write_errors"] >= 4
    lines = [r.getMessage() for r in caplog.records if r.name == "hil.runtime"]
    assert lines == ["cannot write /ultrasound/range (1 write errors so far): RecorderError: "
                     "disk full"]


@pytest.mark.parametrize("can_backend", ["sim:slcan", "sim:virtual"])
def test_record_bridges_an_encoder_outage_and_marks_it(tmp_path: Path, can_backend: str) -> None:
    """Issue 7/17 end to end: a 1 s unplug of the board is one bridged step on
    /odometry/wheels (bridged_gap_s), counted once in the diagnostics on either transport."""
    cfg = tmp_path / "rec.toml"
    cfg.write_text(DEFAULT_CONFIG.read_text().replace('can = "sim:slcan"', f'can = "{can_backend}"')
                   .replace("drop_rate = 0.0\n", "drop_rate = 0.0\nunplug = [[0.6, 1.0]]\n"))
    out = tmp_path / "run.mcap"
    assert main(["record", "--config", str(cfg), "-o", str(out), "--duration", "3.0"]) == 0
    odo = [r.decode() for r in read_messages([out], topics=["/odometry/wheels"])]
    bridged = [m for m in odo if m.bridged_gap_s > 0]
    assert len(bridged) == 1 and 1.0 <= bridged[0].bridged_gap_s <= 2.7
    assert not any(m.unbridged_gap_s for m in odo)
    assert bridged[0].covariance[4] > 10 * max(m.covariance[4] for m in odo if m is not bridged[0])
    enc = _last_diagnostics(out)["encoders"]
    assert (enc["outages"], enc["bridged_outages"], enc["resyncs"]) == (1, 1, 0)
    assert enc["fatal_errors"] == (1 if can_backend == "sim:slcan" else 0)


class _FailsAfter(_DiagCounter):
    """A session whose output fails (``check_output`` raises) from its ``n``-th check on."""

    def __init__(self, clock: _FakeTime, n: int) -> None:
        super().__init__(clock)
        self.checks = 0
        self.n = n

    def check_output(self) -> None:
        self.checks += 1
        if self.checks >= self.n:
            raise OSError(28, "No space left on device")


def test_record_loop_stops_at_the_first_failed_output_check() -> None:
    """The loop calls ``check_output`` every pass and ends with its OSError at once, not at
    the end of the duration (a full disk recorded nothing for the rest of it)."""
    clock = _FakeTime()
    session = _FailsAfter(clock, 4)
    with pytest.raises(OSError, match="No space left"):
        session_loop(session, 60.0, diagnostics_interval_s=1.0,  # type: ignore[arg-type]
                     progress_interval_s=10.0, on_progress=lambda e: None,
                     monotonic=clock.monotonic, sleep=clock.sleep)
    assert session.checks == 4
    assert clock.t - 100.0 == pytest.approx(3.0)  # passes at 0, 1, 2, 3 s: stopped at 3 s
