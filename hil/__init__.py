"""Thin composition layer: the ``hil`` command, config loading, runtime wiring. No domain logic."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("hil-slam-stack")
except PackageNotFoundError:  # pragma: no cover - running from a source tree without install
    __version__ = "0.0.0"
