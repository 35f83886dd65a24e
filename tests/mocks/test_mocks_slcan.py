"""SLCAN: the adapter engine, and python-can's real ``slcan`` interface over a real pty."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil_mocks.sim.encoder_board import EncoderBoardSim
from hil_mocks.sim.links import SlcanPtyLink
from hil_mocks.slcan import SlcanEngine

from .conftest import make_sim


def test_engine_answers_commands() -> None:
    e = SlcanEngine()
    reply, frames = e.feed(b"C\rS4\rV\rN\rZ1\rO\rF\rO\rS6\r")
    # C while closed, O while open and S while open are errors (Lawicel manual)
    assert reply == b"\a\rV1013\rNSIM0\r\r\rF00\r\a\a"
    assert frames == [] and e.is_open and e.bitrate == 125_000 and e.timestamps
    assert e.counters.errors == 3
    reply, frames = e.feed(b"t1232A1B2\rT1ABCDEF00\rr7FF8\rt8000\rt12331\rC\rC\r")
    assert reply == b"z\rZ\rz\r\a\a\r\a"
    assert [(f.arbitration_id, f.is_extended_id, f.is_remote_frame, bytes(f.data)) for f in
            frames] == [(0x123, False, False, b"\xa1\xb2"), (0x1ABCDEF0, True, False, b""),
                        (0x7FF, False, True, b"")]


def test_engine_refuses_transmit_when_closed_or_listen_only() -> None:
    e = SlcanEngine()
    assert e.feed(b"t1230\r") == (b"\a", [])
    e.feed(b"L\r")
    assert e.feed(b"t1230\r") == (b"\a", [])
    assert e.listen_only  # listen-only still forwards bus frames to the host
    assert e.encode_rx(can.Message(arbitration_id=1, is_extended_id=False)) == b"t0010\r"


def test_engine_rx_lines_and_timestamps() -> None:
    e = SlcanEngine()
    msg = can.Message(arbitration_id=0x101, data=bytes(range(8)), is_extended_id=False)
    assert e.encode_rx(msg) is None and e.counters.frames_dropped_closed == 1
    e.feed(b"Z1\rO\r")
    assert e.encode_rx(msg, stamp_ms=61234) == b"t10180001020304050607" + b"04D2\r"
    ext = can.Message(arbitration_id=0x1234567, is_remote_frame=True, dlc=2)
    assert e.encode_rx(ext, stamp_ms=0) == b"R0123456720000\r"


def test_engine_overlong_line_is_an_error() -> None:
    e = SlcanEngine()
    reply, _ = e.feed(b"t" + b"0" * 80 + b"\r")
    assert reply.count(b"\a") >= 1 and e.counters.errors >= 1


@given(
    can_id=st.integers(0, 0x7FF), data=st.binary(max_size=8), ext=st.booleans(),
    ext_id=st.integers(0, 0x1FFFFFFF),
)
def test_transmit_parses_what_python_can_slcan_sends(
    can_id: int, data: bytes, ext: bool, ext_id: int
) -> None:
    # the host line exactly as can.interfaces.slcan.slcanBus.send formats it
    arb = ext_id if ext else can_id
    line = (f"T{arb:08X}{len(data)}" if ext else f"t{arb:03X}{len(data)}") + data.hex().upper()
    e = SlcanEngine()
    e.feed(b"O\r")
    reply, frames = e.feed(line.encode() + b"\r")
    assert reply == (b"Z\r" if ext else b"z\r")
    (f,) = frames
    assert (f.arbitration_id, f.is_extended_id, bytes(f.data), f.dlc) == (arb, ext, data, len(data))
    # and the adapter's rx line for it parses back identically in python-can's format
    back = e.encode_rx(f)
    assert back == line.encode() + b"\r"


@pytest.fixture
def slcan_rig(tmp_path: Path) -> Iterator[tuple[SlcanPtyLink, EncoderBoardSim, can.BusABC]]:
    link = SlcanPtyLink(tmp_path / "ttyCAN0")
    board = EncoderBoardSim(link)
    link.on_frame = board.handle
    bus = can.Bus(interface="slcan", channel=link.path, sleep_after_open=0, bitrate=500_000)
    link.poll(0.2)
    while link.poll(0.02):
        pass
    try:
        yield link, board, bus
    finally:
        _shutdown(bus)
        link.close()


def _shutdown(bus: can.BusABC) -> None:
    """slcan's shutdown writes ``C`` first, which fails once the adapter is unplugged."""
    try:
        bus.shutdown()
    except can.CanError:
        bus.serialPortOrig.close()  # type: ignore[attr-defined]


