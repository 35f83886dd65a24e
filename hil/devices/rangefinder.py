"""The ultrasonic rangefinder as a device of ``hil record``: table ``[ultrasound]``.

Keys: ``port`` (``"sim:pty"`` | a tty path or pyserial URL), ``baudrate``,
``[ultrasound.driver]`` (:class:`drivers.rangefinder.RangefinderConfig`), ``[ultrasound.sim]``
and ``[ultrasound.faults]`` (the simulated sensor), ``optional``, ``enabled``. Raw bytes go to
``/ultrasound/serial/rx`` through the tap; decoded topic: ``/ultrasound/range``
(``hil.UltrasoundRange``, :func:`ultrasound_range`; status codes 0 ok, 1 below_min,
2 no_target, 3 out_of_range, 4 invalid).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import serial

import hil_mocks
from drivers.rangefinder.codec import RangefinderConfig
from drivers.rangefinder.driver import RangeEvent, RangefinderDriver
from drivers.transport import open_serial
from hil.config import ConfigFileError
from hil.devices.base import DeviceContext, DeviceKind, register, sub_table
from hil_base.checks import Integer
from hil_mocks.sim.backends import SERIAL_BACKENDS
from logs.schemas import UltrasoundRange

if TYPE_CHECKING:
    from hil_mocks.sim.rig import SimRig

TOPIC = "/ultrasound/range"
TOPIC_PREFIX = "/ultrasound"  # raw bytes: /ultrasound/serial/rx
READ_TIMEOUT_S = 0.05


def ultrasound_range(event: RangeEvent) -> UltrasoundRange:
    """A reading as the ``hil.UltrasoundRange`` message of ``/ultrasound/range``."""
    return UltrasoundRange(stamp_ns=event.host_ns, range_m=event.range_m,
                           status=event.status.code)


@register
class Ultrasound(DeviceKind[serial.SerialBase]):
    table = "ultrasound"
    health_key = "rangefinder"
    keys = frozenset({"port", "baudrate", "driver", "sim", "faults"})
    topics = {TOPIC: "ranges"}

    def __init__(self, cfg: dict[str, Any]) -> None:
        super().__init__(cfg)
        port = self.cfg.get("port")
        if not isinstance(port, str):
            raise ConfigFileError('[ultrasound] needs port = "sim:pty" | <tty path or URL>')
        self.driver_config = RangefinderConfig.from_config(
            sub_table(self.cfg, "ultrasound", "driver"))
        baud = self.cfg.get("baudrate", self.driver_config.baudrate)
        try:
            self.baudrate = Integer("baud", ge=1).check(baud)
        except ValueError as exc:
            raise ConfigFileError(f"[ultrasound] baudrate must be {exc}, got {baud!r}") from None
        self._url = port

    @property
    def simulated(self) -> bool:
        return self.cfg["port"] in SERIAL_BACKENDS

    def attach_simulator(self, rig: SimRig) -> None:
        self._url = rig.add_rangefinder(sub_table(self.cfg, "ultrasound", "sim"),
                                        sub_table(self.cfg, "ultrasound", "faults"))

    def describe(self) -> str:
        return f"serial port {self.cfg['port']}"

    def _open(self, ctx: DeviceContext) -> serial.SerialBase:
        return open_serial(self._url, tap=ctx.tap, clock=ctx.clock, topic_prefix=TOPIC_PREFIX,
                           baudrate=self.baudrate, timeout=READ_TIMEOUT_S)

    def open_transport(self, ctx: DeviceContext) -> serial.SerialBase:
        hil_mocks.install_serial_handlers()  # mcapreplay:// URLs
        return self._open(ctx)

    def build(self, ctx: DeviceContext,
              transport: serial.SerialBase | None) -> RangefinderDriver:
        hil_mocks.install_serial_handlers()
        publish = ctx.publish

        def on_event(event: RangeEvent) -> None:
            publish(TOPIC, ultrasound_range(event), log_time_ns=event.host_ns)

        return RangefinderDriver(transport, ctx.clock, self.driver_config,
                                 port_factory=lambda: self._open(ctx), on_event=on_event,
                                 label=self.label)
