"""``hil record``: simulators -> drivers -> taps -> MCAP, fault counts, bad config, Ctrl-C."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

from hil.cli import main
from hil.commands.record import DEFAULT_CONFIG
from logs import read_messages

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
