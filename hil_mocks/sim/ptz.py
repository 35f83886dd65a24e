"""PTZ head simulator: Pelco-D or VISCA on a real pseudo-terminal, VISCA over UDP on localhost.

A simulated head (:class:`~hil_mocks.sim.ptz_head.HeadModel`: slew-rate-limited pan, tilt and
zoom with the range and top speeds of a model profile) behind a protocol engine
(:mod:`hil_mocks.sim.ptz_devices`: sockets, latencies, what each command answers) behind a
transport:

- :class:`PtzPtySim`: the driver opens :attr:`PtzPtySim.path` (a real tty, via
  :class:`hil_mocks.pty.PtyDevice`, no second pty helper) exactly as it would open
  ``/dev/ttyUSB0``; Pelco-D or VISCA;
- :class:`ViscaUdpSim`: a UDP socket on ``127.0.0.1`` (port 0 = any free port; the camera
  default is 52381) speaking VISCA over IP: replies carry the sequence number of the message
  they answer, control RESET is acknowledged and forgets the last sequence number, a command
  repeating the sequence number of the last one executed is answered with ERROR 0F 01 and not
  executed again (Sony's "delivery confirmation"), replies go to the last sender.

Time is injected (:class:`hil_mocks.timebase.Timebase`): :meth:`service` reads what the host
sent, hands it to the engine stamped ``timebase.now_ns()``, and writes every reply due by then.
Tests use a :class:`~hil_mocks.timebase.ManualTimebase` and call :meth:`service` themselves;
:meth:`start` runs it in a thread against the host's monotonic clock. Faults
(:mod:`hil_mocks.sim.ptz_faults`): lost commands, garbled replies, buffer full, unplug windows;
:meth:`unplug` / :meth:`replug` do it by hand.

Not modelled: baud rate on the pty itself (bytes cross as fast as the kernel copies them: the
engine adds the wire time to its reply latency instead), parity and framing errors, RS-485
half-duplex contention, more than one camera on a line or port, VISCA over TCP, UDP loss or
reordering (use the faults), the head's mechanics beyond :mod:`~hil_mocks.sim.ptz_head`, and
the engines' own limits (see their docstrings).
"""

from __future__ import annotations

import contextlib
import logging
import os
import select
import socket
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from types import TracebackType
from typing import Any, Literal

from drivers.errors import DecodeError
from drivers.ptz.pelco import PelcoFramer
from drivers.ptz.profiles import PtzProfile, load_profile
from drivers.ptz.visca import ViscaFramer
from drivers.ptz.visca_ip import (
    CONTROL_ACK,
    CONTROL_ERROR_SEQUENCE,
    CONTROL_RESET,
    PayloadType,
    ViscaIpPacket,
)
from hil_mocks.errors import MockError, SimConfigError
from hil_mocks.pty import PtyDevice
from hil_mocks.sim.ptz_devices import PelcoCamera, PtzTiming, ViscaCamera
from hil_mocks.sim.ptz_faults import PtzFaultConfig, PtzFaultInjector
from hil_mocks.sim.ptz_head import HeadModel
from hil_mocks.timebase import RealTimebase, Timebase

LOG = logging.getLogger(__name__)
Protocol = Literal["pelco-d", "visca", "visca-ip"]


