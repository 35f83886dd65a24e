"""Typed exceptions of the mocks and simulators. One root, :class:`MockError`."""

from __future__ import annotations


class MockError(Exception):
    """Root of every error raised by :mod:`hil_mocks`."""


class ReplayMismatchError(MockError, AssertionError):
    """A driver sent something a replay backend did not expect (strict checking)."""


class ReplayExhaustedError(MockError, EOFError):
    """A replay backend has no more recorded data to give."""
