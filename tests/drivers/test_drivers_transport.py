"""Transports: config grammar, open failures, taps on real python-can / pyserial backends."""

from __future__ import annotations

import time
from pathlib import Path

import can
import pytest
import serial

from drivers.errors import ConfigError, TransportError
from drivers.transport import TappedBus, TappedSerial, open_can, open_serial, parse_can_config
from hil_base.clock import ManualClock, SystemClock


class RecordingTap:
    def __init__(self) -> None:
        self.can: list[tuple[str, str, int, bytes]] = []
        self.serial: list[tuple[bytes, str, str, int, str | None]] = []

    def on_can_frame(self, msg: can.Message, direction: str, channel: str, stamp_ns: int) -> None:
        self.can.append((direction, channel, msg.arbitration_id, bytes(msg.data)))

    def on_serial_chunk(self, data: bytes, direction: str, port: str, host_ns: int,
                        topic_prefix: str | None) -> None:
        self.serial.append((data, direction, port, host_ns, topic_prefix))


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("socketcan:can0", {"interface": "socketcan", "channel": "can0"}),
        ("virtual:bus1", {"interface": "virtual", "channel": "bus1"}),
        ("slcan:/dev/ttyUSB0@500000",
         {"interface": "slcan", "channel": "/dev/ttyUSB0", "bitrate": 500000}),
        ("mcap:run.mcap", {"interface": "mcap", "channel": "run.mcap"}),
        ("slcan:socket://host:2000@250000",
         {"interface": "slcan", "channel": "socket://host:2000", "bitrate": 250000}),
        ("virtual:b?receive_own_messages=true&x=1.5&name=a",
         {"interface": "virtual", "channel": "b", "receive_own_messages": True, "x": 1.5,
          "name": "a"}),
    ],
)
def test_parse_can_config(text: str, expected: dict[str, object]) -> None:
    assert parse_can_config(text) == expected


@pytest.mark.parametrize("text", ["virtual", ":can0", "socketcan:", "virtual:b?novalue"])
def test_parse_can_config_rejects(text: str) -> None:
    with pytest.raises(ConfigError):
        parse_can_config(text)


def test_open_can_failures_name_the_device() -> None:
    with pytest.raises(TransportError, match=r"^cannot open CAN bus nosuchiface:x: ") as ei:
        open_can("nosuchiface:x")
    assert "\n" not in str(ei.value)
    with pytest.raises(TransportError, match="slcan:/dev/definitely-missing"):
        open_can({"interface": "slcan", "channel": "/dev/definitely-missing", "bitrate": 500000})


def test_tapped_virtual_bus_sees_both_directions() -> None:
    tap = RecordingTap()
    with open_can("virtual:tap-test", tap=tap) as bus, open_can(
        {"interface": "virtual", "channel": "tap-test"}
    ) as peer:
        assert isinstance(bus, TappedBus) and isinstance(bus, can.BusABC)
        peer.send(can.Message(arbitration_id=0x101, data=b"\x01\x02", is_extended_id=False))
        got = bus.recv(1.0)
        assert got is not None and got.arbitration_id == 0x101
        bus.send(can.Message(arbitration_id=0x202, data=b"\x03", is_extended_id=False))
        sent = peer.recv(1.0)
        assert sent is not None and sent.arbitration_id == 0x202
        assert bus.state is can.BusState.ACTIVE
        assert bus.protocol is can.CanProtocol.CAN_20
    assert tap.can == [("rx", "tap-test", 0x101, b"\x01\x02"), ("tx", "tap-test", 0x202, b"\x03")]
    bus.shutdown()  # idempotent
    assert bus.inner._is_shutdown


def test_tapped_bus_forwards_filters() -> None:
    tap = RecordingTap()
    with open_can("virtual:filt", tap=tap) as bus, open_can("virtual:filt") as peer:
        bus.set_filters([{"can_id": 0x101, "can_mask": 0x7FF}])
        for ident in (0x100, 0x101, 0x102):
            peer.send(can.Message(arbitration_id=ident, is_extended_id=False))
        got = [bus.recv(0.2) for _ in range(2)]
    assert [m.arbitration_id for m in got if m is not None] == [0x101]
    assert [c[2] for c in tap.can] == [0x101]


def test_tapping_keeps_filters_given_at_open() -> None:
    tap = RecordingTap()
    cfg = {"interface": "virtual", "channel": "keep", "can_filters": [
        {"can_id": 0x7, "can_mask": 0x7FF}]}
    with open_can(cfg, tap=tap) as bus, open_can("virtual:keep") as peer:
        peer.send(can.Message(arbitration_id=0x6, is_extended_id=False))
        peer.send(can.Message(arbitration_id=0x7, is_extended_id=False))
        got = bus.recv(0.5)
        assert got is not None and got.arbitration_id == 0x7
        assert bus.recv(0.05) is None


