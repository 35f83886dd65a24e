"""Typed errors of the PTZ codecs, state machines and profiles (all under :mod:`drivers.errors`).

Decoders raise only :class:`drivers.errors.DecodeError` or these subclasses of it:

- :class:`FrameError`: the bytes are not one well-formed frame (length, sync, terminator,
  header, a byte out of range);
- :class:`drivers.errors.ChecksumError`: a Pelco-D frame whose checksum does not match;
- :class:`UnknownMessageError`: a well-formed frame that is no message this codec knows.

Profiles raise :class:`ProfileError` (a :class:`drivers.errors.ConfigError` naming file and key);
a value a profile cannot convert (outside the head's range) raises :class:`PtzRangeError`.
The driver raises :class:`PtzCommandError` (and :class:`PtzTimeoutError`) for failed commands.
"""

from __future__ import annotations

from drivers.errors import ConfigError, DecodeError, DeviceTimeoutError, DriverError
from drivers.ptz.session import FailureReason


class FrameError(DecodeError):
    """Bytes that are not one well-formed frame of the protocol."""


class UnknownMessageError(DecodeError):
    """A well-formed frame that is not a message the codec knows (counted, never fatal)."""


class ProfileError(ConfigError):
    """A model profile file is missing, unreadable or has a bad key (the message names both)."""


class PtzRangeError(DriverError, ValueError):
    """A pan, tilt, zoom or speed outside what the head's profile allows."""


class PointingUnavailableError(DriverError, LookupError):
    """No pointing estimate at the asked time (no samples, a gap, or past the extrapolation
    limit)."""


class PtzCommandError(DriverError):
    """A PTZ command failed: the camera refused it, it timed out, or the link went down.
    ``reason`` is the state machine's :class:`~drivers.ptz.session.FailureReason` (None for a
    failure of the driver's own, e.g. the link was down or the driver stopped)."""

    def __init__(self, message: str, *, kind: str = "", reason: FailureReason | None = None,
                 status: int | None = None) -> None:
        super().__init__(message)
        self.kind = kind
        self.reason = reason
        self.status = status


class PtzTimeoutError(PtzCommandError, DeviceTimeoutError):
    """A PTZ command got no reply or no completion in time."""
