"""Simulated time: fixed ticks of the robot's motion, fanned out to devices.

``step(dt_s)`` accumulates integer nanoseconds and runs whole ticks only, so stepping 1 s at
once or in 100 steps of 10 ms gives the same frames, bit for bit.
"""

from __future__ import annotations

from typing import Protocol

from hil_mocks.errors import SimConfigError
from hil_mocks.motion import Pose2D, WheelTravel
from hil_mocks.world import World


class Motion(Protocol):
    """What a simulation steps: :class:`hil_mocks.motion.RobotMotion` (random waypoints) or
    :class:`hil_mocks.sim.route.RouteMotion` (a route)."""

    pose: Pose2D
    v_mps: float
    omega_radps: float

    def step(self, dt_s: float) -> WheelTravel: ...


class Device(Protocol):
    def on_tick(self, sim: Simulation, travel: WheelTravel) -> None: ...


class Simulation:
    """A robot in a world, advanced in ticks of ``tick_ns``; time starts at ``start_ns``."""

    def __init__(
        self,
        world: World,
        motion: Motion,
        *,
        start_ns: int = 0,
        tick_ns: int = 10_000_000,
    ) -> None:
        if tick_ns <= 0:
            raise SimConfigError(f"tick_ns must be > 0, got {tick_ns}")
        self.world = world
        self.motion = motion
        self.start_ns = int(start_ns)
        self.tick_ns = int(tick_ns)
        self.t_ns = self.start_ns
        self.ticks = 0
        self._pending_ns = 0
        self.devices: list[Device] = []

    @property
    def elapsed_s(self) -> float:
        return (self.t_ns - self.start_ns) / 1e9

    @property
    def elapsed_ns(self) -> int:
        return self.t_ns - self.start_ns

    def add(self, device: Device) -> None:
        self.devices.append(device)

    def step(self, dt_s: float) -> int:
        """Advance by ``dt_s`` seconds (whole ticks run; the rest carries over); ticks run."""
        if dt_s < 0:
            raise SimConfigError(f"cannot step back in time ({dt_s} s)")
        self._pending_ns += round(dt_s * 1e9)
        n = 0
        while self._pending_ns >= self.tick_ns:
            self._pending_ns -= self.tick_ns
            self._tick()
            n += 1
        return n

    def run_until(self, t_ns: int) -> int:
        """Run whole ticks until simulated time reaches ``t_ns``."""
        n = 0
        while self.t_ns + self.tick_ns <= t_ns:
            self._tick()
            n += 1
        return n

    def _tick(self) -> None:
        travel = self.motion.step(self.tick_ns / 1e9)
        self.t_ns += self.tick_ns
        self.ticks += 1
        for device in self.devices:
            device.on_tick(self, travel)
