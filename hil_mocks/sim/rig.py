"""Build the simulated devices of a config (the ``[sim]``, ``[encoders.*]``, ``[ultrasound.*]``
tables of ``hil record``) and run them in real time.

A :class:`SimRig` owns the simulation, its links (SLCAN adapter on a pty or the virtual bus for
the encoder board; a pty for the rangefinder) and a :class:`RealTimeRunner`; it tells the
driver side what to open (:meth:`SimRig.can_config`, :attr:`SimRig.serial_path`).
"""

from __future__ import annotations

import tempfile
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType
from typing import Any

from hil_mocks.errors import SimConfigError
from hil_mocks.faults import FaultConfig, FaultInjector
from hil_mocks.motion import DiffDriveParams, RobotMotion
from hil_mocks.pty import PtyDevice
from hil_mocks.sim.encoder_board import EncoderBoardConfig, EncoderBoardSim
from hil_mocks.sim.links import SlcanPtyLink, VirtualBusLink
from hil_mocks.sim.rangefinder import RangefinderConfig, RangefinderSim
from hil_mocks.sim.runner import Pollable, RealTimeRunner
from hil_mocks.sim.simulation import Simulation
from hil_mocks.world import World

CAN_BACKENDS = ("sim:slcan", "sim:virtual")
SERIAL_BACKENDS = ("sim:pty",)


def _table(cfg: Mapping[str, Any], key: str) -> Mapping[str, Any]:
    value = cfg.get(key, {})
    if not isinstance(value, Mapping):
        raise SimConfigError(f"[{key}] must be a table")
    return value


class SimRig:
    """The simulated robot's devices for one session. Context manager; ``close`` idempotent."""

    def __init__(
        self,
        sim_cfg: Mapping[str, Any],
        *,
        start_ns: int,
        encoder_backend: str | None,
        encoder_cfg: Mapping[str, Any] | None = None,
        encoder_faults: Mapping[str, Any] | None = None,
        rangefinder: bool = False,
        rangefinder_cfg: Mapping[str, Any] | None = None,
        rangefinder_faults: Mapping[str, Any] | None = None,
        workdir: str | Path | None = None,
    ) -> None:
        unknown = set(sim_cfg) - {"seed", "world", "robot", "tick_ms"}
        if unknown:
            raise SimConfigError(f"unknown [sim] keys: {sorted(unknown)}")
        if encoder_backend is not None and encoder_backend not in CAN_BACKENDS:
            raise SimConfigError(f"simulated CAN backend must be one of {CAN_BACKENDS}")
        seed = sim_cfg.get("seed", 0)
        if not isinstance(seed, int):
            raise SimConfigError(f"[sim] seed must be an integer, got {seed!r}")
        world = World.from_mapping(_table(sim_cfg, "world"))
        robot = DiffDriveParams.from_mapping(_table(sim_cfg, "robot"))
        tick_ms = sim_cfg.get("tick_ms", 10)
        if not isinstance(tick_ms, int) or tick_ms <= 0:
            raise SimConfigError(f"[sim] tick_ms must be a positive integer, got {tick_ms!r}")
        self.sim = Simulation(world, RobotMotion(robot, world.bounds, seed=seed),
                              start_ns=start_ns, tick_ns=tick_ms * 1_000_000)
        self._tmp = None if workdir is not None else tempfile.TemporaryDirectory(prefix="hilsim")
        self.workdir = Path(workdir if workdir is not None else self._tmp.name)  # type: ignore[union-attr]
        self.encoder_link: SlcanPtyLink | VirtualBusLink | None = None
        self.board: EncoderBoardSim | None = None
        self.rangefinder_pty: PtyDevice | None = None
        self.rangefinder: RangefinderSim | None = None
        self.virtual_channel = f"hil-sim-{id(self):x}"
        polled: list[Pollable] = []
        try:
            if encoder_backend is not None:
                board_cfg = dict(encoder_cfg or {})
                board_cfg.setdefault("wheel_radius_m", robot.wheel_radius_m)
                cfg = EncoderBoardConfig.from_mapping(board_cfg)
                faults = FaultInjector(FaultConfig.from_mapping(encoder_faults or {}))
                if encoder_backend == "sim:slcan":
                    self.encoder_link = SlcanPtyLink(self.workdir / "ttyCAN0")
                else:
                    self.encoder_link = VirtualBusLink(self.virtual_channel)
                self.board = EncoderBoardSim(self.encoder_link, cfg, faults)
                self.encoder_link.on_frame = self.board.handle
                self.sim.add(self.board)
                polled.append(self.encoder_link)
            if rangefinder:
                rcfg = RangefinderConfig.from_mapping(rangefinder_cfg or {})
                rfaults = FaultInjector(FaultConfig.from_mapping(rangefinder_faults or {}))
                self.rangefinder_pty = PtyDevice(self.workdir / "ttyUS0")
                self.rangefinder = RangefinderSim(self.rangefinder_pty, rcfg, rfaults)
                self.sim.add(self.rangefinder)
        except BaseException:
            self.close()
            raise
        self.runner = RealTimeRunner(self.sim, polled)
        self._closed = False

    def can_config(self) -> dict[str, Any]:
        """``can.Bus`` keyword arguments that reach the simulated encoder board."""
        if isinstance(self.encoder_link, SlcanPtyLink):
            return {"interface": "slcan", "channel": self.encoder_link.path, "bitrate": 500_000,
                    "sleep_after_open": 0}
        if isinstance(self.encoder_link, VirtualBusLink):
            return {"interface": "virtual", "channel": self.virtual_channel}
        raise SimConfigError("no simulated encoder board in this rig")

    @property
    def serial_path(self) -> str:
        if self.rangefinder_pty is None:
            raise SimConfigError("no simulated rangefinder in this rig")
        return self.rangefinder_pty.path

    def fault_counts(self) -> dict[str, Any]:
        """Injected faults per device, and how many frames/readings each device sent."""
        out: dict[str, Any] = {}
        if self.board is not None:
            out["encoder_board"] = vars(self.board.faults.counts).copy()
            out["encoder_board"]["frames_sent"] = self.board.frames_sent
            if isinstance(self.encoder_link, SlcanPtyLink):
                counters = self.encoder_link.engine.counters
                out["encoder_board"]["adapter_closed_drops"] = counters.frames_dropped_closed
        if self.rangefinder is not None:
            out["rangefinder"] = vars(self.rangefinder.faults.counts).copy()
            out["rangefinder"]["readings_sent"] = self.rangefinder.readings_sent
        return out

    def start(self) -> SimRig:
        self.runner.start()
        return self

    def close(self) -> None:
        if getattr(self, "_closed", False):
            return
        self._closed = True
        runner = getattr(self, "runner", None)
        if runner is not None:
            runner.stop()
        if self.encoder_link is not None:
            self.encoder_link.close()
        if self.rangefinder_pty is not None:
            self.rangefinder_pty.close()
        if self._tmp is not None:
            self._tmp.cleanup()

    def __enter__(self) -> SimRig:
        return self

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