def test_tap_errors_are_counted_not_raised() -> None:
    class Broken(RecordingTap):
        def on_can_frame(
            self, msg: can.Message, direction: str, channel: str, stamp_ns: int
        ) -> None:
            raise RuntimeError("tap down")

    with open_can("virtual:broken", tap=Broken()) as bus, open_can("virtual:broken") as peer:
        peer.send(can.Message(arbitration_id=1, is_extended_id=False))
        assert bus.recv(1.0) is not None
        assert isinstance(bus, TappedBus) and bus.tap_errors == 1


def test_tapped_loop_serial_both_directions_and_timeout() -> None:
    tap = RecordingTap()
    clock = ManualClock(1_000)
    port = open_serial("loop://", tap=tap, clock=clock, topic_prefix="/ultrasound/serial",
                       timeout=0.05)
    assert isinstance(port, TappedSerial) and isinstance(port, serial.SerialBase)
    with port:
        port.write(b"R1234\r")
        clock.advance(500)
        t0 = time.monotonic()
        assert port.read(10) == b"R1234\r"  # fewer than asked: returns at the timeout
        assert 0.04 <= time.monotonic() - t0 < 1.0
        port.timeout = 0
        assert port.inner.timeout == 0
        assert port.read(1) == b""
        port.rts = False
        port.dtr = True
    port.close()  # idempotent
    assert not port.inner.is_open
    assert tap.serial == [
        (b"R1234\r", "tx", "loop://", 1_000, "/ultrasound/serial"),
        (b"R1234\r", "rx", "loop://", 1_500, "/ultrasound/serial"),
    ]


def test_open_serial_failure_names_port() -> None:
    with pytest.raises(TransportError, match="/dev/definitely-missing"):
        open_serial("/dev/definitely-missing")
    with pytest.raises(TransportError, match="nosuchscheme://x"):
        open_serial("nosuchscheme://x")


def test_untapped_serial_is_plain_pyserial() -> None:
    with open_serial("loop://", timeout=0) as port:
        assert type(port).__module__.startswith("serial.")


def test_clocks() -> None:
    c = ManualClock(10)
    assert c.now_ns() == 10
    assert c.advance(5) == 15
    c.set(100)
    assert c.now_ns() == 100
    with pytest.raises(ValueError):
        c.set(99)
    with pytest.raises(ValueError):
        c.advance(-1)
    a = SystemClock().now_ns()
    assert abs(a - time.time_ns()) < 1_000_000_000


def test_spy_url_on_a_pty_with_tap(tmp_path: Path) -> None:
    import os

    log = tmp_path / "spy.txt"
    tap = RecordingTap()
    master, slave = os.openpty()
    try:
        url = f"spy://{os.ttyname(slave)}?file={log}"
        with open_serial(url, tap=tap, clock=ManualClock(3), timeout=1.0) as port:
            os.write(master, b"R0042\r")
            assert port.read(6) == b"R0042\r"
            port.write(b"T")
            assert os.read(master, 1) == b"T"
    finally:
        os.close(master)
        os.close(slave)
    assert "R0042" in log.read_text()  # spy:// logged the traffic as well
    assert [(d, x, h) for d, x, _, h, _ in tap.serial] == [(b"R0042\r", "rx", 3), (b"T", "tx", 3)]


def test_socket_url_against_a_local_server() -> None:
    import socket
    import threading

    server = socket.create_server(("127.0.0.1", 0))
    host, port_no = server.getsockname()

    def serve() -> None:
        conn, _ = server.accept()
        with conn:  # answer a request: pyserial's socket:// open() flushes early input
            assert conn.recv(1) == b"?"
            conn.sendall(b"R1500\r")

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        with open_serial(f"socket://{host}:{port_no}", timeout=1.0) as port:
            port.write(b"?")
            assert port.read(6) == b"R1500\r"
        thread.join(2.0)
    finally:
        server.close()


def test_a_garbled_slcan_line_is_a_recoverable_receive_error() -> None:
    """Line noise on an SLCAN adapter's serial line: python-can's parser raises ValueError
    from recv. Through the tapped bus it is a can.CanOperationError (counted, recoverable in
    the encoder driver: it was a traceback per line from the receive loop), and the next good
    frame is read."""
    import os
    import tty

    master, slave = os.openpty()
    tty.setraw(slave)
    tap = RecordingTap()
    try:
        with open_can(f"slcan:{os.ttyname(slave)}@500000", tap=tap) as bus:
            os.write(master, b"tZZZ8\r")  # not hex
            with pytest.raises(can.CanOperationError, match="garbled frame from .*ValueError"):
                bus.recv(1.0)
            os.write(master, b"t1D020102\r")
            msg = bus.recv(1.0)
            assert msg is not None and (msg.arbitration_id, bytes(msg.data)) == (0x1D0, b"\x01\x02")
            assert [c[2:] for c in tap.can] == [(0x1D0, b"\x01\x02")]
    finally:
        os.close(master)
        os.close(slave)
