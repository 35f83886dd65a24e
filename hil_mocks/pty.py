"""Real pseudo-terminals (``os.openpty``) for simulated serial devices, with unplug/replug.

A :class:`PtyDevice` owns the master side; the driver opens :attr:`PtyDevice.path` exactly as it
would open ``/dev/ttyUSB0``. With ``link_path`` given, :attr:`path` is a symlink to the current
slave (``/dev/pts/N``): :meth:`unplug` closes the master and removes the link (the driver's next
read sees the hang-up, like a USB adapter pulled out) and :meth:`replug` opens a fresh pty and
points the link at it (the device comes back under the same name).

The slave is put in raw mode at once and one slave descriptor is held open by the device, so
bytes written before the driver opens the port are not echoed or translated, and the master
never sees EIO merely because no one has the slave open.

Not modelled: baud rate (bytes move as fast as the kernel copies them), parity/framing errors,
modem lines (CTS/DSR/RI/CD read as the pty gives them), and a real USB adapter's latency timer.
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import threading
import tty
from pathlib import Path
from types import TracebackType

from hil_mocks.errors import PtyError


class PtyDevice:
    """The device end of a pseudo-terminal. Context manager; :meth:`close` is idempotent."""

    def __init__(self, link_path: str | os.PathLike[str] | None = None) -> None:
        self._link = Path(link_path) if link_path is not None else None
        self._lock = threading.Lock()
        self._master: int | None = None
        self._slave: int | None = None
        self._slave_name = ""
        self.closed = False
        self.bytes_written = 0
        self.bytes_lost = 0  #: bytes the kernel buffer refused (driver not reading)
        self._open_pty()

    # --------------------------------------------------------------------- lifecycle
    def _open_pty(self) -> None:
        try:
            master, slave = os.openpty()
        except OSError as exc:
            raise PtyError(f"cannot open a pseudo-terminal: {exc}") from exc
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self._slave_name = os.ttyname(slave)
        if self._link is not None:
            with contextlib.suppress(FileNotFoundError):
                self._link.unlink()
            self._link.symlink_to(self._slave_name)

    def _close_pty(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None
        if self._link is not None:
            with contextlib.suppress(FileNotFoundError):
                self._link.unlink()

    @property
    def path(self) -> str:
        """What the driver opens: the link if there is one, else the slave tty path."""
        return str(self._link) if self._link is not None else self._slave_name

    @property
    def slave_name(self) -> str:
        """The current ``/dev/pts/N``."""
        return self._slave_name

    @property
    def plugged(self) -> bool:
        return self._master is not None

    def unplug(self) -> None:
        """Close the master (the driver sees a hang-up) and remove the link."""
        with self._lock:
            self._close_pty()

    def replug(self) -> None:
        """Open a new pty and point the link at it (no-op if plugged)."""
        with self._lock:
            if self.closed:
                raise PtyError("pty device is closed")
            if self._master is None:
                self._open_pty()

    def set_plugged(self, plugged: bool) -> None:
        """Fault-injection hook: :meth:`replug` if ``plugged`` else :meth:`unplug`."""
        if plugged:
            self.replug()
        else:
            self.unplug()

    def close(self) -> None:
        with self._lock:
            if not self.closed:
                self.closed = True
                self._close_pty()

    def __enter__(self) -> PtyDevice:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -------------------------------------------------------------------------- I/O
    def write(self, data: bytes) -> int:
        """Write to the driver; returns bytes accepted. While unplugged, nothing is accepted."""
        with self._lock:
            if self._master is None:
                return 0
            try:
                n = os.write(self._master, data)
            except BlockingIOError:
                n = 0
            except OSError as exc:
                raise PtyError(f"pty write failed: {exc}") from exc
            self.bytes_written += n
            self.bytes_lost += len(data) - n
            return n

    def read(self, timeout_s: float = 0.0, max_bytes: int = 4096) -> bytes:
        """What the driver wrote, waiting up to ``timeout_s``; b'' on timeout or unplugged."""
        master = self._master
        if master is None:
            return b""
        try:
            ready, _, _ = select.select([master], [], [], max(0.0, timeout_s))
        except (OSError, ValueError):
            return b""  # closed under our feet by unplug()
        if not ready:
            return b""
        try:
            return os.read(master, max_bytes)
        except BlockingIOError:
            return b""
        except OSError as exc:
            if exc.errno in (errno.EIO, errno.EBADF):
                return b""
            raise PtyError(f"pty read failed: {exc}") from exc

