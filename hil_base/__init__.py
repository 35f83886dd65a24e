"""The bottom layer: time and tap types shared by drivers, logs, perception, slam and hil_mocks.

Standard library only, imports no other package of the project (tests/test_layers.py).

- :mod:`hil_base.clock`: ``Clock`` protocol, ``SystemClock``, ``ManualClock``;
- :mod:`hil_base.taps`: ``Direction``, the ``Tap`` protocol transports call for every raw CAN
  frame or serial chunk, and ``CanMessageLike`` (what a tap reads from a frame);
- :mod:`hil_base.ratelimit`: ``RateLimitedLog``, one log line per key and interval;
- :mod:`hil_base.owner`: a process's tag for its temporary names, and whether it is gone.

See docs/architecture.md ("The bottom layer").
"""

from hil_base.clock import Clock, ManualClock, SystemClock
from hil_base.taps import CanMessageLike, Direction, Tap

__all__ = ["CanMessageLike", "Clock", "Direction", "ManualClock", "SystemClock", "Tap"]
