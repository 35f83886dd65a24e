"""The simulated backends' names a device table may give (``can = "sim:slcan"``, ...), apart
from :mod:`hil_mocks.sim.rig` so that a device's config check does not import the simulators."""

CAN_BACKENDS = ("sim:slcan", "sim:virtual")
SERIAL_BACKENDS = ("sim:pty",)
CAMERA_BACKENDS = ("sim:render",)
PTZ_BACKENDS = ("sim:pty", "sim:udp")  #: sim:udp = VISCA over IP on 127.0.0.1
