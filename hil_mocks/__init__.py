"""Replay backends and device simulators, selected by strings; never imported by drivers."""

from __future__ import annotations

import threading

import serial

SERIAL_HANDLER_PACKAGE = "hil_mocks.serial_urls"
_install_lock = threading.Lock()


def install_serial_handlers() -> None:
    """Add :mod:`hil_mocks.serial_urls` to ``serial.protocol_handler_packages`` once.

    Idempotent and thread-safe; afterwards ``serial.serial_for_url("mcapreplay://...")`` works.
    """
    with _install_lock:
        if SERIAL_HANDLER_PACKAGE not in serial.protocol_handler_packages:
            serial.protocol_handler_packages.append(SERIAL_HANDLER_PACKAGE)


__all__ = ["install_serial_handlers", "SERIAL_HANDLER_PACKAGE"]
