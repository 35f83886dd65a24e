"""Replay of a recorded PTZ conversation: the head's bytes come back to the unchanged driver.

A PTZ head answers questions, so its bytes cannot simply be played on a schedule: an answer
must not reach the driver before the driver asked. :class:`PtzReplayPort` is a port (the
attributes the PTZ driver uses of a pyserial port, or of :class:`drivers.ptz.udp.UdpPort`
with ``datagrams=True``) over the ``<prefix>/serial/rx`` and ``<prefix>/serial/tx`` topics of
an MCAP log (as ``hil record`` writes them):

- each recorded rx chunk becomes readable at its recorded log time, mapped to the time base
  (the first recorded chunk, either way, is the moment the port opened; ``rate`` 0 as fast as
  possible, 1 real time, ``r`` r times faster: :mod:`hil_mocks.pacing`), **and** only once the
  driver has written as many bytes as had been written before it in the recording (tx
  gating): the conversation's order is kept whatever the pace;
- the driver's writes are checked against the recorded tx bytes (concatenated):
  ``tx_check="strict"`` raises :class:`~hil_mocks.errors.ReplayMismatchError` at the first
  differing byte, ``"record"`` counts ``mismatches`` and keeps going.

A replay driven with a manual clock that starts at the recording's first chunk, and the same
commands at the same times, gives the driver exactly the inputs it had live: the same position
events with the same stamps (tests/mocks/test_ptz_driver.py). The log is streamed through
:func:`logs.read_messages` (memory: the chunks between the driver's position and the
recording's, not the whole log).

Public API::

    PtzReplayPort(path, *, timebase, topic_prefix="/ptz", rate=1.0, datagrams=False,
                  tx_check="strict")
        .read(size) .write(data) .in_waiting .timeout .close() .exhausted .mismatches

Not modelled: baud-rate spacing inside a chunk; a driver that asks different questions than
the recorded one (strict: an error; record: the recorded answers come anyway).
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from hil_mocks.errors import ReplayConfigError, ReplayMismatchError, ReplaySourceError
from hil_mocks.pacing import Pacer, parse_rate
from hil_mocks.timebase import Timebase
from logs import read_messages
from logs.errors import LogError
from logs.schemas import SerialChunk
from logs.taps import serial_topic


class PtzReplayPort:
    """A recorded PTZ conversation as a port (module docstring)."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        timebase: Timebase,
        topic_prefix: str = "/ptz",
        rate: float = 1.0,
        datagrams: bool = False,
        tx_check: str = "strict",
    ) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise ReplaySourceError(f"{self.path}: no such MCAP file")
        if tx_check not in ("strict", "record"):
            raise ReplayConfigError(f"tx_check must be strict or record, got {tx_check!r}")
        self.rate = parse_rate(rate)
        self.timebase = timebase
        self.datagrams = datagrams
        self.tx_check = tx_check
        self.rx_topic = serial_topic(topic_prefix, "rx")
        self.tx_topic = serial_topic(topic_prefix, "tx")
        self.port = f"ptzreplay://{self.path}"
        self.timeout: float | None = 0.0
        self.is_open = True
        self.mismatches = 0
        self.written = 0  #: bytes the driver wrote
        self._stream = read_messages([self.path], topics=[self.rx_topic, self.tx_topic])
        self._records: Iterator[Any] = iter(self._stream)
        self._recorded_tx = 0  # tx bytes pulled from the log so far
        self._tx_pending = bytearray()  # recorded tx bytes not yet matched by a write
        self._rx: deque[tuple[int, int, bytes]] = deque()  # (log ns, tx bytes before, data)
        self._ready = bytearray()  # rx bytes due and released, not read yet (serial)
        self._ready_chunks: deque[bytes] = deque()  # ... as datagrams
        self._ended = False
        self._pacer: Pacer | None = None
        self._first_ns: int | None = None
        self._pull()  # the first record anchors the clock
        first = self._first_ns
        self._pacer = Pacer(timebase, self.rate, first if first is not None else 0)
        self._pacer.start()

    # --------------------------------------------------------------------- the log
    def _pull(self) -> bool:
        """Read one more record from the log; False at its end."""
        if self._ended:
            return False
        try:
            record = next(self._records)
        except StopIteration:
            self._ended = True
            self._stream.close()
            return False
        except LogError as exc:
            raise ReplaySourceError.of(self.path, exc) from exc
        chunk = record.decode()
        if not isinstance(chunk, SerialChunk):
            raise ReplaySourceError(f"{self.path}: {record.topic} carries {record.schema_name}")
        if self._first_ns is None:
            self._first_ns = record.log_time_ns
        if record.topic == self.tx_topic:
            self._recorded_tx += len(chunk.data)
            self._tx_pending += chunk.data
        else:
            self._rx.append((record.log_time_ns, self._recorded_tx, chunk.data))
        return True

    def _release(self) -> None:
        """Move every rx chunk that is due and whose questions were asked to the ready side."""
        assert self._pacer is not None
        while True:
            if not self._rx and not self._pull():
                return
            if not self._rx:
                continue
            log_ns, tx_before, data = self._rx[0]
            if self.written < tx_before or self._pacer.wait_s(log_ns) > 0:
                return
            self._rx.popleft()
            if self.datagrams:
                self._ready_chunks.append(data)
            else:
                self._ready += data

    @property
    def exhausted(self) -> bool:
        """Every recorded rx byte was read."""
        self._release()
        return self._ended and not self._rx and not self._ready and not self._ready_chunks

    # --------------------------------------------------------------------- the port
    def _check_open(self) -> None:
        if not self.is_open:
            raise ReplaySourceError(f"{self.port} is closed")

    @property
    def in_waiting(self) -> int:
        self._check_open()
        self._release()
        if self.datagrams:
            return len(self._ready_chunks[0]) if self._ready_chunks else 0
        return len(self._ready)

    def _seconds_to_next(self) -> float | None:
        assert self._pacer is not None
        if not self._rx:
            self._pull()
        if not self._rx or self.written < self._rx[0][1]:
            return None  # nothing, or waiting for the driver to ask first
        return max(0.0, self._pacer.wait_s(self._rx[0][0]))

    def read(self, size: int = 1) -> bytes:
        """Due bytes (one datagram in datagram mode), waiting up to :attr:`timeout` on the
        time base; b"" if none."""
        self._check_open()
        waited = 0.0
        while True:
            self._release()
            if self.datagrams and self._ready_chunks:
                return self._ready_chunks.popleft()[:size]
            if not self.datagrams and self._ready:
                out = bytes(self._ready[:size])
                del self._ready[:size]
                return out
            left = None if self.timeout is None else self.timeout - waited
            nxt = self._seconds_to_next()
            if nxt is None or (left is not None and (left <= 0 or nxt > left)):
                if left is not None and left > 0:
                    self.timebase.sleep(left)
                    self._release()
                    if self._ready or self._ready_chunks:
                        continue
                return b""
            self.timebase.sleep(nxt)
            waited += nxt

    def write(self, data: bytes | bytearray | memoryview) -> int:
        self._check_open()
        payload = bytes(data)
        while len(self._tx_pending) < len(payload) and self._pull():
            pass
        expected = bytes(self._tx_pending[: len(payload)])
        if expected != payload:
            self.mismatches += 1
            if self.tx_check == "strict":
                at = next((i for i, (a, b) in enumerate(zip(expected, payload)) if a != b),
                          min(len(expected), len(payload)))
                raise ReplayMismatchError(
                    f"{self.port}: the driver wrote {payload.hex(' ')}, the recording has "
                    f"{expected.hex(' ') or 'nothing more'} (byte {self.written + at})")
        del self._tx_pending[: len(payload)]
        self.written += len(payload)
        return len(payload)

    def close(self) -> None:
        if self.is_open:
            self.is_open = False
            self._stream.close()
