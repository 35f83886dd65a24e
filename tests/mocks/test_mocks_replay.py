"""Replay backends: python-can interface ``mcap`` and pyserial URL ``mcapreplay://``."""

from __future__ import annotations

from pathlib import Path

import can
import pytest
import serial

import hil_mocks
from hil_mocks.can_replay import McapReplayBus
from hil_mocks.errors import (
    ReplayConfigError,
    ReplayExhaustedError,
    ReplayMismatchError,
    ReplaySourceError,
)
from hil_mocks.serial_urls.protocol_mcapreplay import parse_url
from hil_mocks.timebase import ManualTimebase
from logs.schemas import UltrasoundRange

from .conftest import write_can_mcap, write_serial_mcap

T0 = 1_700_000_000.0


def _frames() -> list[can.Message]:
    # 0.0, 0.1, 0.2, ... 0.9 s; two ids
    return [can.Message(timestamp=T0 + i / 10, arbitration_id=0x101 if i % 2 == 0 else 0x102,
                        is_extended_id=False, data=bytes([i] * 8)) for i in range(10)]


@pytest.fixture
def can_log(tmp_path: Path) -> Path:
    tx = [can.Message(timestamp=T0 + 0.05, arbitration_id=0x102, is_extended_id=False,
                      is_remote_frame=True, dlc=8),
          can.Message(timestamp=T0 + 0.5, arbitration_id=0x200, is_extended_id=False,
                      data=b"\x01\x02")]
    return write_can_mcap(tmp_path / "run.mcap", _frames(), tx)


def _key(m: can.Message) -> tuple[object, ...]:
    return (m.timestamp, m.arbitration_id, m.is_extended_id, bytes(m.data), m.dlc, m.is_rx)


def test_fast_replay_gives_the_recorded_frames_twice_identically(can_log: Path) -> None:
    runs = []
    for _ in range(2):
        with can.Bus(interface="mcap", channel=str(can_log)) as bus:
            got = []
            while (m := bus.recv(0.0)) is not None:
                got.append(_key(m))
            runs.append(got)
    assert runs[0] == runs[1] == [_key(m) for m in _frames()]


def test_real_time_replay_with_injected_clock(can_log: Path) -> None:
    tb = ManualTimebase(start_ns=5_000_000_000)
    with can.Bus(interface="mcap", channel=str(can_log), rate=1.0, timebase=tb) as bus:
        m = bus.recv(1.0)
        assert m is not None and m.timestamp == T0 and tb.slept_s == 0
        assert bus.recv(0.04) is None  # next frame due in 0.1 s: times out after 0.04
        assert tb.slept_s == pytest.approx(0.04)
        m = bus.recv(1.0)  # waits the remaining 0.06 s
        assert m is not None and m.timestamp == pytest.approx(T0 + 0.1)
        assert tb.slept_s == pytest.approx(0.1)
        rest = [bus.recv(None) for _ in range(8)]
        assert [x.arbitration_id for x in rest if x] == [0x101, 0x102] * 4
        assert tb.slept_s == pytest.approx(0.9)
        assert bus.recv(0.5) is None  # end of log, at_end=none: silent bus
        assert tb.slept_s == pytest.approx(1.4)


def test_rate_factor_scales_the_schedule(can_log: Path) -> None:
    tb = ManualTimebase()
    with can.Bus(interface="mcap", channel=str(can_log), rate=4, timebase=tb) as bus:
        n = sum(1 for _ in iter(lambda: bus.recv(1.0), None))
    assert n == 10
    assert tb.slept_s == pytest.approx(0.9 / 4 + 1.0)  # schedule, then one timeout at the end


def test_filters_and_end_policy_raise(can_log: Path) -> None:
    with can.Bus(interface="mcap", channel=str(can_log), at_end="raise",
                 can_filters=[{"can_id": 0x102, "can_mask": 0x7FF, "extended": False}]) as bus:
        got = [bus.recv(1.0) for _ in range(5)]
        assert [m.arbitration_id for m in got if m] == [0x102] * 5
        with pytest.raises(ReplayExhaustedError):
            bus.recv(0.0)


@pytest.mark.parametrize("filters", [None, [{"can_id": 0x102, "can_mask": 0x7FF}]])
def test_a_poll_is_the_general_recv_with_no_time_left(can_log: Path, filters: object) -> None:
    """recv(0.0) (one look: the replay's every call) gives, step by step of a manual clock,
    what the general loop (``_recv_loop``) gives with timeout 0."""
    got: dict[str, list[object]] = {}
    for way in ("poll", "loop"):
        tb = ManualTimebase(start_ns=0)
        seq: list[object] = []
        with can.Bus(interface="mcap", channel=str(can_log), rate=1.0, timebase=tb,
                     can_filters=filters) as bus:
            recv = bus.recv if way == "poll" else bus._recv_loop
            for step in range(25):  # 0 .. 1.2 s in 50 ms steps, three polls a step
                tb.set_ns(step * 50_000_000)
                for _ in range(3):
                    m = recv(0.0)
                    seq.append(None if m is None else _key(m))
        got[way] = seq
        assert tb.now_ns() == 24 * 50_000_000 and tb.slept_s == 0
    assert got["poll"] == got["loop"]
    assert len([k for k in got["poll"] if k is not None]) == (5 if filters else 10)


