"""Ctrl-C and SIGTERM never land inside a write: the one interrupt mechanism of every command that writes a log.

Python runs signal handlers in the main thread, between bytecodes, whichever
thread the operating system delivered the signal to; a thread's signal mask
therefore protects nothing (the handler of a signal that landed in numpy's
thread still raises in the main thread, in the middle of a write). Instead,
`routed()` puts one handler on SIGINT and SIGTERM that looks at a process-wide
hold count: outside any `held()` block it raises KeyboardInterrupt at once (so
a blocking wait is still interrupted); inside, it only notes the signal, and
the outermost `held()` raises KeyboardInterrupt when it ends. A block can also
poll `pending()` to stop early at a safe point (the run loop does, between
ticks, so a log holds every tick whose outputs went out).
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from types import FrameType, TracebackType
from typing import Iterator

import _signal  # getsignal without signal's enum wrapping: 0.1 us instead of 7 us, for a check on every log write

_SIGNALS = (signal.SIGINT, signal.SIGTERM)
_SIGINT = int(signal.SIGINT)


class _State:
    __slots__ = ("depth", "signum")

    def __init__(self) -> None:
        self.depth = 0
        self.signum: int | None = None


_state = _State()


def _on_signal(signum: int, _frame: FrameType | None) -> None:
    if _state.depth:
        _state.signum = signum
        return
    raise KeyboardInterrupt


@contextmanager
def routed() -> Iterator[None]:
    """Route SIGINT and SIGTERM through the hold count for the block (a command's whole run), then restore the handlers before it.

    Main thread only; elsewhere nothing changes.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.signal(sig, _on_signal) for sig in _SIGNALS}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def ignore_further() -> None:
    """Ignore SIGINT and SIGTERM from now on: the process is already ending because of one."""
    if threading.current_thread() is threading.main_thread():
        for sig in _SIGNALS:
            signal.signal(sig, signal.SIG_IGN)


def is_held() -> bool:
    """True inside a `held()` block."""
    return _state.depth > 0


def pending() -> int | None:
    """The signal that came in during the current hold and is not yet acted on, or None."""
    return _state.signum


class held:
    """Context manager: SIGINT and SIGTERM inside the block wait for its end (nested blocks: the outermost end).

    Cheap enough for every log write (two attribute updates). If the handler is
    not ours (a library caller outside `routed()`), the outermost
    block installs it for its duration, from the main thread.
    """

    __slots__ = ("_restore",)

    def __enter__(self) -> None:
        self._restore = None
        if not _state.depth and _signal.getsignal(_SIGINT) is not _on_signal \
                and threading.current_thread() is threading.main_thread():
            self._restore = {sig: signal.signal(sig, _on_signal) for sig in _SIGNALS}
        _state.depth += 1

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        _state.depth -= 1
        if _state.depth:
            return
        if self._restore is not None:
            for sig, handler in self._restore.items():
                signal.signal(sig, handler)
        if _state.signum is not None:
            _state.signum = None
            if exc_type is None:
                raise KeyboardInterrupt
