"""Fixtures for the driver tests: fail any test that leaks a CAN bus or a driver thread."""

from __future__ import annotations

import gc
import logging
import threading
from collections.abc import Iterator

import pytest

DRIVER_THREADS = {"EncoderDriver", "RangefinderDriver"}


@pytest.fixture(autouse=True)
def no_leaked_buses_or_threads(caplog: pytest.LogCaptureFixture) -> Iterator[None]:
    caplog.set_level(logging.WARNING, logger="can")
    yield
    gc.collect()
    records = [*caplog.get_records("setup"), *caplog.get_records("call"), *caplog.records]
    leaked = [r.getMessage() for r in records if "not properly shut down" in r.getMessage()]
    assert not leaked, f"leaked CAN buses: {leaked}"
    alive = [t.name for t in threading.enumerate() if t.name in DRIVER_THREADS and t.is_alive()]
    assert not alive, f"driver threads still running: {alive}"
