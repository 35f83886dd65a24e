"""The adapter side of SLCAN (Lawicel ASCII protocol), as a pure engine: bytes in, bytes out.

Source of the protocol: LAWICEL CANUSB manual, "ASCII commands" (www.can232.com/docs/
canusb_manual.pdf): every command ends in CR (0x0D); success is answered with CR, an error with
BEL (0x07); a transmit is answered ``z\\r`` (standard id) or ``Z\\r`` (extended id); received
frames are sent to the host as ``tiiildd..[ssss]\\r`` / ``Tiiiiiiiildd..[ssss]\\r`` (``ssss`` =
a millisecond timestamp 0..59999 in hex when ``Z1`` is on), remote frames as ``riiil`` /
``Riiiiiiiil``.

Commands answered: ``S0``-``S8`` (bit rate, only while closed), ``sxxyy`` (BTR registers),
``O`` (open), ``L`` (open listen-only), ``C`` (close), ``t T r R`` (transmit, only while open
and not listen-only), ``F`` (status flags, only while open), ``V`` (version ``Vhhss``),
``N`` (serial number ``Nxxxx``), ``Z0``/``Z1`` (timestamps, only while closed), ``M``/``m``
(acceptance code/mask, accepted and stored, not applied), and an empty line (CR).

Not modelled: acceptance filtering, the adapter's FIFO overrun and bus-error flags (``F`` always
answers ``F00``), CAN FD (``d D b B`` and ``Y`` are errors), auto-poll ``X``/``P``/``A``, the
``Q`` auto-start EEPROM, and serial flow control. The adapter starts "initialised" at
``default_bitrate`` (like adapters that keep the last rate), so a bare ``O`` opens it.
"""

from __future__ import annotations

import string
from dataclasses import dataclass, field

import can

OK = b"\r"
ERROR = b"\a"
_HEX = frozenset(string.hexdigits)
_MAX_LINE = 64  # longest valid command: T + 8 id + 1 dlc + 16 data = 26 chars

#: Lawicel S0..S8 (manual, "Sn[CR] Setup with standard CAN bit-rates")
BITRATES = {
    "0": 10_000, "1": 20_000, "2": 50_000, "3": 100_000, "4": 125_000,
    "5": 250_000, "6": 500_000, "7": 800_000, "8": 1_000_000,
}


@dataclass
class SlcanCounters:
    commands: int = 0
    errors: int = 0  #: commands answered with BEL
    frames_from_host: int = 0
    frames_to_host: int = 0
    frames_dropped_closed: int = 0  #: bus frames not forwarded because the channel was closed


