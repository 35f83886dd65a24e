"""Typed errors of the dataset importers: one root, :class:`DatasetError` (a ``MockError``)."""

from __future__ import annotations

from pathlib import Path

from hil_mocks.errors import MockError


class DatasetError(MockError, ValueError):
    """Root of every error of :mod:`hil_mocks.datasets`: a dataset that cannot be imported."""


class DatasetFileError(DatasetError):
    """A dataset directory or file is missing, unreadable, empty, or a robot is not there."""


class DatasetLineError(DatasetError):
    """A malformed line: ``path``, 1-based ``line`` and ``reason`` (one line of text)."""

    def __init__(self, path: Path, line: int, reason: str, hint: str = "") -> None:
        self.path = path
        self.line = line
        self.reason = reason
        super().__init__(f"{path}:{line}: {reason}{hint}")


class NoiseEstimateError(DatasetError):
    """Too few measurements with ground truth to estimate a noise model."""
