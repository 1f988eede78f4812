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

An import made while routed is a held block too (`builtins.__import__` is
wrapped for the block, main thread only): a signal in the middle of one would
leave a half-made module behind, and a KeyboardInterrupt raised inside code
that CPython runs from a source string (the `eval` of collections.namedtuple,
the `exec` of dataclasses, which imports run) is remembered by CPython 3.11
as unhandled even when caught, so that `python -m` then ends the process by
SIGINT instead of with its exit status. numpy imports numpy.random lazily,
when a run builds its sensors, outside any other held block: that was the
exit status -2 after "interrupted" that bench/live_stress found.
`forget_handled_interrupt()` clears that record once the command has handled
the interrupt and decided its status (nxtway.cli.entry).
"""

from __future__ import annotations

import _signal  # getsignal without signal's enum wrapping: 0.1 us instead of 7 us, for a check on every log write
import builtins
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType, TracebackType

_SIGNALS = (signal.SIGINT, signal.SIGTERM)
_SIGINT = int(signal.SIGINT)


class _State:
    __slots__ = ("depth", "signum", "ignoring")

    def __init__(self) -> None:
        self.depth = 0
        self.signum: int | None = None
        self.ignoring = False  # ignore_further() was called: the process is ending because of a signal


_state = _State()


def _on_signal(signum: int, _frame: FrameType | None) -> None:
    if _state.depth:
        _state.signum = signum
        return
    raise KeyboardInterrupt


@contextmanager
def routed() -> Iterator[None]:
    """Route SIGINT and SIGTERM through the hold count for the block (a command's whole run), imports held, then restore the handlers before it.

    A KeyboardInterrupt ending the block ignores further signals first (the
    process is ending because of one: a second one must not kill it while it
    says so, nor after), and handlers ignored that way stay ignored. Main
    thread only; elsewhere nothing changes.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _state.ignoring = False  # a new command in this process (a test's)
    previous = {}
    previous_import = builtins.__import__
    try:
        for sig in _SIGNALS:  # a signal pending under the old handler may raise here: the block never begins, nothing stays ours
            previous[sig] = signal.signal(sig, _on_signal)
        builtins.__import__ = _held_import(previous_import, threading.main_thread().ident)
        yield
    except KeyboardInterrupt:
        ignore_further()
        raise
    finally:
        builtins.__import__ = previous_import
        if not _state.ignoring:
            for sig, handler in previous.items():
                signal.signal(sig, handler)


def _held_import(original_import, main_ident: int | None):
    """builtins.__import__ as a held block in the main thread (the hold is process-wide, and its end raises in the thread that ends it).

    A signal during an import is raised when it ends, even if the import failed:
    an ImportError that its caller would catch must not swallow a Ctrl-C.
    """
    get_ident = threading.get_ident

    def __import__(name, globals=None, locals=None, fromlist=(), level=0):  # noqa: A001 - the builtin's stand-in
        if _state.depth or _state.ignoring or get_ident() != main_ident:
            return original_import(name, globals, locals, fromlist, level)
        _state.depth += 1
        try:
            return original_import(name, globals, locals, fromlist, level)
        finally:
            _state.depth -= 1
            if _state.signum is not None and not _state.depth:
                _state.signum = None
                raise KeyboardInterrupt  # noqa: B012 - in place of the module or of the import's own error, on purpose
    return __import__


def ignore_further() -> None:
    """Ignore SIGINT and SIGTERM from now on: the process is already ending because of one."""
    if threading.current_thread() is threading.main_thread():
        _state.ignoring = True
        for sig in _SIGNALS:
            signal.signal(sig, signal.SIG_IGN)


def forget_handled_interrupt() -> None:
    """Clear CPython's record of a KeyboardInterrupt that left code run from a source string, once the command has handled it.

    CPython (3.8 to 3.13 at least) sets that record when such code ends in
    KeyboardInterrupt, even if a caller then catches it, and Py_RunMain (`python
    -m`) ends the process by SIGINT at exit when it is set; it clears it at the
    start of every evaluation of a source string. Call after `ignore_further()`,
    so that no handler can raise inside this one.
    """
    exec("pass")  # noqa: S102 - a source string, for the reset its evaluation does (see above)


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
    block installs it for its duration, from the main thread, on the signals
    that are not ignored: a sweep's pool worker ignores SIGINT (Ctrl-C is its
    main process's), and a hold must not turn one into a KeyboardInterrupt.
    A signal that comes before SIGINT's handler is ours raises from held()
    itself (the block never begins); one that comes after is noted until the
    end, SIGINT's handler restored last; whatever is raised, the count comes
    back down (see __enter__).
    """

    __slots__ = ("_restore",)

    def __enter__(self) -> None:
        self._restore: list[tuple[int, object]] | None = None
        _state.depth += 1  # from here into the try, no call: Python runs a pending signal's handler only after calls and on loops
        if _state.depth > 1:
            return
        try:
            if _signal.getsignal(_SIGINT) is not _on_signal and not _state.ignoring \
                    and threading.current_thread() is threading.main_thread():  # (once ignoring, signals stay ignored)
                self._restore = restore = []
                for sig in _SIGNALS:
                    previous = signal.getsignal(sig)
                    if previous is not signal.SIG_IGN:
                        restore.append((sig, previous))
                        signal.signal(sig, _on_signal)
        except BaseException:
            # A signal as the hold began: until SIGINT's handler is ours, Python's default one raises after any call here
            # (and from signal.signal(), which first runs the handlers of signals already pending). The block never
            # begins. (Let through, that once left the count up for good, and every later "held" write open to the next
            # Ctrl-C: a tick's input logged without its output, found by test_log_files on a loaded machine.)
            _state.depth -= 1
            _state.signum = None
            for sig, previous in self._restore or ():
                signal.signal(sig, previous)
            self._restore = None
            raise

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        noted = None
        try:
            if self._restore is not None:  # the outermost block's, still counted; SIGINT's last, so our handler notes until then
                for sig, previous in reversed(self._restore):
                    signal.signal(sig, previous)
        finally:  # whatever the restoring raised (a signal after SIGINT's own handler is back), the count comes down
            _state.depth -= 1
            if not _state.depth:
                noted, _state.signum = _state.signum, None
        if noted is not None and exc_type is None:
            raise KeyboardInterrupt
