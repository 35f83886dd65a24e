"""Shared fixtures. Tests import the installed project.

Where data comes from (docs/architecture.md, "Data"):
- ``third_party_data``: ``tests/data/third_party/``, redistributable files written by others,
  vendored with their licences (its README.md names each file's source, licence and use).
- ``shared_data``: ``../shared/data`` or ``$HIL_SHARED_DATA``, files that may not be
  redistributed (GPL, or no licence). Skips when the folder is absent; every test that uses it
  is marked ``realdata``, so ``pytest -m "not realdata"`` is the suite that stands alone.
- ``sim_can_log``: a candump log written by the project's own simulated encoder board, the
  generated stand-in for the real CAN log.
"""

from __future__ import annotations

import os
import signal
from dataclasses import dataclass
from pathlib import Path

import can
import pytest

PROJECT_ROOT = Path(__file__).resolve().parents[1]
THIRD_PARTY_DATA = Path(__file__).resolve().parent / "data" / "third_party"
SHARED_DATA = Path(os.environ.get("HIL_SHARED_DATA") or PROJECT_ROOT.parent / "shared" / "data")
REALDATA = "realdata"  # the marker (registered in pyproject.toml)


def _default_stop_signals() -> None:
    """Tests send SIGINT and SIGHUP to the commands they start. A suite run from ``nohup`` or
    a background job (``cmd &`` in a script) starts with SIGHUP or SIGINT ignored, and its
    children inherit that: the commands would, by design, keep running (docs: ``nohup hil
    record`` keeps recording). So the suite puts both back to their defaults for its children;
    pytest's own Ctrl-C handling is Python's default handler."""
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if signal.getsignal(signal.SIGHUP) is signal.SIG_IGN:
        signal.signal(signal.SIGHUP, signal.SIG_DFL)


_default_stop_signals()


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark every test whose fixture closure contains ``shared_data`` as ``realdata``."""
    for item in items:
        if "shared_data" in getattr(item, "fixturenames", ()):
            item.add_marker(REALDATA)


@pytest.fixture(scope="session")
def third_party_data() -> Path:
    """The vendored third-party files (tests/data/third_party), part of the repository."""
    if not THIRD_PARTY_DATA.is_dir():
        pytest.fail(f"vendored data missing at {THIRD_PARTY_DATA}: the checkout is incomplete")
    return THIRD_PARTY_DATA


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real data written by others (../shared/data, or $HIL_SHARED_DATA); skips if absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"shared data folder {SHARED_DATA} not found (set HIL_SHARED_DATA)")
    return SHARED_DATA


#: The simulated log: 30 s of the encoder board, unplugged (silent) for 2.5 s in the middle
SIM_LOG_DURATION_S = 30.0
SIM_LOG_UNPLUG_S = (12.0, 2.5)  # (start, duration)
SIM_LOG_START_NS = 1_700_000_000_000_000_000
SIM_LOG_SEED = 11
SIM_LOG_CHANNEL = "can0"


@dataclass(frozen=True)
class SimCanLog:
    """A candump ``-L`` log of the simulated encoder board (hil_mocks), with its truth.

    ``frames``: what the board sent, in order. ``travel_m``: the true cumulative wheel travel
    (left, right) in metres at each simulation tick, keyed by the tick's time in ns.
    """

    path: Path
    frames: tuple[can.Message, ...]
    travel_m: dict[int, tuple[float, float]]
    ticks_per_rev: int
    wheel_radius_m: float
    track_width_m: float


class _TravelTruth:
    """A simulation device that integrates the wheel travel of every tick."""

    def __init__(self) -> None:
        self.left_m = 0.0
        self.right_m = 0.0
        self.at_ns: dict[int, tuple[float, float]] = {}

    def on_tick(self, sim: object, travel: object) -> None:
        self.left_m += travel.left_m  # type: ignore[attr-defined]
        self.right_m += travel.right_m  # type: ignore[attr-defined]
        self.at_ns[sim.t_ns] = (self.left_m, self.right_m)  # type: ignore[attr-defined]


def write_sim_can_log(path: Path) -> SimCanLog:
    """Run the simulated encoder board and write what it sent as a candump ``-L`` log."""
    from hil_mocks.faults import FaultConfig, FaultInjector
    from hil_mocks.motion import DiffDriveParams, RobotMotion
    from hil_mocks.sim.encoder_board import EncoderBoardConfig, EncoderBoardSim
    from hil_mocks.sim.links import ListFrameLink
    from hil_mocks.sim.simulation import Simulation
    from hil_mocks.world import World

    world = World.rectangle_room(6.0, 4.0)
    params = DiffDriveParams()
    sim = Simulation(world, RobotMotion(params, world.bounds, seed=SIM_LOG_SEED),
                     start_ns=SIM_LOG_START_NS)
    link = ListFrameLink()
    board_cfg = EncoderBoardConfig(wheel_radius_m=params.wheel_radius_m)
    sim.add(EncoderBoardSim(link, board_cfg,
                            FaultInjector(FaultConfig(unplug=(SIM_LOG_UNPLUG_S,)))))
    truth = _TravelTruth()
    sim.add(truth)
    sim.run_until(SIM_LOG_START_NS + round(SIM_LOG_DURATION_S * 1e9))
    # can-utils' candump -L lines, as the real log has them (python-can's CanutilsLogWriter
    # appends a direction flag " R"/" T" that drivers.canlog does not accept)
    path.write_text("".join(f"({m.timestamp:.6f}) {SIM_LOG_CHANNEL} "
                            f"{m.arbitration_id:03X}#{bytes(m.data).hex().upper()}\n"
                            for m in link.frames))
    return SimCanLog(path, tuple(link.frames), truth.at_ns, board_cfg.ticks_per_rev,
                     params.wheel_radius_m, params.track_width_m)


@pytest.fixture(scope="session")
def sim_can_log(tmp_path_factory: pytest.TempPathFactory) -> SimCanLog:
    """The simulated encoder board's candump log (written once per session)."""
    return write_sim_can_log(tmp_path_factory.mktemp("simlog") / "encoder_board.log")