@dataclass(frozen=True)
class PtzSimConfig:
    """What ``hil mock ptz`` / a ``[ptz]`` table configures."""

    protocol: Protocol = "visca"
    profile: str = ""  #: default: sony-evi-d70 for VISCA, pelco-d-generic for Pelco-D
    address: int = 1
    zoom_travel_s: float = 3.0  #: wide end to tele end at the fastest zoom speed
    timing: PtzTiming = field(default_factory=PtzTiming)
    faults: PtzFaultConfig = field(default_factory=PtzFaultConfig)

    def __post_init__(self) -> None:
        if self.protocol not in ("pelco-d", "visca", "visca-ip"):
            raise SimConfigError(f"ptz protocol must be pelco-d, visca or visca-ip, "
                                 f"got {self.protocol!r}")
        if not 1 <= self.address <= (255 if self.protocol == "pelco-d" else 7):
            raise SimConfigError(f"ptz address {self.address} is not valid for {self.protocol}")
        if not self.zoom_travel_s > 0:
            raise SimConfigError(f"ptz zoom_travel_s must be > 0, got {self.zoom_travel_s}")

    @classmethod
    def from_mapping(cls, cfg: Mapping[str, Any]) -> PtzSimConfig:
        names = {f.name for f in fields(cls)}
        unknown = set(cfg) - names
        if unknown:
            raise SimConfigError(f"unknown [ptz] keys: {sorted(unknown)}")
        kw = dict(cfg)
        try:
            if isinstance(kw.get("timing"), Mapping):
                kw["timing"] = PtzTiming(**kw["timing"])
            if isinstance(kw.get("faults"), Mapping):
                kw["faults"] = PtzFaultConfig.from_mapping(kw["faults"])
            return cls(**kw)
        except TypeError as exc:
            raise SimConfigError(f"bad [ptz] table: {exc}") from exc

    def load_profile(self) -> PtzProfile:
        name = self.profile or ("pelco-d-generic" if self.protocol == "pelco-d" else "sony-evi-d70")
        profile = load_profile(name)
        wanted = "pelco-d" if self.protocol == "pelco-d" else "visca"
        if profile.protocol != wanted:
            raise SimConfigError(f"ptz profile {name} is for {profile.protocol}, not {wanted}")
        return profile


