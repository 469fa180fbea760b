"""One run per folder: a run holds an advisory lock on `<folder>/run.lock` while it writes there.

The lock is the kernel's (`fcntl.flock`), so a run that dies, however it dies, lets go of it; the file
names the holder (pid, host, start time) for the error a second run prints.
"""
from __future__ import annotations

import fcntl
import glob
import os
import socket
import time

from jaxnav.errors import ConfigError

FILENAME = "run.lock"
TEMP_GLOB = ".tmp-*"  # what `checkpoint.atomic_write` leaves behind when it is killed mid-write


class RunLock:
    """Hold the run folder's lock for the life of the object (`release`, or the process's end)."""

    def __init__(self, folder: str, flag: str):
        path = os.path.join(folder, FILENAME)
        self._file = open(path, "a+")
        try:
            fcntl.flock(self._file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._file.seek(0)
            holder = self._file.read().strip() or "another process"
            self._file.close()
            raise ConfigError(f"{flag} {folder}: another run is writing there ({holder}); wait for it to end, "
                              "or choose another folder") from None
        self._file.seek(0)
        self._file.truncate()
        self._file.write(f"pid {os.getpid()} on {socket.gethostname()} since {time.strftime('%Y-%m-%d %H:%M:%S')}\n")
        self._file.flush()

    def release(self) -> None:
        """Let go (the file stays: removing it would race a run opening it to wait)."""
        if not self._file.closed:
            self._file.close()


def remove_partial_writes(folder: str) -> list[str]:
    """Delete what writes killed midway left in `folder` (only its holder may: take the lock first)."""
    found = sorted(glob.glob(os.path.join(folder, TEMP_GLOB)))
    for path in found:
        os.unlink(path)
    return found
