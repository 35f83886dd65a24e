"""Devices of ``hil record``: one registered :class:`~hil.devices.base.DeviceKind` per config
table (``[encoders]``, ``[ultrasound]``, ``[ptz]``, ``[camera]``). Adding a device = one module
here with one ``@register`` class (docs/architecture.md, "Devices").
"""

from hil.devices import camera, encoders, ptz, rangefinder
from hil.devices.base import DEVICE_KINDS, DeviceContext, DeviceKind, Publish, register

__all__ = ["DEVICE_KINDS", "DeviceContext", "DeviceKind", "Publish", "camera", "encoders",
           "ptz", "rangefinder", "register"]
