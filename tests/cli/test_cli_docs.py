"""What the docs promise and the start-up cost (issue 7, items 23, 24, 26)."""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import can
import pytest

from hil.cli import COMMANDS, build_parser

ROOT = Path(__file__).resolve().parents[2]
HIL = [sys.executable, "-m", "hil.cli"]
HEAVY = ("scipy", "dask", "distributed", "matplotlib", "cv2", "cantools", "numpy", "can")

PROBE = """
import json, sys
from hil.cli import main
try:
    main(sys.argv[1:])
except SystemExit:
    pass
heavy = %r
print(json.dumps(sorted({m.split('.')[0] for m in sys.modules} & set(heavy))))
"""


def _loaded(argv: list[str], cwd: Path) -> list[str]:
    proc = subprocess.run([sys.executable, "-c", PROBE % (HEAVY,), *argv], capture_output=True,
                          text=True, timeout=120, cwd=cwd)
    return json.loads(proc.stdout.strip().splitlines()[-1])


# -- 24: start-up imports only what the command needs ---------------------------------------
def test_version_and_log_info_import_nothing_heavy(tmp_path: Path) -> None:
    from logs import Recorder
    from logs.schemas import PtzState

    log = tmp_path / "x.mcap"
    with Recorder(log) as rec:
        rec.write("/ptz/state", PtzState(1, 0.5), log_time_ns=1)
    assert _loaded(["--version"], tmp_path) == []
    assert _loaded(["--help"], tmp_path) == []
    assert _loaded(["log", "info", str(log)], tmp_path) == []
    assert _loaded(["can", "decode", "--help"], tmp_path) == []


def test_placeholder_help_matches_the_commands() -> None:
    full = build_parser()
    sub = next(a for a in full._actions if a.dest == "command")
    helps = {a.dest: a.help for a in sub._choices_actions}  # type: ignore[attr-defined]
    assert helps == {name: text for name, (_, text) in COMMANDS.items()}


# -- 26: README examples, the Foxglove layout, the license ---------------------------------
def _readme_block() -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Using it", 1)[1]
    block = section.split("```sh", 1)[1].split("```", 1)[0]
    return block.replace("\\\n", " ").strip().splitlines()


def test_readme_examples_read_only_files_it_makes() -> None:
    made: set[str] = set()
    for line in _readme_block():
        words = shlex.split(line.split("  #", 1)[0].split("|", 1)[0])
        if words[0] == "head":  # head -c N IN > OUT
            assert words[3] in made, line
            made.add(words[-1])
            continue
        assert words[0] == ".venv/bin/hil", line
        outs = {words[i + 1] for i, w in enumerate(words[:-1]) if w in ("-o", "--out")}
        if words[1:3] == ["can", "convert"]:
            outs.add(words[4])
        reads = [w for w in words[1:] if re.search(r"\.(mcap|log|dbc|part)$", w)
                 and w not in outs and not w.startswith("../shared/")]
        assert set(reads) <= made, f"{line}: reads {set(reads) - made}, never made"
        made |= outs


