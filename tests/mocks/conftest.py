"""Fixtures of the mocks tests: a seeded simulated robot and MCAP logs recorded with logs."""

from __future__ import annotations

import gc
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import pytest

from hil_mocks.motion import DiffDriveParams, RobotMotion
from hil_mocks.sim.simulation import Simulation
from hil_mocks.world import Wall, World
from logs import Recorder
from logs.schemas import CanFrame, SerialChunk

START_NS = 1_700_000_000_000_000_000


def make_world() -> World:
    return World.rectangle_room(6.0, 4.0, [Wall(2.0, 1.0, 2.0, 3.0)])


def make_sim(seed: int = 7) -> Simulation:
    world = make_world()
    motion = RobotMotion(DiffDriveParams(), world.bounds, seed=seed)
    return Simulation(world, motion, start_ns=START_NS)


@pytest.fixture(autouse=True)
def no_leaked_bus(caplog: pytest.LogCaptureFixture) -> Iterator[None]:
    """Fail a test that leaves a python-can bus open (BusABC warns when it collects one)."""
    yield
    gc.collect()
    records = [*caplog.get_records("setup"), *caplog.get_records("call"), *caplog.records]
    leaked = [r.getMessage() for r in records if "not properly shut down" in r.getMessage()]
    assert not leaked, f"leaked buses: {leaked}"


@pytest.fixture
def sim_factory() -> Callable[..., Simulation]:
    return make_sim


def write_can_mcap(path: Path, rx: list[can.Message], tx: list[can.Message] = ()) -> Path:  # type: ignore[assignment]
    """Record frames with the logs Recorder as the RecorderTap would (log time = stamp)."""
    with Recorder(path, overwrite=True) as rec:
        for direction, frames in (("rx", rx), ("tx", tx)):
            for m in frames:
                stamp_ns = round(m.timestamp * 1e6) * 1000
                frame = CanFrame(arbitration_id=m.arbitration_id, data=bytes(m.data),
                                 is_extended_id=m.is_extended_id,
                                 is_remote_frame=m.is_remote_frame, dlc=m.dlc, channel="sim",
                                 direction=direction, stamp_ns=stamp_ns)
                rec.write(f"/can/{direction}", frame, log_time_ns=stamp_ns)
    return path


def write_serial_mcap(path: Path, chunks: list[tuple[int, bytes]],
                      tx: list[tuple[int, bytes]] = (),  # type: ignore[assignment]
                      prefix: str = "/ultrasound") -> Path:
    with Recorder(path, overwrite=True) as rec:
        for direction, items in (("rx", chunks), ("tx", tx)):
            for t_ns, data in items:
                rec.write(f"{prefix}/serial/{direction}",
                          SerialChunk(data=data, direction=direction, port="pty"),
                          log_time_ns=t_ns)
    return path
