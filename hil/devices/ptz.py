"""The PTZ head as a device of ``hil record``: table ``[ptz]``.

Keys: ``protocol`` (``"visca"`` | ``"pelco-d"`` | ``"visca-ip"``), ``port`` (a tty path or
pyserial URL; for ``visca-ip`` the camera's ``host[:port]`` or ``udp://host:port``, port 52381
by default; ``"sim:pty"`` / ``"sim:udp"``: the simulator), ``profile`` (a bundled name or a
``.toml`` path), ``poll_rate_hz``, ``baudrate``, ``[ptz.driver]`` (every other
:class:`drivers.ptz.driver.PtzDriverConfig` key, e.g. ``address``, ``reply_timeout_s``),
``[ptz.sim]`` and ``[ptz.faults]`` (the simulated head: ``hil_mocks.sim.ptz.PtzSimConfig``,
``PtzFaultConfig``), ``optional``, ``enabled``. Raw bytes (serial) or datagrams (UDP) go to
``/ptz/serial/rx`` and ``/ptz/serial/tx`` through the tap; decoded topic: ``/ptz/state``
(``hil.PtzState``, :func:`ptz_state`: log time = when the answer arrived, publish time and
``stamp_ns`` = the driver's estimate of when the head was there).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import hil_mocks
from drivers.ptz.driver import PtzDriver, PtzDriverConfig, PtzPosition
from drivers.ptz.udp import open_udp, parse_udp_address
from drivers.transport import open_serial
from hil.config import ConfigFileError
from hil.devices.base import DeviceContext, DeviceKind, register, sub_table
from hil_mocks.sim.backends import PTZ_BACKENDS
from logs.schemas import PtzState

if TYPE_CHECKING:
    from hil_mocks.sim.rig import SimRig

TOPIC = "/ptz/state"
TOPIC_PREFIX = "/ptz"  # raw bytes: /ptz/serial/rx, /ptz/serial/tx
TOP_LEVEL_DRIVER_KEYS = ("protocol", "profile", "poll_rate_hz", "baudrate")


def ptz_state(event: PtzPosition) -> PtzState:
    """A polled position as the ``hil.PtzState`` message of ``/ptz/state``."""
    return PtzState(stamp_ns=event.stamp_ns, pan_rad=event.pan_rad, tilt_rad=event.tilt_rad,
                    zoom=event.zoom_ratio)


@register
class Ptz(DeviceKind[Any]):
    table = "ptz"
    health_key = "ptz"
    keys = frozenset({"port", *TOP_LEVEL_DRIVER_KEYS, "driver", "sim", "faults"})
    topics = {TOPIC: "ptz_states"}

    def __init__(self, cfg: dict[str, Any]) -> None:
        super().__init__(cfg)
        port = self.cfg.get("port")
        if not isinstance(port, str) or not port:
            raise ConfigFileError('[ptz] needs port = "sim:pty" | "sim:udp" | <tty path, URL '
                                  'or host:port>')
        driver_cfg = sub_table(self.cfg, "ptz", "driver")
        for key in TOP_LEVEL_DRIVER_KEYS:
            if key in self.cfg:
                if key in driver_cfg:
                    raise ConfigFileError(f"[ptz] {key} is given in [ptz] and [ptz.driver]")
                driver_cfg[key] = self.cfg[key]
        if port == "sim:udp":
            driver_cfg.setdefault("protocol", "visca-ip")
        self.driver_config = PtzDriverConfig.from_config(driver_cfg)
        self.profile = self.driver_config.load_profile()  # a bad profile fails before opening
        protocol = self.driver_config.protocol
        if port in PTZ_BACKENDS and (protocol == "visca-ip") != (port == "sim:udp"):
            raise ConfigFileError(f"[ptz] protocol {protocol!r} does not run on {port} "
                                  "(visca-ip: sim:udp; pelco-d, visca: sim:pty)")
        if port not in PTZ_BACKENDS and protocol == "visca-ip":
            parse_udp_address(port)  # ConfigError now, not at open
        self._url = port

    @property
    def simulated(self) -> bool:
        return self.cfg["port"] in PTZ_BACKENDS

    def attach_simulator(self, rig: SimRig) -> None:
        sim = sub_table(self.cfg, "ptz", "sim")
        sim.setdefault("protocol", self.driver_config.protocol)
        sim.setdefault("profile", self.driver_config.profile_name)  # the driver's head model
        sim.setdefault("address", self.driver_config.address)
        self._url = rig.add_ptz(self.cfg["port"], sim, sub_table(self.cfg, "ptz", "faults"))

    def describe(self) -> str:
        what = "UDP camera" if self.driver_config.protocol == "visca-ip" else "serial port"
        return f"PTZ head ({self.driver_config.protocol}) on {what} {self.cfg['port']}"

    def _open(self, ctx: DeviceContext) -> Any:
        if self.driver_config.protocol == "visca-ip":
            return open_udp(self._url, tap=ctx.tap, clock=ctx.clock, topic_prefix=TOPIC_PREFIX)
        return open_serial(self._url, tap=ctx.tap, clock=ctx.clock, topic_prefix=TOPIC_PREFIX,
                           baudrate=self.driver_config.baudrate, timeout=0,
                           write_timeout=self.driver_config.write_timeout_s)

    def open_transport(self, ctx: DeviceContext) -> Any:
        hil_mocks.install_serial_handlers()  # mcapreplay:// URLs
        return self._open(ctx)

    def build(self, ctx: DeviceContext, transport: Any | None) -> PtzDriver:
        hil_mocks.install_serial_handlers()
        publish = ctx.publish

        def on_event(event: PtzPosition) -> None:
            publish(TOPIC, ptz_state(event), log_time_ns=event.host_ns,
                    publish_time_ns=event.stamp_ns)

        return PtzDriver(transport, ctx.clock, self.driver_config, profile=self.profile,
                         port_factory=lambda: self._open(ctx), on_event=on_event,
                         label=self.label, sleep=ctx.sleep)
