"""Offline writers give byte-reproducible files: ``hil simulate`` twice with the same seed."""

from __future__ import annotations

from pathlib import Path

from mcap.reader import make_reader

from hil.eval_run import simulate_to_mcap
from logs import read_messages
from logs.recorder import OFFLINE_CHUNK_DURATION_S


def test_simulate_twice_with_the_same_seed_gives_identical_files(tmp_path: Path) -> None:
    outs = []
    for name in ("a", "b"):
        (tmp_path / name).mkdir()
        out = tmp_path / name / "run.mcap"
        res = simulate_to_mcap(out, method="nn", noise="low", seed=3, route_waypoints=3)
        assert res.failure is None and res.scans_done > 50
        outs.append(out)
    a, b = (p.read_bytes() for p in outs)
    assert len(a) > 100_000 and a == b
    layout = "slam_demo.foxglove-layout.json"
    assert (tmp_path / "a" / layout).read_bytes() == (tmp_path / "b" / layout).read_bytes()
    # chunks follow the log time; measured timings are not in the data
    with outs[0].open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    span_s = (summary.statistics.message_end_time - summary.statistics.message_start_time) / 1e9
    spans = [(ci.message_end_time - ci.message_start_time) / 1e9
             for ci in summary.chunk_indexes]
    assert max(spans) < OFFLINE_CHUNK_DURATION_S
    assert len(summary.chunk_indexes) >= span_s / OFFLINE_CHUNK_DURATION_S
    assoc = [r.decode() for r in read_messages(outs[0], topics=["/slam/associations"])]
    assert len(assoc) == res.scans_done and {a.time_s for a in assoc} == {0.0}