def test_readme_cut_and_recover_lines_work(tmp_path: Path) -> None:
    lines = [ln for ln in _readme_block() if "record -o run.mcap" in ln or "cut.mcap" in ln]
    assert len(lines) == 3
    for line in lines:
        cmd = line.split("  #", 1)[0].replace(".venv/bin/hil", " ".join(HIL))
        proc = subprocess.run(["sh", "-c", cmd], cwd=tmp_path, capture_output=True, text=True,
                              timeout=120)
        assert proc.returncode == 0, (line, proc.stderr)
    cut = (tmp_path / "cut.mcap").stat().st_size
    assert cut < (tmp_path / "run.mcap").stat().st_size
    info = subprocess.run([*HIL, "log", "info", "fixed.mcap"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=60)
    assert info.returncode == 0 and "status:      complete" in info.stdout


def test_layout_panels_only_for_topics_of_the_slam_file(tmp_path: Path) -> None:
    from hil.eval_run import LAYOUT, simulate_to_mcap
    from logs import read_messages

    out = tmp_path / "slam.mcap"
    simulate_to_mcap(out, method="nn", noise="low", route_waypoints=1)
    topics = {r.topic for r in read_messages([out])}
    schemas = {r.topic: r.schema_name for r in read_messages([out])}
    layout = json.loads(LAYOUT.read_text())
    used: set[str] = set()
    for key, cfg in layout["configById"].items():
        kind = key.split("!", 1)[0]
        if kind == "3D":
            used |= set(cfg["topics"])
        elif kind == "Plot":
            used |= {p["value"].split(".", 1)[0] for p in cfg["paths"]}
        elif kind == "RawMessages":
            used.add(cfg["topicPath"])
        elif kind == "RosOut":  # the Log panel shows foxglove.Log topics
            assert "foxglove.Log" in schemas.values(), key
        else:
            pytest.fail(f"panel {key}: not checked by this test")
    assert used and used <= topics, used - topics
    panels = set(layout["configById"])

    def leaves(node: object) -> set[str]:
        if isinstance(node, str):
            return {node}
        assert isinstance(node, dict)
        return leaves(node["first"]) | leaves(node["second"])

    assert leaves(layout["layout"]) == panels


def test_license_is_an_spdx_string() -> None:
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert meta["project"]["license"] == "MIT"
    setuptools_req = next(r for r in meta["build-system"]["requires"] if "setuptools" in r)
    assert setuptools_req == "setuptools>=77"  # the first that reads SPDX license strings
    assert any(r.startswith("msgpack") for r in meta["project"]["optional-dependencies"]["udp"])


# -- 23: the documented cross-process player ----------------------------------------------
NETNS = """
import shlex, signal, subprocess, sys, time
for cmd in (["ip", "link", "set", "lo", "up"], ["ip", "link", "set", "lo", "multicast", "on"],
            ["ip", "route", "add", "224.0.0.0/4", "dev", "lo"]):
    subprocess.run(cmd, check=True)
logger = subprocess.Popen(shlex.split(sys.argv[1]), stdout=subprocess.PIPE, text=True)
logger.stdout.readline()
time.sleep(0.5)
subprocess.run(shlex.split(sys.argv[2]), check=True, timeout=60)
time.sleep(0.5)
logger.send_signal(signal.SIGINT)
sys.exit(logger.wait(timeout=30))
"""


def _can_isolate() -> bool:
    if not shutil.which("unshare") or not shutil.which("ip"):
        return False
    probe = subprocess.run(["unshare", "-n", "ip", "link", "set", "lo", "up"],
                           capture_output=True, timeout=30)
    return probe.returncode == 0


@pytest.mark.skipif(not _can_isolate(), reason="needs unshare -n (a private network namespace)")
def test_documented_player_reaches_another_process(tmp_path: Path) -> None:
    pytest.importorskip("msgpack")
    text = (ROOT / "docs" / "mocks.md").read_text()
    cmds = [ln.split("  #", 1)[0].strip() for ln in text.splitlines()
            if "-i udp_multicast" in ln]
    logger_cmd = next(c for c in cmds if "can.logger" in c)
    player_cmd = next(c for c in cmds if "can.player" in c)
    src = tmp_path / "civic.mcap"
    frames = [can.Message(timestamp=1_700_000_000 + 0.002 * i, arbitration_id=0x100 + i % 7,
                          data=bytes([i % 256] * 8), is_extended_id=False, channel="can0")
              for i in range(200)]
    with can.Logger(src) as w:
        for m in frames:
            w.on_message_received(m)
    py = sys.executable
    logger_cmd = logger_cmd.replace(".venv/bin/python", py).replace("out/played.log",
                                                                    str(tmp_path / "got.log"))
    player_cmd = player_cmd.replace(".venv/bin/python", py).replace("out/civic.mcap", str(src))
    proc = subprocess.run(["unshare", "-n", py, "-c", NETNS, logger_cmd, player_cmd],
                          capture_output=True, text=True, timeout=180,
                          env={**os.environ, "PYTHONUNBUFFERED": "1"})
    assert proc.returncode == 0, proc.stderr
    got = list(can.LogReader(tmp_path / "got.log"))
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [
        (m.arbitration_id, bytes(m.data)) for m in frames]


# -- 25: every benchmark has a parser ------------------------------------------------------
@pytest.mark.parametrize("script", sorted((ROOT / "benchmarks").glob("bench_*.py")),
                         ids=lambda p: p.name)
def test_benchmark_help(script: Path) -> None:
    proc = subprocess.run([sys.executable, str(script), "--help"], capture_output=True,
                          text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("usage:")
    # each figure is measured more than once, and the help says how: best (timing) or worst
    # (peak memory) of N, or over N seeds (accuracy figures)
    assert any(word in proc.stdout for word in ("best", "worst", "--seeds")), proc.stdout
