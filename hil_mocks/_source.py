"""Loading recorded CAN frames and serial chunks from MCAP through :mod:`logs`."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from hil_mocks.errors import ReplaySourceError
from logs import read_messages
from logs.errors import LogError
from logs.schemas import CanFrame, SerialChunk
from logs.schemas import decode as decode_schema

CAN_TOPICS = ("/can/rx", "/can/tx")


@dataclass(frozen=True, slots=True)
class TimedFrame:
    log_time_ns: int
    message: can.Message


@dataclass(frozen=True, slots=True)
class TimedChunk:
    log_time_ns: int
    data: bytes


def _decoded(record: Any) -> Any:
    return decode_schema(record.schema_name, bytes(record.data))


def frame_to_message(frame: CanFrame, log_time_ns: int) -> can.Message:
    """A recorded frame as python-can gave it: its own stamp, else the host receive time."""
    stamp_ns = frame.stamp_ns or log_time_ns
    return can.Message(
        timestamp=stamp_ns / 1_000_000_000,  # int/int: correctly rounded
        arbitration_id=frame.arbitration_id,
        is_extended_id=frame.is_extended_id,
        is_remote_frame=frame.is_remote_frame,
        is_error_frame=frame.is_error_frame,
        is_fd=frame.is_fd,
        bitrate_switch=frame.bitrate_switch,
        error_state_indicator=frame.error_state_indicator,
        dlc=frame.dlc,
        data=frame.data,
        channel=frame.channel or None,
        is_rx=frame.direction == "rx",
        check=False,
    )


def _check_path(path: str | os.PathLike[str]) -> Path:
    p = Path(path)
    if not p.is_file():
        raise ReplaySourceError(f"{p}: no such MCAP file")
    return p


def load_frames(
    path: str | os.PathLike[str], topic: str, *, can_channel: str | None = None
) -> list[TimedFrame]:
    """Every frame on ``topic`` (log-time order), optionally only those of ``can_channel``."""
    p = _check_path(path)
    out: list[TimedFrame] = []
    try:
        with read_messages([p], topics=[topic]) as stream:
            for record in stream:
                frame = _decoded(record)
                if not isinstance(frame, CanFrame):
                    raise ReplaySourceError(f"{p}: {topic} carries {record.schema_name}")
                if can_channel is not None and frame.channel != can_channel:
                    continue
                message = frame_to_message(frame, record.log_time_ns)
                out.append(TimedFrame(record.log_time_ns, message))
    except LogError as exc:
        raise ReplaySourceError(f"{p}: {exc}") from exc
    return out


def load_chunks(path: str | os.PathLike[str], topic: str) -> list[TimedChunk]:
    """Every serial chunk on ``topic`` (log-time order)."""
    p = _check_path(path)
    out: list[TimedChunk] = []
    try:
        with read_messages([p], topics=[topic]) as stream:
            for record in stream:
                chunk = _decoded(record)
                if not isinstance(chunk, SerialChunk):
                    raise ReplaySourceError(f"{p}: {topic} carries {record.schema_name}")
                out.append(TimedChunk(record.log_time_ns, chunk.data))
    except LogError as exc:
        raise ReplaySourceError(f"{p}: {exc}") from exc
    return out