def test_strict_tx_check(can_log: Path) -> None:
    with can.Bus(interface="mcap", channel=str(can_log)) as bus:
        bus.send(can.Message(arbitration_id=0x102, is_extended_id=False, is_remote_frame=True,
                             dlc=8))
        with pytest.raises(ReplayMismatchError, match="differs from the recorded 200#0102"):
            bus.send(can.Message(arbitration_id=0x200, is_extended_id=False, data=b"\x01\x03"))
    with McapReplayBus(str(can_log), tx_check="record") as bus:
        for data in (b"", b"\x01\x02", b"\x09"):
            bus.send(can.Message(arbitration_id=0x200, is_extended_id=False, data=data))
        assert [bytes(m.data) for m in bus.sent] == [b"", b"\x01\x02", b"\x09"]
        assert bus.tx_mismatches == 2  # first differs (remote 0x102), third is beyond the log


def test_bad_replay_options(can_log: Path, tmp_path: Path) -> None:
    with pytest.raises(ReplayConfigError):
        can.Bus(interface="mcap", channel=str(can_log), rate=-1)
    with pytest.raises(ReplayConfigError):
        can.Bus(interface="mcap", channel=str(can_log), at_end="loop")
    with pytest.raises(ReplaySourceError):
        can.Bus(interface="mcap", channel=str(tmp_path / "missing.mcap"))
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    with pytest.raises(ReplaySourceError) as err:
        can.Bus(interface="mcap", channel=str(tmp_path / "junk.mcap"))
    # the path once, then the reason (it was "junk.mcap: junk.mcap: not an MCAP file")
    assert str(err.value).count("junk.mcap") == 1 and "not an MCAP file" in str(err.value)


def test_shutdown_unblocks_and_is_idempotent(can_log: Path) -> None:
    bus = can.Bus(interface="mcap", channel=str(can_log))
    bus.shutdown()
    bus.shutdown()
    with pytest.raises(can.CanOperationError):
        bus.recv(0.0)


# ------------------------------------------------------------------------- serial URL


@pytest.fixture
def serial_log(tmp_path: Path) -> Path:
    ns = 1_700_000_000_000_000_000
    chunks = [(ns, b"R1234\r"), (ns + 100_000_000, b"R12"), (ns + 150_000_000, b"35\rR0300\r")]
    return write_serial_mcap(tmp_path / "us.mcap", chunks, tx=[(ns + 10, b"\x01ping")])


def test_install_serial_handlers_is_idempotent() -> None:
    hil_mocks.install_serial_handlers()
    hil_mocks.install_serial_handlers()
    assert serial.protocol_handler_packages.count("hil_mocks.serial_urls") == 1


def test_url_grammar(serial_log: Path) -> None:
    opts = parse_url(f"mcapreplay://{serial_log}?topic=/ultrasound/serial/rx&rate=2")
    assert opts["path"] == str(serial_log) and opts["rate"] == 2.0
    assert opts["tx_topic"] == "/ultrasound/serial/tx" and opts["at_end"] == "none"
    assert parse_url("mcapreplay://rel/run.mcap")["path"] == "rel/run.mcap"
    for bad in ("mcapreplay://x.mcap?speed=1", "mcapreplay://x.mcap?rate=fast",
                "mcapreplay://", "mcapreplay://x.mcap?rate=1&rate=2"):
        with pytest.raises(ReplayConfigError):
            parse_url(bad)


def test_serial_replay_fast_and_timeouts(serial_log: Path) -> None:
    hil_mocks.install_serial_handlers()
    tb = ManualTimebase()
    port = serial.serial_for_url(f"mcapreplay://{serial_log}", timeout=0.5, timebase=tb)
    with port:
        assert port.in_waiting == 18
        assert port.read(6) == b"R1234\r"
        assert port.read(100) == b"R1235\rR0300\r"  # fewer than asked: after the timeout
        assert tb.slept_s == pytest.approx(0.5)
        assert port.read(1) == b"" and tb.slept_s == pytest.approx(1.0)
        port.timeout = 0
        assert port.read(1) == b"" and tb.slept_s == pytest.approx(1.0)  # non-blocking


def test_serial_replay_real_time(serial_log: Path) -> None:
    hil_mocks.install_serial_handlers()
    tb = ManualTimebase()
    url = f"mcapreplay://{serial_log}?rate=1&at_end=raise"
    with serial.serial_for_url(url, timeout=0.05, timebase=tb) as port:
        assert port.read(6) == b"R1234\r" and tb.slept_s == 0
        assert port.read(6) == b"" and tb.slept_s == pytest.approx(0.05)  # next chunk at 0.1 s
        assert port.read(6) == b"R12" and tb.slept_s == pytest.approx(0.1)  # arrived at timeout
        port.timeout = None
        assert port.read(9) == b"35\rR0300\r" and tb.slept_s == pytest.approx(0.15)
        with pytest.raises(ReplayExhaustedError):
            port.read(1)


