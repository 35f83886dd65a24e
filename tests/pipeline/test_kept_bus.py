"""The replay's CAN transport (``hil.pipeline.stages._KeptBus`` over the ``mcap`` bus): its
one-call poll gives what ``can.BusABC.recv`` gives, frame for frame, with and without filters,
for frames of every length, several at one instant or none due."""

from __future__ import annotations

import tempfile
from pathlib import Path

import can
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.pipeline.stages import _KeptBus
from hil_mocks.timebase import ManualTimebase
from logs import Recorder
from logs.schemas import CanFrame

T0_NS = 1_700_000_000_000_000_000

FRAMES = st.lists(st.tuples(st.sampled_from([0x101, 0x102, 0x7FF]),
                            st.binary(min_size=0, max_size=8),
                            st.integers(0, 3)), min_size=1, max_size=25)


def _log(path: Path, frames: list[tuple[int, bytes, int]]) -> list[int]:
    times, t = [], T0_NS
    with Recorder(path, overwrite=True) as rec:
        for ident, data, gap in frames:
            t += gap * 5_000_000  # several frames may share an instant
            rec.write("/can/rx", CanFrame(arbitration_id=ident, data=data, dlc=len(data),
                                          channel="sim", stamp_ns=t), log_time_ns=t)
            times.append(t)
    return times


def _polls(path: Path, times: list[int], fast: bool, filters: object) -> list[object]:
    tb = ManualTimebase(times[0])
    kept = _KeptBus(can.Bus(interface="mcap", channel=str(path), rate=1.0, timebase=tb))
    if filters is not None:
        kept.set_filters(filters)  # type: ignore[arg-type]
    got: list[object] = []
    try:
        for t in [*times, times[-1] + 1]:
            tb.set_ns(t)
            for _ in range(3):  # a frame due now, then nothing (or the next one at this t)
                msg = kept.recv(0.0) if fast else can.BusABC.recv(kept, 0.0)
                got.append(None if msg is None else (
                    msg.timestamp, msg.arbitration_id, bytes(msg.data), msg.dlc, msg.is_rx))
            got.append(kept.inner.frames_delivered)
    finally:
        kept.close()
    return got


@settings(max_examples=40, deadline=None)
@given(frames=FRAMES, filtered=st.booleans())
def test_poll_equals_busabc_recv(frames: list[tuple[int, bytes, int]], filtered: bool) -> None:
    filters = [{"can_id": 0x101, "can_mask": 0x7FF}] if filtered else None
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "can.mcap"
        times = _log(path, frames)
        assert _polls(path, times, True, filters) == _polls(path, times, False, filters)
