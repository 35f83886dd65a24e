"""Typed exceptions of perception. One root, :class:`PerceptionError`."""

from __future__ import annotations


class PerceptionError(Exception):
    """Root of every error raised by :mod:`perception`."""
