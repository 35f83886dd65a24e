"""``hil demo`` on a short room run (the pipeline end to end, LSDA against NN), and the record ->
replay helpers: the unchanged driver decodes a replayed log as it did live."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from drivers.encoders.codec import ENCODER_TICKS_ID, EncoderTicks
from hil.cli import main
from hil.commands.demo import record_devices, replay_encoders
from logs import read_messages


def test_record_then_replay_gives_the_same_odometry(tmp_path: Path) -> None:
    path = record_devices(tmp_path, 1.0)
    frames = [r.decode() for r in read_messages([path], topics=["/can/rx"])]
    n_events, n_recorded, same = replay_encoders(path)
    # counted on the board's clock, not the wall clock: one ENCODER_TICKS every 10 ms of
    # board time over what was recorded (how much was recorded depends on the machine's load)
    ticks = [EncoderTicks.decode(f.data) for f in frames if f.arbitration_id == ENCODER_TICKS_ID]
    assert len(ticks) == (ticks[-1].board_time_ms - ticks[0].board_time_ms) // 10 + 1 >= 10
    assert n_recorded >= len(ticks) - 1  # one odometry event per frame after the first
    assert n_events == n_recorded == same


def test_demo_end_to_end_on_a_short_run(tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "demo"
    assert main(["demo", "--world", "room", "--duration", "5", "--seed", "3", "-o",
                 str(out)]) == 0
    text = capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == [
        "field.mcap", "replay.foxglove-layout.json", "report", "slam_lsda.mcap",
        "slam_nn.mcap"]
    assert sorted(p.name for p in (out / "report").iterdir()) == [
        "associations.png", "consistency.png", "map.png", "report.md", "results.json"]
    # the replayed odometry is the live one, message for message
    line = next(ln for ln in text.splitlines() if ln.startswith("[2/4]"))
    n = int(line.split(" of ")[1].split()[0])
    assert f"frames {n} of {n} identical" in line and n > 300
    # the comparison table: a header and one row per method, with the figures of the results
    runs = json.loads((out / "report" / "results.json").read_text())["runs"]
    assert [r["method"] for r in runs] == ["lsda", "nn"]
    table = text.split("[4/4]", 1)[1].splitlines()[1:4]
    assert table[0].startswith("method") and "precision" in table[0] and "ekf s" in table[0]
    for row, r in zip(table[1:], runs):
        cells = row.split()
        assert cells[0] == r["method"]
        assert float(cells[1]) == pytest.approx(r["score"]["ate_aligned"]["rmse_m"], abs=5e-4)
        assert f"{r['landmarks']} / 9" in row
    report = (out / "report" / "report.md").read_text()
    assert "| lsda |" in report and "| nn |" in report and "![map" in report