class _PtzSim:
    """Shared: the head, the engine, faults, unplug windows, the service loop and thread."""

    def __init__(self, config: PtzSimConfig, timebase: Timebase | None) -> None:
        self.config = config
        self.timebase = timebase or RealTimebase()
        self.start_ns = self.timebase.now_ns()
        self.profile = config.load_profile()
        self.faults = PtzFaultInjector(config.faults)
        self.head = HeadModel(self.profile, zoom_travel_s=config.zoom_travel_s,
                              start_ns=self.start_ns)
        engine = PelcoCamera if config.protocol == "pelco-d" else ViscaCamera
        self.device = engine(self.head, config.timing, self.faults, config.address)
        self.plugged = True
        self._window_unplugged = False  # unplugged by a fault window (replugged when it ends)
        self.bytes_in = 0
        self.bytes_out = 0
        self._written = bytearray()  # what this service() call wrote, for its return value
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None
        self.closed = False

    # ------------------------------------------------------------ transport hooks
    def _read(self, timeout_s: float) -> list[tuple[bytes, Any]]:
        raise NotImplementedError

    def _handle_input(self, data: bytes, origin: Any, now_ns: int) -> None:
        raise NotImplementedError

    def _write(self, seq: int | None, data: bytes) -> int:
        raise NotImplementedError

    def _set_plugged(self, plugged: bool) -> None:
        raise NotImplementedError

    def _close_transport(self) -> None:
        raise NotImplementedError

    # ----------------------------------------------------------------- service
    def service(self, timeout_s: float = 0.0, *, min_bytes: int = 0) -> bytes:
        """Read the host's input (waiting up to ``timeout_s`` for some, or until ``min_bytes``
        arrived), hand it to the engine, write the replies due now; return everything written
        (for UDP: the datagrams, concatenated)."""
        with self._lock:
            self._apply_unplug_windows()
            got = 0
            while True:
                chunks = self._read(timeout_s if got < max(min_bytes, 1) else 0.0)
                now_ns = self.timebase.now_ns()
                for data, origin in chunks:
                    got += len(data)
                    if self.plugged:
                        self.bytes_in += len(data)
                        self._handle_input(data, origin, now_ns)
                    else:
                        self.faults.counts.lost_while_unplugged += 1
                if not chunks or got >= min_bytes:
                    break
            if self.plugged:
                for seq, data in self.device.take_due(self.timebase.now_ns()):
                    self._write(seq, data)
            written, self._written = bytes(self._written), bytearray()
            self.bytes_out += len(written)
            return written

    def head_pointing(self) -> tuple[float, float, float]:
        """(pan_rad, tilt_rad, zoom_ratio) of the head now (the simulated camera's view)."""
        with self._lock:
            self.head.advance_to(self.timebase.now_ns())
            return (self.head.pan.position, self.head.tilt.position, self.head.zoom_ratio())

    def next_due_ns(self) -> int | None:
        """When the engine has its next reply to send (or None)."""
        return self.device.next_due_ns()

    def _apply_unplug_windows(self) -> None:
        t_s = (self.timebase.now_ns() - self.start_ns) / 1e9
        gone = self.faults.unplugged(t_s)
        if gone and self.plugged:
            self.unplug()
        elif not gone and not self.plugged and self._window_unplugged:
            self.replug()

    def unplug(self) -> None:
        """The head disappears (its cable is pulled)."""
        with self._lock:
            if self.plugged:
                self.plugged = False
                self._window_unplugged = self.faults.unplugged(
                    (self.timebase.now_ns() - self.start_ns) / 1e9)
                self.faults.counts.unplugs += 1
                self._set_plugged(False)

    def replug(self) -> None:
        """The head comes back, power-cycled: motion stopped, buffers empty, presets kept."""
        with self._lock:
            if not self.plugged:
                self.plugged = True
                self._window_unplugged = False
                self.faults.counts.replugs += 1
                self.device.power_cycle(self.timebase.now_ns())
                self._set_plugged(True)

    # ------------------------------------------------------------------ thread
    def start(self, period_s: float = 0.001) -> _PtzSim:
        """Serve in a daemon thread until :meth:`stop` (errors kept in :attr:`error`)."""
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, args=(period_s,),
                                            name="hil-ptz-sim", daemon=True)
            self._thread.start()
        return self

    def _run(self, period_s: float) -> None:
        try:
            while not self._stop.is_set():
                due = self.device.next_due_ns()
                wait_s = period_s
                if due is not None:  # wake up for the next reply, not a period later
                    wait_s = min(period_s, max(0.0, (due - self.timebase.now_ns()) / 1e9))
                self.service(wait_s)
        except Exception as exc:  # kept for the owner; the thread must not die silently
            LOG.exception("PTZ simulator stopped")
            self.error = exc

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None

    def close(self) -> None:
        """Stop the thread and release the transport; idempotent."""
        self.stop()
        with self._lock:
            if not self.closed:
                self.closed = True
                self._close_transport()

    def __enter__(self) -> _PtzSim:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class PtzPtySim(_PtzSim):
    """The head on a real pseudo-terminal: Pelco-D or VISCA (serial)."""

    def __init__(
        self,
        config: PtzSimConfig | None = None,
        *,
        link_path: str | os.PathLike[str] | None = None,
        timebase: Timebase | None = None,
    ) -> None:
        config = config or PtzSimConfig()
        if config.protocol == "visca-ip":
            raise SimConfigError("visca-ip runs on UDP: use ViscaUdpSim")
        super().__init__(config, timebase)
        self.pty = PtyDevice(link_path)
        self._framer: PelcoFramer | ViscaFramer = (
            PelcoFramer() if config.protocol == "pelco-d" else ViscaFramer()
        )

    @property
    def path(self) -> str:
        """What the driver opens (the link if one was given, else ``/dev/pts/N``)."""
        return self.pty.path

    @property
    def junk_bytes(self) -> int:
        return self._framer.junk_bytes

    def _read(self, timeout_s: float) -> list[tuple[bytes, Any]]:
        data = self.pty.read(timeout_s)
        return [(data, None)] if data else []

    def _handle_input(self, data: bytes, origin: Any, now_ns: int) -> None:
        for packet in self._framer.feed(data, now_ns):
            self.device.receive(packet.data, now_ns)

    def _write(self, seq: int | None, data: bytes) -> int:
        n = self.pty.write(data)
        self._written += data[:n]
        return n

    def _set_plugged(self, plugged: bool) -> None:
        if plugged:
            self.pty.replug()
        else:
            self.pty.unplug()
            self._framer.reset()

    def _close_transport(self) -> None:
        self.pty.close()


