"""Typed exceptions of the MCAP log layer. One root, :class:`LogError`."""

from __future__ import annotations


class LogError(Exception):
    """Root of every error raised by :mod:`logs`."""


class LogFileNotFoundError(LogError, FileNotFoundError):
    """The named log file (or directory) does not exist or is not a regular file."""


class NotMcapError(LogError):
    """The file does not start with the MCAP magic bytes."""


class TruncatedLogError(LogError):
    """The file ends inside a record or lacks its footer."""


class CorruptLogError(LogError):
    """A record is malformed (bad opcode, length beyond the file, bad CRC, ...)."""


class SchemaError(LogError):
    """A topic, schema or message does not match the registry."""


class RecorderError(LogError):
    """The recorder was misused (closed, bad configuration) or could not write."""
