"""python-can interface ``mcap``: replay the CAN frames of an MCAP log as a bus.

``can.Bus(interface="mcap", channel="run.mcap", **options)`` (entry point ``can.interface``),
or the driver config string ``"mcap:run.mcap?rate=1&at_end=raise"``.

Options:
- ``rate``: 0 (default) = as fast as possible; 1 = real time; ``r`` = ``r`` times faster. The
  replay clock starts at the first ``recv``; a frame recorded ``dt`` after the first one is
  available ``dt / rate`` later.
- ``at_end``: ``"none"`` (default): after the last frame the bus is silent, ``recv(timeout)``
  waits ``timeout`` and returns None (``recv(None)`` blocks until shutdown); ``"raise"``: recv
  raises :class:`~hil_mocks.errors.ReplayExhaustedError`.
- ``tx_check``: ``"strict"`` (default): the k-th frame sent must equal the k-th frame of the
  recorded tx topic (id, extended, remote, dlc, data) or ``send`` raises
  :class:`~hil_mocks.errors.ReplayMismatchError`; ``"record"``: sent frames are kept in
  :attr:`McapReplayBus.sent` and mismatches counted in :attr:`tx_mismatches`, never raised.
- ``rx_topic`` / ``tx_topic``: default ``/can/rx`` and ``/can/tx``; ``can_channel``: replay only
  frames recorded on that CAN channel name.
- ``timebase``: a :class:`~hil_mocks.timebase.Timebase` (clock + sleep); tests inject a
  :class:`~hil_mocks.timebase.ManualTimebase` so real-time replay runs instantly.

Frames come back with their recorded timestamps (the interface's stamp, else the host receive
time) and ``is_rx=True``, in the recorded order: two replays of a log give identical frames.
The log is streamed (:class:`hil_mocks._source.RecordStream`): memory stays at about one chunk
of the file however long the log is; ``frames_total`` counts the rx frames with one extra pass
when asked.
``recv(timeout)`` keeps python-can's semantics: a frame if one is due within ``timeout``,
otherwise None after ``timeout``; software filters (``can_filters``) apply as on any bus.

Not modelled: bus load and timing jitter (frames come exactly on their recorded schedule),
frames a live bus would have produced in answer to different commands (use a simulator), error
frames beyond those recorded, bus state changes, and hardware filtering.
"""

from __future__ import annotations

import threading
from typing import Any

import can

from hil_mocks._source import RecordStream, TimedFrame, frame_stream, load_frames
from hil_mocks.errors import ReplayConfigError, ReplayExhaustedError, ReplayMismatchError
from hil_mocks.pacing import Pacer, parse_end, parse_rate
from hil_mocks.timebase import RealTimebase, Timebase

TX_CHECKS = ("strict", "record")


def _same_frame(a: can.Message, b: can.Message) -> bool:
    return (
        a.arbitration_id == b.arbitration_id
        and a.is_extended_id == b.is_extended_id
        and a.is_remote_frame == b.is_remote_frame
        and a.dlc == b.dlc
        and bytes(a.data) == bytes(b.data)
    )


def _describe(msg: can.Message) -> str:
    width = 8 if msg.is_extended_id else 3
    body = "R" if msg.is_remote_frame else bytes(msg.data).hex().upper()
    return f"{msg.arbitration_id:0{width}X}#{body} (dlc {msg.dlc})"