def test_serial_tx_check(serial_log: Path) -> None:
    hil_mocks.install_serial_handlers()
    with serial.serial_for_url(f"mcapreplay://{serial_log}") as port:
        assert port.write(b"\x01pi") == 3
        with pytest.raises(ReplayMismatchError, match="byte 3"):
            port.write(b"NG")
    with serial.serial_for_url(f"mcapreplay://{serial_log}?tx_check=record") as port:
        port.write(b"\x01pong")
        assert bytes(port.written) == b"\x01pong" and port.tx_mismatches == 1


def test_serial_replay_deterministic(serial_log: Path) -> None:
    hil_mocks.install_serial_handlers()
    outs = []
    for _ in range(2):
        with serial.serial_for_url(f"mcapreplay://{serial_log}", timeout=0) as port:
            outs.append([port.read(4) for _ in range(6)])
    assert outs[0] == outs[1] == [b"R123", b"4\rR1", b"235\r", b"R030", b"0\r", b""]


# ------------------------------------------------------------------------- streaming


def test_replay_decodes_as_it_goes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The bus decodes one frame ahead, not the log (counted, not timed)."""
    import hil_mocks._source as source

    frames = [can.Message(timestamp=T0 + i / 100, arbitration_id=0x100 + i % 3,
                          is_extended_id=False, data=bytes([i % 256])) for i in range(2000)]
    path = write_can_mcap(tmp_path / "long.mcap", frames)
    made = 0
    real = source.frame_to_message

    def counting(*args: object) -> can.Message:
        nonlocal made
        made += 1
        return real(*args)  # type: ignore[arg-type]

    monkeypatch.setattr(source, "frame_to_message", counting)
    with can.Bus(interface="mcap", channel=str(path)) as bus:
        assert made == 1  # the first frame, read at open (its time starts the schedule)
        got = [bus.recv(0.0) for _ in range(10)]
        assert made == 10 and all(m is not None for m in got)  # no read-ahead beyond
        assert bus.frames_delivered == 10
        assert bus.frames_total == 2000  # one counting pass, on request
        rest = sum(1 for _ in iter(lambda: bus.recv(0.0), None))
    assert rest == 1990


def test_record_stream_any_topic_decodes_lazily(tmp_path: Path) -> None:
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    from hil_mocks._source import RecordStream
    from logs import Recorder

    path = tmp_path / "cam.mcap"
    ns = 1_700_000_000_000_000_000
    with Recorder(path, mode="offline") as rec:
        for i in range(30):
            img = CompressedImage(format="jpeg", data=bytes([i]) * 5000, frame_id="camera")
            rec.write("/camera/image", img, log_time_ns=ns + i * 66_666_667)
            rec.write("/ultrasound/range", UltrasoundRange(ns + i, 1.0), log_time_ns=ns + i)
    converted: list[int] = []

    def convert(record: object) -> tuple[int, bytes]:
        converted.append(record.log_time_ns)  # type: ignore[attr-defined]
        return record.log_time_ns, record.decode().data  # type: ignore[attr-defined]

    with RecordStream(path, ["/camera/image"], convert) as stream:
        assert converted == []  # nothing decoded before it is asked for
        first = stream.peek()
        assert first == (ns, bytes([0]) * 5000) and len(converted) == 1
        assert stream.pop() == first and stream.delivered == 1
        items = list(stream)
    assert [t for t, _ in items] == [ns + i * 66_666_667 for i in range(1, 30)]
    assert len(converted) == 30 and stream.exhausted
    with RecordStream(path, ["/camera/image"]) as raw:  # no convert: LogRecords
        assert isinstance(raw.peek().decode(), CompressedImage)  # type: ignore[union-attr]
    with pytest.raises(ReplaySourceError):
        RecordStream(tmp_path / "missing.mcap", ["/x"])


def test_serial_in_waiting_is_bounded_and_reads_get_everything(tmp_path: Path) -> None:
    from hil_mocks.serial_urls.protocol_mcapreplay import INPUT_BUFFER_BYTES

    hil_mocks.install_serial_handlers()
    ns = 1_700_000_000_000_000_000
    chunks = [(ns + i, bytes([i % 256]) * 1000) for i in range(300)]  # 300 kB due at once
    path = write_serial_mcap(tmp_path / "big.mcap", chunks)
    with serial.serial_for_url(f"mcapreplay://{path}", timeout=0) as port:
        waiting = port.in_waiting
        assert INPUT_BUFFER_BYTES <= waiting < INPUT_BUFFER_BYTES + 1000
        data = port.read(10**6)
        assert data == b"".join(c for _, c in chunks) and port.bytes_read == 300_000
        assert port.read(1) == b"" and port.exhausted
    with serial.serial_for_url(f"mcapreplay://{path}", timeout=0) as port:
        assert port.read(5) == b"\x00" * 5
        port.reset_input_buffer()  # everything due now is dropped
        assert port.in_waiting == 0 and port.read(1) == b""