class ViscaUdpSim(_PtzSim):
    """The head as a VISCA-over-IP camera on a UDP port of ``host``."""

    def __init__(
        self,
        config: PtzSimConfig | None = None,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        timebase: Timebase | None = None,
    ) -> None:
        config = config or PtzSimConfig(protocol="visca-ip", timing=PtzTiming(baudrate=None))
        if config.protocol == "pelco-d":
            raise SimConfigError("Pelco-D has no IP transport here: use PtzPtySim")
        super().__init__(config, timebase)
        try:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.bind((host, port))
        except OSError as exc:
            raise MockError(f"cannot bind the VISCA-over-IP simulator to {host}:{port}: {exc}") \
                from exc
        self.sock.setblocking(False)
        self._peer: Any = None
        self._last_executed: int | None = None
        self.bad_datagrams = 0

    @property
    def address(self) -> tuple[str, int]:
        """(host, port) the controller sends to."""
        host, port = self.sock.getsockname()[:2]
        return str(host), int(port)

    def _read(self, timeout_s: float) -> list[tuple[bytes, Any]]:
        out: list[tuple[bytes, Any]] = []
        try:
            ready, _, _ = select.select([self.sock], [], [], max(0.0, timeout_s))
        except (OSError, ValueError):
            return out
        while ready:
            try:
                data, origin = self.sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ICMP port unreachable from an earlier send
                continue
            out.append((data, origin))
        return out

    def _handle_input(self, data: bytes, origin: Any, now_ns: int) -> None:
        self._peer = origin
        try:
            packet = ViscaIpPacket.decode(data)
        except DecodeError:
            self.bad_datagrams += 1
            return
        if packet.payload_type is PayloadType.CONTROL:
            if packet.payload == CONTROL_RESET:
                self._last_executed = None
                self._send(PayloadType.CONTROL_REPLY, packet.sequence, CONTROL_ACK)
            return
        if packet.payload_type not in (PayloadType.COMMAND, PayloadType.INQUIRY):
            self.bad_datagrams += 1
            return
        if packet.sequence == self._last_executed:
            self._send(PayloadType.CONTROL, packet.sequence, CONTROL_ERROR_SEQUENCE)
            return
        if self.device.receive(packet.payload, now_ns, packet.sequence) == "accepted":
            self._last_executed = packet.sequence

    def _send(self, ptype: PayloadType, seq: int, payload: bytes) -> int:
        if self._peer is None or not self.plugged:
            return 0
        datagram = ViscaIpPacket(ptype, seq, payload).encode()
        try:
            n = self.sock.sendto(datagram, self._peer)
        except OSError:
            return 0  # nobody listening: a camera does not care
        self._written += datagram
        return n

    def _write(self, seq: int | None, data: bytes) -> int:
        return self._send(PayloadType.REPLY, seq or 0, data)

    def _set_plugged(self, plugged: bool) -> None:
        if plugged:
            self._last_executed = None

    def _close_transport(self) -> None:
        with contextlib.suppress(OSError):
            self.sock.close()


def make_ptz_sim(
    config: PtzSimConfig, *, link_path: str | None = None, port: int = 0,
    timebase: Timebase | None = None,
) -> PtzPtySim | ViscaUdpSim:
    """The simulator for ``config.protocol``: a pty for pelco-d/visca, UDP for visca-ip."""
    if config.protocol == "visca-ip":
        return ViscaUdpSim(config, port=port, timebase=timebase)
    return PtzPtySim(config, link_path=link_path, timebase=timebase)
