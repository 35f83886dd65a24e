"""Which process made a file, and whether it is still running: for names a process gives to
its temporary files and directories, so that a later process can remove those a killed one
(SIGKILL, a power cut) left behind, and never those of a process still running.

A process is named by its pid, its start time (so a reused pid is another process) and the
pid namespace it runs in (a pid means something only inside its namespace: a name made in
another container, or on another host of a shared file system, is never judged stale).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path


def start_time(pid: int) -> int:
    """The process's start time in clock ticks since boot (/proc), 0 where unknown."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except (OSError, ValueError):
        return 0
    fields = text[text.rindex(")") + 2:].split()
    return int(fields[19])  # field 22 of proc(5); the first two are before the split


def pid_namespace() -> int:
    """The inode of this process's pid namespace (0 where unknown)."""
    try:
        return os.stat("/proc/self/ns/pid").st_ino
    except OSError:
        return 0


def host_tag() -> str:
    """8 hex digits naming this boot of this host and this pid namespace (the kernel's boot id
    with the namespace's inode; a namespace inode alone repeats from host to host)."""
    try:
        boot = Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        boot = ""
    return hashlib.sha1(f"{boot}/{pid_namespace()}".encode()).hexdigest()[:8]


def owner_alive(pid: int, start: int) -> bool:
    """Whether process ``pid`` started at ``start`` (0: unknown) still runs (True when unsure:
    it exists but belongs to another user)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except (OverflowError, ValueError):
        return False
    return start == 0 or start_time(pid) in (0, start)  # a reused pid is another process


def owner_tag() -> str:
    """``<host_tag>-<pid>-<start>`` of this process (see :func:`tag_owner_gone`)."""
    pid = os.getpid()
    return f"{host_tag()}-{pid}-{start_time(pid)}"


def tag_owner_gone(host: str, pid: str, start: str) -> bool:
    """For the three parts of an :func:`owner_tag`: True only when the tag was made on this
    host and namespace by a process that no longer runs."""
    return host == host_tag() and not owner_alive(int(pid), int(start))
