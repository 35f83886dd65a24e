"""Typed exceptions of the mocks and simulators. One root, :class:`MockError`."""

from __future__ import annotations


class MockError(Exception):
    """Root of every error raised by :mod:`hil_mocks`."""


class ReplayMismatchError(MockError, AssertionError):
    """A driver sent something a replay backend did not expect (strict checking)."""


class ReplayExhaustedError(MockError, EOFError):
    """A replay backend has no more recorded data to give."""


class ReplayConfigError(MockError, ValueError):
    """A replay backend was given a bad option (URL grammar, rate, end policy, topic)."""


class ReplaySourceError(MockError, OSError):
    """The log a replay backend reads is missing or holds nothing usable on the topic."""

    @classmethod
    def of(cls, path: object, exc: BaseException) -> ReplaySourceError:
        """``path: reason``, without naming the path twice when the reason starts with it."""
        text, where = str(exc), str(path)
        return cls(text if text.startswith(where) else f"{where}: {text}")


class SimConfigError(MockError, ValueError):
    """A simulator or fault-injection configuration is wrong (unknown key, bad value)."""


class PtyError(MockError, OSError):
    """A pseudo-terminal could not be opened, or was used while unplugged or closed."""


class CanLogFormatError(MockError, ValueError):
    """A CAN log file has a format python-can (with the ``.mcap`` plug-in) cannot handle."""


class DbcError(MockError, ValueError):
    """A DBC file cannot be parsed."""


class EmptyCanLogError(CanLogFormatError):
    """A CAN log holds no frames (an empty file, or a log with a header and nothing else)."""
