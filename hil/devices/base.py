"""The device seam of the composition layer: one :class:`DeviceKind` per kind of device,
registered once under the name of its config table.

Public API (stable)::

    class Publish(Protocol): (topic, message, *, log_time_ns, publish_time_ns=None) -> bool
    DeviceContext(clock, tap, publish, rig, sleep)  # what a kind builds its driver from
    class DeviceKind(ABC, Generic[T]):           # T: the transport (can.BusABC, SerialBase, ...)
        table, health_key, keys, topics          # class attributes (see below)
        __init__(cfg)                            # checks the table; raises at once if bad
        optional -> bool                         # `optional = true` in the table
        simulated -> bool; attach_simulator(rig)  # the table asks for a simulator
        describe() -> str                        # the transport, for messages
        open_transport(ctx) -> T                 # once, at start; TransportError if missing
        build(ctx, transport: T | None) -> Device  # the driver; its events go to ctx.publish
    DEVICE_KINDS: dict[str, type[DeviceKind]]    # table name -> kind
    register(kind) -> kind                       # class decorator; one entry per kind

A session (``hil.runtime.RecordSession``) builds every kind whose table is in the config,
attaches the simulators the tables ask for, opens each transport once (a missing device is an
error unless ``optional = true``; an optional one starts closed and is retried with back-off by
its driver), builds the drivers and starts them. It knows nothing device-specific: diagnostics
come from ``Device.health()`` (``fault_count()``, ``activity()``, ``as_dict()``), decoded topics
and their count labels from :attr:`DeviceKind.topics`. Conversions from a driver's events to
log messages live in the kind's module (``hil/devices/<kind>.py``), next to the device.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Generic, Protocol, TypeVar

from drivers.device import Device
from hil.config import ConfigFileError
from hil_base.clock import Clock
from hil_base.taps import Tap

if TYPE_CHECKING:  # the simulators are imported where a rig is made (hil record, hil run)
    from hil_mocks.sim.rig import SimRig

T = TypeVar("T")

COMMON_KEYS = frozenset({"enabled", "optional"})


class Publish(Protocol):
    """Write one decoded message to the session's log; False if it could not be written."""

    def __call__(self, topic: str, message: Any, *, log_time_ns: int,
                 publish_time_ns: int | None = None) -> bool: ...


@dataclass(frozen=True)
class DeviceContext:
    """What a device kind builds its driver from."""

    clock: Clock
    tap: Tap
    publish: Publish
    rig: SimRig | None = None
    #: how a driver waits in a blocking call without its thread (``PtzDriver``'s ``sleep``):
    #: a stepped run passes one that moves its manual clock
    sleep: Callable[[float], None] = time.sleep


def sub_table(cfg: Mapping[str, Any], table: str, key: str) -> dict[str, Any]:
    """``cfg[key]`` as a dict (``{}`` if absent); ConfigFileError naming ``[table.key]``."""
    value = cfg.get(key, {})
    if not isinstance(value, Mapping):
        raise ConfigFileError(f"[{table}.{key}] must be a table")
    return dict(value)


class DeviceKind(ABC, Generic[T]):
    """One kind of device: its config table, how to open its transport and build its driver.

    Class attributes of a kind:

    - ``table``: the config table's name (``"encoders"``);
    - ``health_key``: its key in ``/diagnostics`` (``"encoders"``);
    - ``keys``: the keys its table may hold besides ``enabled`` and ``optional``;
    - ``topics``: decoded topic -> the label the session counts it under
      (``{"/odometry/wheels": "odometry"}``).
    """

    table: ClassVar[str]
    health_key: ClassVar[str]
    keys: ClassVar[frozenset[str]]
    topics: ClassVar[Mapping[str, str]]

    def __init__(self, cfg: Mapping[str, Any]) -> None:
        if not isinstance(cfg, Mapping):
            raise ConfigFileError(f"[{self.table}] must be a table")
        unknown = set(cfg) - self.keys - COMMON_KEYS
        if unknown:
            raise ConfigFileError(f"unknown keys in [{self.table}]: {sorted(unknown)}")
        optional = cfg.get("optional", False)
        if not isinstance(optional, bool):
            raise ConfigFileError(f"[{self.table}] optional must be true or false, "
                                  f"got {optional!r}")
        self.cfg = dict(cfg)
        self.optional = optional

    @property
    def label(self) -> str:
        """How log lines name this device: ``[table] <transport>``."""
        return f"[{self.table}] {self.describe()}"

    @property
    def simulated(self) -> bool:
        """True when the table asks for a simulator instead of hardware."""
        return False

    def attach_simulator(self, rig: SimRig) -> None:
        """Add this device's simulator to ``rig`` (called before :meth:`open_transport`)."""
        raise NotImplementedError(f"[{self.table}] has no simulator")

    @abstractmethod
    def describe(self) -> str:
        """The transport, for messages (``CAN bus slcan:/dev/ttyACM0``)."""

    @abstractmethod
    def open_transport(self, ctx: DeviceContext) -> T:
        """Open the transport once, tapped; raise ``TransportError`` naming it if missing."""

    @abstractmethod
    def build(self, ctx: DeviceContext, transport: T | None) -> Device:
        """The driver over ``transport`` (None: it opens it itself, retrying with back-off),
        with a factory to reopen it, its events converted and handed to ``ctx.publish``."""


DEVICE_KINDS: dict[str, type[DeviceKind[Any]]] = {}


def register(kind: type[DeviceKind[Any]]) -> type[DeviceKind[Any]]:
    """Register a kind under its table name (once)."""
    if kind.table in DEVICE_KINDS and DEVICE_KINDS[kind.table] is not kind:
        raise ValueError(f"a device kind is already registered for [{kind.table}]")
    DEVICE_KINDS[kind.table] = kind
    return kind
