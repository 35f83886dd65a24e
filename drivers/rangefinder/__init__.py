"""Ultrasonic rangefinder (MaxBotix-style ``R<digits>\\r`` serial protocol).

Submodules: :mod:`.codec` (frames, config, status), :mod:`.framer` (stream resync),
:mod:`.driver` (lifecycle, poll/start, counters). Names re-exported here are the stable API.
"""

from drivers.rangefinder.codec import RangefinderConfig, RangeFrame, RangeStatus
from drivers.rangefinder.driver import RangeEvent, RangefinderDriver, RangefinderHealth
from drivers.rangefinder.framer import FramedPacket, StartTerminatorFramer

__all__ = [
    "FramedPacket", "RangeEvent", "RangeFrame", "RangeStatus", "RangefinderConfig",
    "RangefinderDriver", "RangefinderHealth", "StartTerminatorFramer",
]
