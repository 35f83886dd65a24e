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


class StreamError(SlamError, ValueError):
    """A step of a stream (motion or observation set) that cannot be used: a bad value, a
    missing covariance; the message names the argument."""


class StreamOrderError(StreamError):
    """A step earlier than the step before it: a stream must be in time order."""