@dataclass
class SlcanEngine:
    """State machine of an SLCAN adapter. Feed it host bytes; it returns its answer bytes."""

    default_bitrate: int = 500_000
    hw_version: int = 10
    sw_version: int = 13
    serial_number: str = "SIM0"
    is_open: bool = False
    listen_only: bool = False
    timestamps: bool = False
    counters: SlcanCounters = field(default_factory=SlcanCounters)

    def __post_init__(self) -> None:
        self.bitrate = self.default_bitrate
        self.btr: str | None = None
        self.acceptance_code = "00000000"
        self.acceptance_mask = "FFFFFFFF"
        self._buffer = bytearray()

    # ------------------------------------------------------------------------- host side
    def feed(self, data: bytes) -> tuple[bytes, list[can.Message]]:
        """Process host bytes. Returns (answer bytes, frames the host asked to transmit)."""
        replies = bytearray()
        frames: list[can.Message] = []
        for b in data:
            if b == 0x0D:
                line = bytes(self._buffer)
                self._buffer.clear()
                reply, frame = self._command(line)
                replies += reply
                if frame is not None:
                    frames.append(frame)
            elif b == 0x0A:
                continue  # LF after CR from terminals: ignored
            else:
                self._buffer.append(b)
                if len(self._buffer) > _MAX_LINE:
                    self._buffer.clear()
                    self.counters.errors += 1
                    replies += ERROR
        return bytes(replies), frames

    def _command(self, raw: bytes) -> tuple[bytes, can.Message | None]:
        self.counters.commands += 1
        try:
            line = raw.decode("ascii")
        except UnicodeDecodeError:
            return self._error(), None
        if not line:
            return OK, None
        cmd, arg = line[0], line[1:]
        if cmd in "tTrR":
            return self._transmit(cmd, arg)
        handler = {
            "S": self._set_bitrate, "s": self._set_btr, "O": self._open, "L": self._open_listen,
            "C": self._close, "F": self._flags, "V": self._version, "N": self._serial,
            "Z": self._timestamps, "M": self._acc_code, "m": self._acc_mask,
        }.get(cmd)
        if handler is None:
            return self._error(), None
        return handler(arg), None

    def _error(self) -> bytes:
        self.counters.errors += 1
        return ERROR

    def _set_bitrate(self, arg: str) -> bytes:
        if self.is_open or arg not in BITRATES:
            return self._error()
        self.bitrate, self.btr = BITRATES[arg], None
        return OK

    def _set_btr(self, arg: str) -> bytes:
        if self.is_open or len(arg) != 4 or not set(arg) <= _HEX:
            return self._error()
        self.btr = arg.upper()
        return OK

    def _open(self, arg: str) -> bytes:
        if arg or self.is_open:
            return self._error()
        self.is_open, self.listen_only = True, False
        return OK

    def _open_listen(self, arg: str) -> bytes:
        if arg or self.is_open:
            return self._error()
        self.is_open, self.listen_only = True, True
        return OK

    def _close(self, arg: str) -> bytes:
        if arg or not self.is_open:
            return self._error()
        self.is_open = False
        return OK

    def _flags(self, arg: str) -> bytes:
        if arg or not self.is_open:
            return self._error()
        return b"F00\r"

    def _version(self, arg: str) -> bytes:
        if arg:
            return self._error()
        return f"V{self.hw_version:02d}{self.sw_version:02d}\r".encode()

    def _serial(self, arg: str) -> bytes:
        if arg:
            return self._error()
        return f"N{self.serial_number}\r".encode()

    def _timestamps(self, arg: str) -> bytes:
        if self.is_open or arg not in ("0", "1"):
            return self._error()
        self.timestamps = arg == "1"
        return OK

    def _acc_code(self, arg: str) -> bytes:
        if self.is_open or len(arg) != 8 or not set(arg) <= _HEX:
            return self._error()
        self.acceptance_code = arg.upper()
        return OK

    def _acc_mask(self, arg: str) -> bytes:
        if self.is_open or len(arg) != 8 or not set(arg) <= _HEX:
            return self._error()
        self.acceptance_mask = arg.upper()
        return OK

    def _transmit(self, cmd: str, arg: str) -> tuple[bytes, can.Message | None]:
        if not self.is_open or self.listen_only:
            return self._error(), None
        extended = cmd in "TR"
        remote = cmd in "rR"
        id_len = 8 if extended else 3
        if len(arg) < id_len + 1 or not set(arg) <= _HEX:
            return self._error(), None
        can_id = int(arg[:id_len], 16)
        if not arg[id_len].isdigit():
            return self._error(), None
        dlc = int(arg[id_len])
        payload = arg[id_len + 1:]
        limit = 0x1FFFFFFF if extended else 0x7FF
        if can_id > limit or dlc > 8 or (remote and payload) or (
            not remote and len(payload) != 2 * dlc
        ):
            return self._error(), None
        msg = can.Message(
            arbitration_id=can_id,
            is_extended_id=extended,
            is_remote_frame=remote,
            dlc=dlc,
            data=b"" if remote else bytes.fromhex(payload),
        )
        self.counters.frames_from_host += 1
        return (b"Z\r" if extended else b"z\r"), msg

    # -------------------------------------------------------------------------- bus side
    def encode_rx(self, msg: can.Message, stamp_ms: int = 0) -> bytes | None:
        """The line the adapter sends the host for a bus frame; None while closed."""
        if not self.is_open:
            self.counters.frames_dropped_closed += 1
            return None
        if msg.is_extended_id:
            head = f"{'R' if msg.is_remote_frame else 'T'}{msg.arbitration_id:08X}{msg.dlc:d}"
        else:
            head = f"{'r' if msg.is_remote_frame else 't'}{msg.arbitration_id:03X}{msg.dlc:d}"
        body = "" if msg.is_remote_frame else bytes(msg.data).hex().upper()
        stamp = f"{stamp_ms % 60000:04X}" if self.timestamps else ""
        self.counters.frames_to_host += 1
        return (head + body + stamp + "\r").encode("ascii")
