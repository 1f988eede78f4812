"""Ctrl-C and SIGTERM during a run take effect between ticks, so a log holds every tick whose outputs went out.

Inside `between_ticks()`, SIGINT and SIGTERM only set a flag; the run loop
raises KeyboardInterrupt after the tick's observers have seen it. Python
runs signal handlers in the main thread whichever thread the signal lands
in, so no other thread of the process (numpy's, a link's) can be interrupted
instead. Outside the main thread the handlers cannot be set and nothing changes.
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from typing import Iterator

_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Pending:
    """Whether an interrupt came in, and which signal."""

    __slots__ = ("signum",)

    def __init__(self) -> None:
        self.signum: int | None = None

    def __bool__(self) -> bool:
        return self.signum is not None


@contextmanager
def between_ticks() -> Iterator[Pending]:
    """Hold SIGINT and SIGTERM as a flag for the block; an interrupt still pending at its end is raised then."""
    pending = Pending()
    if threading.current_thread() is not threading.main_thread():
        yield pending
        return

    def hold(signum: int, _frame: object) -> None:
        pending.signum = signum

    previous = {sig: signal.signal(sig, hold) for sig in _SIGNALS}
    try:
        yield pending
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if pending:
        raise KeyboardInterrupt