class McapReplayBus(can.BusABC):
    """A bus whose received frames are those of an MCAP log (module docstring)."""

    def __init__(
        self,
        channel: Any,
        can_filters: can.typechecking.CanFilters | None = None,
        *,
        rate: float | str = 0.0,
        at_end: str = "none",
        tx_check: str = "strict",
        rx_topic: str = "/can/rx",
        tx_topic: str = "/can/tx",
        can_channel: str | None = None,
        timebase: Timebase | None = None,
        **kwargs: Any,
    ) -> None:
        if not channel:
            raise ReplayConfigError("mcap interface needs channel=<path to .mcap>")
        if tx_check not in TX_CHECKS:
            raise ReplayConfigError(f"tx_check must be one of {TX_CHECKS}, got {tx_check!r}")
        self.path = str(channel)
        self.rate = parse_rate(rate)
        self.at_end = parse_end(at_end)
        self.tx_check = tx_check
        self.timebase = timebase or RealTimebase()
        self._topics = (rx_topic, tx_topic)
        self._can_channel = can_channel
        self._rx: RecordStream[TimedFrame] = frame_stream(self.path, rx_topic,
                                                          can_channel=can_channel)
        try:
            self._tx: RecordStream[TimedFrame] = frame_stream(self.path, tx_topic,
                                                              can_channel=can_channel)
            first_item = self._rx.peek()  # a log that does not decode fails here, at open
        except BaseException:
            self._rx.close()
            raise
        self._frames_total: int | None = None
        self.sent: list[can.Message] = []
        self.tx_mismatches = 0
        self._closed = threading.Event()
        self._lock = threading.Lock()
        first = first_item.log_time_ns if first_item else 0
        self._pacer = Pacer(self.timebase, self.rate, first)
        self.channel_info = f"MCAP replay {self.path} (rate {self.rate})"
        super().__init__(channel=self.path, can_filters=can_filters, **kwargs)

    # ----------------------------------------------------------------------- properties
    @property
    def frames_total(self) -> int:
        """Recorded rx frames (counted with one pass over the log on first use)."""
        if self._frames_total is None:
            with frame_stream(self.path, self._topics[0], can_channel=self._can_channel) as s:
                self._frames_total = sum(1 for _ in s)
        return self._frames_total

    @property
    def frames_delivered(self) -> int:
        """Recorded rx frames handed out so far (including ones the filters rejected)."""
        return self._rx.delivered

    @property
    def expected_tx(self) -> list[can.Message]:
        """Every frame of the tx topic (read from the log into a list when asked)."""
        return [f.message for f in load_frames(self.path, self._topics[1],
                                               can_channel=self._can_channel)]

    # ---------------------------------------------------------------------------- recv
    def recv(self, timeout: float | None = None) -> can.Message | None:
        """As :meth:`can.BusABC.recv`, but the timeout is measured on the injected timebase."""
        if timeout == 0.0:  # a poll (the replay's every call): one look, as _recv_loop(0.0)
            msg, already_filtered = self._recv_internal(0.0)
            if msg is not None and (already_filtered or self._matches_filters(msg)):
                return msg
            return None
        return self._recv_loop(timeout)

    def _recv_loop(self, timeout: float | None) -> can.Message | None:
        tb = self.timebase
        start_ns = tb.now_ns()
        time_left = timeout
        while True:
            msg, already_filtered = self._recv_internal(time_left)
            if msg is not None and (already_filtered or self._matches_filters(msg)):
                return msg
            if timeout is None:
                continue
            time_left = timeout - (tb.now_ns() - start_ns) / 1e9
            if time_left <= 0:
                return None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._closed.is_set():
            raise can.CanOperationError(f"{self.channel_info}: bus is shut down")
        self._pacer.start()
        with self._lock:
            item = self._rx.peek()
        if item is None:
            if self.at_end == "raise":
                raise ReplayExhaustedError(
                    f"{self.path}: all {self._rx.delivered} recorded frames were replayed"
                )
            if timeout is None:
                self._closed.wait()
                raise can.CanOperationError(f"{self.channel_info}: bus is shut down")
            self.timebase.sleep(timeout)
            return None, False
        wait_s = self._pacer.wait_s(item.log_time_ns)
        if wait_s > 0:
            if timeout is not None and wait_s > timeout:
                self.timebase.sleep(timeout)
                return None, False
            self.timebase.sleep(wait_s)
        with self._lock:
            if self._rx.peek() is item:  # not taken by another thread meanwhile: the
                self._rx.pop()  # message, made for this item when it was read, is the caller's
                return item.message, False
        return _copy(item.message), False

    # ---------------------------------------------------------------------------- send
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._closed.is_set():
            raise can.CanOperationError(f"{self.channel_info}: bus is shut down")
        with self._lock:
            k = len(self.sent)
            self.sent.append(_copy(msg))
            item = self._tx.pop()
        expected = item.message if item is not None else None
        if expected is not None and _same_frame(msg, expected):
            return
        self.tx_mismatches += 1
        if self.tx_check == "strict":
            if expected is None:
                raise ReplayMismatchError(
                    f"{self.path}: sent frame #{k} {_describe(msg)} but only "
                    f"{self._tx.delivered} frames were recorded on the tx topic"
                )
            raise ReplayMismatchError(
                f"{self.path}: sent frame #{k} {_describe(msg)} differs from the recorded "
                f"{_describe(expected)} (after {self._rx.delivered} rx frames)"
            )

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        self._closed.set()
        with self._lock:
            self._rx.close()
            self._tx.close()
        super().shutdown()


def _copy(msg: can.Message) -> can.Message:
    return can.Message(
        timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
        is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
        is_error_frame=msg.is_error_frame, is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch,
        error_state_indicator=msg.error_state_indicator, dlc=msg.dlc, data=bytes(msg.data),
        channel=msg.channel, is_rx=msg.is_rx, check=False,
    )
