"""What the PTZ command state machines take and give: tickets, events, failure reasons, counters.

The state machines (:mod:`.visca_session`, :mod:`.pelco_session`) are sans-IO: the caller
passes bytes and the time in, and writes out the bytes they return. All three share::

    submit(command, now_ns, *, timeout_ns=None) -> Submitted   # .data: bytes to send now
    feed(data, now_ns) -> list[Event]                           # bytes read from the device
    poll(now_ns) -> list[Event]                                 # timeouts, retries, releases
    reset(now_ns, reason) -> list[Event]                        # after (re)opening the port
    next_deadline_ns() -> int | None                            # when poll() has work next

Events: :class:`Send` (write ``data`` now: a queued message released, a retry, a resync
message), :class:`Acknowledged`, :class:`Completed`, :class:`Answered`, :class:`Failed`
(with a :class:`FailureReason`), :class:`LinkReset`, :class:`LinkReady`. Events caused by
``submit`` (commands superseded by a stop) come out of the next ``feed`` or ``poll``.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from hil_base.frozen import fast_init


class FailureReason(StrEnum):
    TIMEOUT = "timeout"  #: no reply / completion in time (after any retransmissions)
    NOT_EXECUTABLE = "not_executable"  #: VISCA 41: not possible in the camera's current mode
    SYNTAX = "syntax"  #: VISCA 02: the camera does not know the command
    MESSAGE_LENGTH = "message_length"  #: VISCA 01
    BUFFER_FULL = "buffer_full"  #: VISCA 03, after the bounded retries
    CANCELED = "canceled"  #: VISCA 04: cancelled by a CommandCancel
    NO_SOCKET = "no_socket"  #: VISCA 05: the CommandCancel found nothing to cancel
    DEVICE_ERROR = "device_error"  #: any other error code
    BAD_ANSWER = "bad_answer"  #: an inquiry answer that does not parse for its inquiry
    SEQUENCE = "sequence"  #: VISCA over IP: the camera reported a sequence/message error
    LINK_RESET = "link_reset"  #: the link was reset (lost coherence, or the port reopened)
    SUPERSEDED = "superseded"  #: not sent (or not retried) because a stop came after it


@fast_init
@dataclass(frozen=True, slots=True)
class Submitted:
    """What ``submit`` returns: the ticket and the bytes to write now (b"" while queued)."""

    ticket: int
    data: bytes
    awaits_reply: bool = True  #: False for fire-and-forget commands (Pelco-D has no ACK)


@fast_init
@dataclass(frozen=True, slots=True)
class Send:
    """Write ``data`` to the device now (``why``: release, retry, retransmit, resync)."""

    ticket: int | None
    data: bytes
    why: str


@fast_init
@dataclass(frozen=True, slots=True)
class Acknowledged:
    ticket: int
    command: Any
    socket: int


@fast_init
@dataclass(frozen=True, slots=True)
class Completed:
    """The command finished. ``confirmed`` False: the camera said it had executed it without
    sending its completion (VISCA over IP, a retransmission answered by ERROR 0F 01)."""

    ticket: int
    command: Any
    confirmed: bool = True


@fast_init
@dataclass(frozen=True, slots=True)
class Answered:
    """An inquiry / query answered; ``answer`` is the decoded answer of its codec."""

    ticket: int
    command: Any
    answer: Any


@fast_init
@dataclass(frozen=True, slots=True)
class Failed:
    ticket: int
    command: Any
    reason: FailureReason
    detail: str
    status: int | None = None  #: the device's error code, when it sent one


@dataclass(frozen=True, slots=True)
class LinkReset:
    """The state machine reset the link: every unfinished command failed (``failed`` of them)."""

    reason: str
    failed: int


@dataclass(frozen=True, slots=True)
class LinkReady:
    """The resynchronisation after a reset was answered; queued commands go out again."""


Event = Send | Acknowledged | Completed | Answered | Failed | LinkReset | LinkReady


@dataclass
class SessionCounters:
    """Everything a session saw and did not turn into an event for a command: nothing is
    dropped without being counted."""

    replies: int = 0  #: messages decoded from the device
    bad_frames: int = 0  #: framed bytes that did not decode
    junk_bytes: int = 0  #: bytes the framer could not frame
    unrecognized: int = 0  #: well-formed messages of no known kind
    stale_replies: int = 0  #: replies to nothing pending (dropped during resync, old IP seq)
    late_completions: int = 0  #: completions of commands that had already timed out
    unsolicited: int = 0  #: Pelco-D responses with no query waiting
    ignored: int = 0  #: device messages that answer nothing (echoes, other addresses)
    network_changes: int = 0  #: VISCA z0 38 FF
    retries: int = 0  #: buffer-full retries sent
    retransmits: int = 0  #: VISCA-over-IP resends on a reply timeout
    timeouts: int = 0
    resets: int = 0
