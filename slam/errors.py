"""Typed exceptions of the SLAM layer. One root, :class:`SlamError`."""

from __future__ import annotations


class SlamError(Exception):
    """Root of every error raised by :mod:`slam`."""


class CovarianceError(SlamError, ValueError):
    """A covariance matrix is not symmetric positive definite where it must be."""


class ModelError(SlamError, ValueError):
    """A motion or observation model was given inputs of the wrong shape or value."""


class MapFileError(SlamError, ValueError):
    """A landmark or waypoint file cannot be read."""
