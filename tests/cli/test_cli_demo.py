"""The demo's record -> replay step: the unchanged driver decodes a replayed log as it did live."""

from __future__ import annotations

from pathlib import Path

from hil.commands.demo import record_devices, replay_encoders
from logs import read_messages


def test_record_then_replay_gives_the_same_odometry(tmp_path: Path) -> None:
    path = record_devices(tmp_path, 1.0)
    raw = sum(1 for _ in read_messages([path], topics=["/can/rx"]))
    n_events, n_recorded, same = replay_encoders(path)
    assert raw >= 80  # ENCODER_TICKS at 100 Hz plus ENCODER_STATUS at 10 Hz, about 1 s
    assert n_recorded >= 80
    assert n_events == n_recorded == same
