"""MCAP logging for the whole stack: topics and schemas, recorder, reader, recovery.

``Recorder`` writes, ``read_messages`` reads (log-time order across files), ``recover`` turns a
truncated or damaged file into a complete one. See docs/logging.md.
"""

from logs.reader import LogRecord, MessageStream, ReadReport, read_messages
from logs.recorder import Recorder, RecorderStats
from logs.recover import RecoveryReport, recover
from logs.topics import TOPICS, TopicSpec

__all__ = [
    "TOPICS",
    "LogRecord",
    "MessageStream",
    "ReadReport",
    "Recorder",
    "RecorderStats",
    "RecoveryReport",
    "TopicSpec",
    "read_messages",
    "recover",
]
