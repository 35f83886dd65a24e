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


class EmptyLogError(NotMcapError):
    """The file is empty (0 bytes)."""


class NotAFileError(LogError, IsADirectoryError):
    """The path names a directory (or another non-regular file), not a log file."""


class RecordLengthError(CorruptLogError):
    """A record declares a length larger than the whole file."""


class MessageDecodeError(LogError):
    """A message's bytes do not parse with its channel's schema."""


class RecoveryError(LogError):
    """``recover`` refused its arguments (output = input, output exists) or found nothing."""
