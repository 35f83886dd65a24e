"""The wheel encoders as a device of ``hil record``: table ``[encoders]``.

Keys: ``can`` (``"sim:slcan"`` | ``"sim:virtual"`` | a python-can config string),
``[encoders.driver]`` (:class:`drivers.encoders.EncoderDriverConfig`), ``[encoders.sim]`` and
``[encoders.faults]`` (the simulated board), ``optional``, ``enabled``. Decoded topic:
``/odometry/wheels`` (``hil.WheelOdometry``, :func:`wheel_odometry`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import can

from drivers.encoders import EncoderDriver, EncoderDriverConfig, OdometryEvent
from drivers.transport import open_can, parse_can_config
from hil.config import ConfigFileError
from hil.devices.base import DeviceContext, DeviceKind, Publish, register, sub_table
from hil_mocks.sim.backends import CAN_BACKENDS
from logs.schemas import WheelOdometry

if TYPE_CHECKING:
    from hil_mocks.sim.rig import SimRig

TOPIC = "/odometry/wheels"


def wheel_odometry(event: OdometryEvent, error_count: int) -> WheelOdometry:
    """An odometry event as the ``hil.WheelOdometry`` message of ``/odometry/wheels``."""
    return WheelOdometry(
        stamp_ns=event.host_ns, left_ticks=int(event.left_raw), right_ticks=int(event.right_raw),
        left_speed_mps=event.v_left_mps, right_speed_mps=event.v_right_mps, v_mps=event.v_mps,
        omega_radps=event.omega_radps, dx_m=event.dx_m, dy_m=event.dy_m,
        dtheta_rad=event.dtheta_rad, covariance=tuple(event.covariance),
        status_flags=event.status, frame_counter=-1 if event.counter is None else event.counter,
        error_count=error_count, bridged_gap_s=event.bridged_gap_s,
        unbridged_gap_s=event.unbridged_gap_s,
    )


class _Publisher:
    """The driver's ``on_event``: converts and publishes, with the driver's error count."""

    def __init__(self, publish: Publish) -> None:
        self.publish = publish
        self.driver: EncoderDriver | None = None

    def __call__(self, event: OdometryEvent) -> None:
        errors = self.driver.frame_error_count() if self.driver is not None else 0
        self.publish(TOPIC, wheel_odometry(event, errors), log_time_ns=event.host_ns,
                     publish_time_ns=event.frame_ns or None)


@register
class Encoders(DeviceKind[can.BusABC]):
    table = "encoders"
    health_key = "encoders"
    keys = frozenset({"can", "driver", "sim", "faults"})
    topics = {TOPIC: "odometry"}

    def __init__(self, cfg: dict[str, Any]) -> None:
        super().__init__(cfg)
        can_cfg = self.cfg.get("can")
        if not isinstance(can_cfg, str):
            raise ConfigFileError('[encoders] needs can = "sim:slcan" | "sim:virtual" | '
                                  '"<interface>:<channel>"')
        self.driver_config = EncoderDriverConfig.from_config(
            sub_table(self.cfg, "encoders", "driver"))
        self._sim_backend = can_cfg if can_cfg in CAN_BACKENDS else None
        self._can: str | dict[str, Any] = can_cfg
        if self._sim_backend is None:
            interface = parse_can_config(can_cfg)["interface"]
            if interface not in can.VALID_INTERFACES:
                raise ConfigFileError(f"[encoders] can: unknown CAN interface {interface!r}")

    @property
    def simulated(self) -> bool:
        return self._sim_backend is not None

    def attach_simulator(self, rig: SimRig) -> None:
        assert self._sim_backend is not None
        self._can = rig.add_encoder_board(self._sim_backend,
                                          sub_table(self.cfg, "encoders", "sim"),
                                          sub_table(self.cfg, "encoders", "faults"))

    def describe(self) -> str:
        return f"CAN bus {self.cfg['can']}"

    def open_transport(self, ctx: DeviceContext) -> can.BusABC:
        return open_can(self._can, tap=ctx.tap)

    def build(self, ctx: DeviceContext, transport: can.BusABC | None) -> EncoderDriver:
        publisher = _Publisher(ctx.publish)
        can_cfg, tap = self._can, ctx.tap
        driver = EncoderDriver(transport, ctx.clock, self.driver_config,
                               bus_factory=lambda: open_can(can_cfg, tap=tap),
                               on_event=publisher, label=self.label)
        publisher.driver = driver
        return driver
