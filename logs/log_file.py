"""Where a log is written while it is being written: a locked `.partial` file beside it, renamed into place at the end.

A log at its own name is therefore always one whole run's log (finished, or
marked aborted), never a mix of two runs and never one still being written.
`NAME.partial.mcap` is a log in progress, or the remains of a run that was
killed (every completed chunk of it is readable). The partial file is locked
(flock) while it is written: a second run given the same destination is
refused clearly, and a partial left by a dead run is taken over. A FIFO or a
character device (a pipe to another program, /dev/null) is written straight.
"""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path

from core.errors import NxtwayError
from core.filelock import open_locked

_DIRECT_KINDS = (stat.S_ISFIFO, stat.S_ISCHR)


class LogWriteError(NxtwayError):
    """The log cannot be created or written (the path, the disk, another run writing it)."""


def partial_path(path: str | os.PathLike) -> Path:
    """The file a log destined for `path` is written to until it is finished: `x.mcap` -> `x.partial.mcap`."""
    dest = Path(path)
    return dest.with_name(f"{dest.stem}.partial{dest.suffix}" if dest.suffix else f"{dest.name}.partial")


def _why(exc: OSError) -> str:
    return exc.strerror or str(exc)


class LogFile:
    """An open, locked file descriptor for a log destined for `path`; `commit()` puts it in place and closes it."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self.partial: Path | None = None
        try:
            mode = os.stat(self.path).st_mode
        except FileNotFoundError:
            mode = None
        except OSError as exc:
            raise LogWriteError(f"cannot write log {self.path}: {_why(exc)}") from exc
        if mode is not None and stat.S_ISDIR(mode):
            raise LogWriteError(f"cannot write log {self.path}: it is a directory; give a file name")
        if mode is not None and any(test(mode) for test in _DIRECT_KINDS):
            self.fd = self._open_direct(mode)
            return
        target = Path(os.path.realpath(self.path)) if self.path.is_symlink() else self.path
        if target.name.endswith((".partial.mcap", ".partial")):
            raise LogWriteError(f"cannot write log {self.path}: a name ending .partial.mcap is where a run writes its log while it "
                                "runs (another run's, or a killed one's): give the log its own name")
        self.path = target
        self._make_parent(target)
        self.partial = partial_path(target)
        self.fd = self._open_locked(self.partial)

    def _make_parent(self, target: Path) -> None:
        parent = target.parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except FileExistsError as exc:
            raise LogWriteError(f"cannot write log {self.path}: {exc.filename or parent} is not a directory") from exc
        except OSError as exc:
            raise LogWriteError(f"cannot write log {self.path}: {_why(exc)} ({exc.filename or parent})") from exc

    def _open_direct(self, mode: int) -> int:
        flags = os.O_WRONLY | (os.O_NONBLOCK if stat.S_ISFIFO(mode) else 0)
        try:
            fd = os.open(self.path, flags)
        except OSError as exc:
            if exc.errno == errno.ENXIO:
                raise LogWriteError(f"cannot write log {self.path}: it is a FIFO and no process is reading it") from exc
            raise LogWriteError(f"cannot write log {self.path}: {_why(exc)}") from exc
        os.set_blocking(fd, True)
        return fd

    def _open_locked(self, partial: Path) -> int:
        """Open and lock the partial file; refuse if a live process holds it; retry if it was renamed away meanwhile."""
        while True:
            try:
                fd = open_locked(partial)
            except OSError as exc:
                raise LogWriteError(f"cannot write log {self.path}: {_why(exc)} ({partial})") from exc
            if fd is None:
                raise LogWriteError(f"cannot write log {self.path}: another run is writing it now ({partial} is locked); "
                                    "give this run another --out, or wait") from None
            try:
                same = os.path.samestat(os.fstat(fd), os.stat(partial))
            except FileNotFoundError:
                same = False
            if same:
                os.ftruncate(fd, 0)
                return fd
            os.close(fd)  # the run we waited on renamed it into place just now: start a new partial file

    def discard(self) -> None:
        """Close and remove the partial file: the log could not even be started."""
        fd, self.fd = self.fd, None
        if fd is None:
            return
        os.close(fd)
        if self.partial is not None:
            self.partial.unlink(missing_ok=True)

    def keep_unfinished(self) -> None:
        """Close without putting the file in place: a log whose writing failed stays NAME.partial.mcap (readable up to its
        last whole chunk), and a log already at NAME is untouched."""
        fd, self.fd = self.fd, None
        if fd is not None:
            os.close(fd)

    def commit(self) -> None:
        """Rename the partial file to the log's name (when it has one) and close; safe to call twice."""
        fd, self.fd = self.fd, None
        if fd is None:
            return
        try:
            if self.partial is not None:
                os.replace(self.partial, self.path)
        except OSError as exc:
            raise LogWriteError(f"cannot put log {self.path} in place: {_why(exc)}; it is in {self.partial}") from exc
        finally:
            os.close(fd)
