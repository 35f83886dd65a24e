"""A short field log of the built-in room (simulated once per session) and its replay."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from hil.pipeline.field import FieldSession, FieldSummary
from hil.pipeline.stages import Decoded, FieldReplay
from hil_mocks.sim.field_world import FieldWorld, builtin_world, parse_world

ROOM_SECONDS = 6.0


@dataclass
class FieldRun:
    path: Path
    world: FieldWorld
    summary: FieldSummary


@dataclass
class Replayed:
    replay: FieldReplay
    messages: list[Decoded]

    def topic(self, name: str) -> list[Decoded]:
        return [m for m in self.messages if m.topic == name]


def simulate(world: FieldWorld, path: Path, *, seconds: float, seed: int = 0) -> FieldRun:
    summary = FieldSession(world, path, seed=seed, duration_s=seconds).run()
    return FieldRun(path, world, summary)


def replay(path: Path, **kw: Any) -> Replayed:
    r = FieldReplay(path, **kw)
    return Replayed(r, list(r.messages()))


def world_with(text_extra: str, name: str = "room") -> FieldWorld:
    """The built-in ``name`` world with TOML appended (faults, other settings)."""
    base = builtin_world(name)
    return parse_world(base.text + "\n" + text_extra, f"{name}+test.toml")


@pytest.fixture(scope="session")
def room_log(tmp_path_factory: pytest.TempPathFactory) -> FieldRun:
    path = tmp_path_factory.mktemp("field") / "room.mcap"
    return simulate(builtin_world("room"), path, seconds=ROOM_SECONDS)


@pytest.fixture(scope="session")
def room_replay(room_log: FieldRun) -> Replayed:
    return replay(room_log.path)


@pytest.fixture
def no_leftover(tmp_path: Path) -> Iterator[Path]:
    yield tmp_path
