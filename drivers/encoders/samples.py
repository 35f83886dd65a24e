"""What a wheel-frame decoder hands to odometry, and the decoder protocol.

Public API (stable)::

    WheelSample(frame_ns, kind, left, right, counter, counter_modulus,
                device_time_ms, device_time_modulus_ms, status, arbitration_id)
    class WheelFrameDecoder(Protocol):
        arbitration_ids: frozenset[int]
        kind: "ticks" | "speed"
        def decode(self, msg: can.Message) -> WheelSample | EncoderStatus | None
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, Protocol

import can

from hil_base.frozen import fast_init

if TYPE_CHECKING:
    from drivers.encoders.codec import EncoderStatus

WheelKind = Literal["ticks", "speed"]


@fast_init
@dataclass(frozen=True, slots=True)
class WheelSample:
    """One decoded wheel frame.

    ``left``/``right`` are raw tick counters (``kind="ticks"``, wrapping at ``tick_modulus``)
    or wheel surface speeds in m/s (``kind="speed"``, already scaled). ``frame_ns`` is the
    frame's timestamp (ns since epoch, from the transport). ``device_time_ms`` is the
    sender's own clock where the frame carries one.
    """

    frame_ns: int
    kind: WheelKind
    left: float
    right: float
    tick_modulus: int = 65536
    counter: int | None = None
    counter_modulus: int = 16
    device_time_ms: int | None = None
    device_time_modulus_ms: int = 65536
    status: int = 0
    arbitration_id: int = 0


class WheelFrameDecoder(Protocol):
    """Turns CAN frames into wheel samples; raises only :class:`drivers.errors.DecodeError`."""

    @property
    def arbitration_ids(self) -> frozenset[int]:
        """Ids this decoder consumes (used for bus filters)."""
        ...

    @property
    def kind(self) -> WheelKind:
        """Whether samples carry ticks or speeds."""
        ...

    def decode(self, msg: can.Message) -> WheelSample | EncoderStatus | None:
        """A sample, a board status, or None for a frame this decoder does not consume."""
        ...