def test_python_can_slcan_opens_and_receives_the_board(
    slcan_rig: tuple[SlcanPtyLink, EncoderBoardSim, can.BusABC],
) -> None:
    link, board, bus = slcan_rig
    assert link.engine.is_open and link.engine.bitrate == 500_000
    sim = make_sim()
    # same seed, same steps, second board on a list link: the reference frames
    from hil_mocks.sim.links import ListFrameLink

    ref_link = ListFrameLink()
    sim.add(EncoderBoardSim(ref_link))
    rig_sim = make_sim()
    rig_sim.add(board)
    got: list[can.Message] = []
    for _ in range(10):
        rig_sim.step(0.05)
        sim.step(0.05)
        while (m := bus.recv(0.05)) is not None:
            got.append(m)
    assert len(got) == len(ref_link.frames) == 55  # 50 ticks frames + 5 status frames
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [
        (m.arbitration_id, bytes(m.data)) for m in ref_link.frames
    ]


def test_version_serial_number_and_remote_request(
    slcan_rig: tuple[SlcanPtyLink, EncoderBoardSim, can.BusABC],
) -> None:
    link, board, bus = slcan_rig
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set():
            link.poll(0.01)

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    try:
        assert bus.get_version(2.0) == (10, 13)  # type: ignore[attr-defined]
        assert bus.get_serial_number(2.0) == "SIM0"  # type: ignore[attr-defined]
        bus.send(can.Message(arbitration_id=0x102, is_extended_id=False, is_remote_frame=True,
                             dlc=8))
        for _ in range(100):
            if board.status_requests:
                break
            stop.wait(0.01)
    finally:
        stop.set()
        t.join()
    assert board.status_requests == 1
    assert link.engine.counters.frames_from_host == 1


def test_unplug_makes_slcan_recv_fail_and_replug_comes_back(
    slcan_rig: tuple[SlcanPtyLink, EncoderBoardSim, can.BusABC],
) -> None:
    link, board, bus = slcan_rig
    path = link.path
    link.set_plugged(False)
    assert not Path(path).exists()
    with pytest.raises(can.CanError):
        for _ in range(3):
            bus.recv(0.05)
    link.set_plugged(True)
    assert Path(path).exists() and not link.engine.is_open  # power-cycled adapter
    bus2 = can.Bus(interface="slcan", channel=path, sleep_after_open=0)
    try:
        while link.poll(0.05):
            pass
        assert link.engine.is_open
        sim = make_sim()
        sim.add(board)
        sim.step(0.02)
        m = bus2.recv(0.5)
        assert m is not None and m.arbitration_id == 0x101
    finally:
        _shutdown(bus2)


@given(st.binary(max_size=200))
def test_engine_never_crashes_and_answers_every_line(data: bytes) -> None:
    e = SlcanEngine()
    reply, frames = e.feed(data)
    body = data.replace(b"\n", b"")
    lines = body.count(b"\r")
    # one answer per CR-terminated command (BEL, CR, or a CR-terminated reply), plus a BEL for
    # each overlong line that was cut
    answers = reply.count(b"\r") + reply.count(b"\a")
    assert answers >= lines
    assert len(frames) == e.counters.frames_from_host <= lines
    assert set(reply) <= set(b"\r\azZF0123456789VNSIM")
