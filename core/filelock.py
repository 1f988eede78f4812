"""An exclusive lock on a file that another process may hold (flock): released when its descriptor is closed or its
process dies, so a killed writer never leaves a lock behind."""

from __future__ import annotations

import fcntl
import os


def open_locked(path: str | os.PathLike, flags: int = os.O_WRONLY) -> int | None:
    """The path opened (created if missing) and locked exclusively; None if another open file holds the lock now.
    OSError where it cannot be opened."""
    fd = os.open(path, flags | os.O_CREAT | os.O_CLOEXEC, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    return fd
