"""Frame checksums used by the encoder codecs. Pure functions on bytes.

Public API (stable)::

    sum8(payload: bytes) -> int                      # sum of bytes mod 256
    honda_checksum(arbitration_id: int, payload: bytes, *, extended: bool) -> int
    CHECKSUM_ALGORITHMS: dict[str, ...]              # "sum8", "honda"

Both take the payload with the checksum bits already zeroed (see
:func:`drivers.encoders.mapping.DbcWheelDecoder`, which zeroes them from the DBC layout).
"""

from __future__ import annotations

from collections.abc import Callable


def sum8(payload: bytes) -> int:
    """Sum of all bytes mod 256 (the project's encoder board: bytes 0..6, checksum in byte 7)."""
    return sum(payload) & 0xFF


def honda_checksum(arbitration_id: int, payload: bytes, *, extended: bool = False) -> int:
    """The 4-bit Honda checksum.

    Source: commaai/opendbc, ``honda_checksum`` in the CAN packer (MIT): the sum of all
    nibbles of the arbitration id and of the payload (checksum nibble zeroed), subtracted from 8,
    plus 3 for 29-bit ids, mod 16.
    """
    total = 0
    addr = arbitration_id
    while addr:
        total += addr & 0xF
        addr >>= 4
    for byte in payload:
        total += (byte & 0xF) + (byte >> 4)
    value = 8 - total
    if extended:
        value += 3
    return value & 0xF


def _honda(arbitration_id: int, payload: bytes, extended: bool) -> int:
    return honda_checksum(arbitration_id, payload, extended=extended)


def _sum8(arbitration_id: int, payload: bytes, extended: bool) -> int:
    return sum8(payload)


#: name -> f(arbitration_id, payload_with_checksum_zeroed, extended) -> checksum value
CHECKSUM_ALGORITHMS: dict[str, Callable[[int, bytes, bool], int]] = {
    "sum8": _sum8,
    "honda": _honda,
}
