"""The `nxtway` command: one subcommand per job, each in its own module.

A subcommand module is imported only when it is asked for (as python-can
finds its interfaces) and provides ``add_arguments(parser)`` and
``run(args) -> int``.
"""

from __future__ import annotations

import os
import signal
import sys

_main_started = False


def _interrupted_early(signum: int, frame: object) -> None:
    """A Ctrl-C or SIGTERM while the command line's own modules load (argparse, gettext): nothing has been opened or
    written yet, so the command ends at once with the status any interrupted command gives (130), not a traceback.
    Once main() has run (its signals routed while the command ran), a late one changes nothing: the status stands."""
    if _main_started:
        return
    os.write(2, b"nxtway: interrupted\n")
    os._exit(130)


if __name__ == "__main__" or os.path.basename(sys.argv[0] if sys.argv else "") == "nxtway":  # the command, not an import
    for _sig in (signal.SIGINT, signal.SIGTERM):  # until main() routes signals (core.interrupts); an ignored one stays ignored
        if signal.getsignal(_sig) is not signal.SIG_IGN:
            signal.signal(_sig, _interrupted_early)

import argparse  # noqa: E402
import difflib  # noqa: E402
import importlib  # noqa: E402

# nxtway's matrices are 4x4 at most: OpenBLAS's thread pool (one thread per core, spinning after each call) only burns
# CPU that a sweep's other workers need. Set before numpy is first imported; an explicit setting is kept.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from core import interrupts  # noqa: E402
from core.errors import NxtwayError  # noqa: E402

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "sil": ("nxtway.cmd_sil", "run SIL scenarios (default: the built-in demo scenario) and log each to MCAP"),
    "gains": ("nxtway.cmd_gains", "design the LQR servo gains on the linear model"),
    "replay": ("nxtway.cmd_replay", "rerun the firmware on a recorded log and check it bit for bit"),
    "info": ("logs.cmd_info", "summarise an MCAP log"),
    "plot": ("logs.cmd_plot", "plot an MCAP log to a PNG"),
    "hil": ("hil.cmd_hil", "run the firmware against a device over a serial or CAN link"),
    "device": ("hil.cmd_device", "emulate the device side of the HIL link (plant + NXT sensors)"),
    "sweep": ("sweep.cmd_sweep", "run a sweep: many scenario variants at once, one results table (docs/sweeps.md)"),
}


class _Parser(argparse.ArgumentParser):
    """argparse, with the nearest known option named when one is not known (--duraton: did you mean --duration?)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        if message.startswith("unrecognized arguments: "):
            parsers = [self] + [p for a in self._actions if isinstance(a, argparse._SubParsersAction) for p in a.choices.values()]
            known = sorted({o for p in parsers for a in p._actions for o in a.option_strings if o.startswith("--")})
            for word in message.removeprefix("unrecognized arguments: ").split():
                near = difflib.get_close_matches(word.split("=")[0], known, n=1) if word.startswith("--") else []
                if near:
                    message += f" (did you mean {near[0]}?)"
                    break
        super().error(message)


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The top-level parser; with `only`, just that subcommand's module is imported."""
    parser = _Parser(prog="nxtway", description="NXTway-GS firmware simulator: SIL, HIL, MCAP logs, replay.")
    parser.add_argument("--version", action="store_true", help="print nxtway's version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, (module_name, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if only == name:
            importlib.import_module(module_name).add_arguments(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script."""
    global _main_started
    _main_started = True
    argv = list(sys.argv[1:] if argv is None else argv)
    name = next((a for a in argv if not a.startswith("-")), None)
    if name not in COMMANDS:
        if not argv or argv[0] in ("-h", "--help"):
            build_parser().print_help()
            return 0
        if argv[0] == "--version":
            from core.version import software_version

            print(f"nxtway {software_version()}")
            return 0
        what = f"unknown command '{name}'" if name else f"unknown option '{argv[0]}'"
        near = difflib.get_close_matches(name or argv[0].lstrip("-"), list(COMMANDS), n=1)
        hint = f"; did you mean '{near[0]}'?" if near else ""
        print(f"nxtway: error: {what} (commands: {', '.join(COMMANDS)}; see nxtway --help){hint}", file=sys.stderr)
        return 2
    try:
        with interrupts.routed():  # from here on a signal is a clean "interrupted", even while the command's modules load
            with interrupts.held():  # a signal in the middle of an import leaves broken modules (even a crash): it waits for the end
                parser = build_parser(only=name)
                module = importlib.import_module(COMMANDS[name][0])
            args = parser.parse_args(argv)
            try:
                return int(module.run(args) or 0)
            finally:
                _close_open_logs(sys.exc_info()[1])
    except NxtwayError as exc:
        print(f"nxtway {name}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except RecursionError:  # what an input nested thousands of levels deep does to any recursive reader or writer
        print(f"nxtway {name}: error: an input is nested too deeply to handle (a table, array or dotted key thousands of levels deep)",
              file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        interrupts.ignore_further()  # a second Ctrl-C while saying so is not a traceback
        print(f"nxtway {name}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 1


def _close_open_logs(exc: BaseException | None) -> None:
    """Finish any log the command left open (an interrupt between opening a log and guarding it): never a partial log from a live process."""
    recorder = sys.modules.get("logs.recorder")
    if recorder is not None:
        reason = recorder.INTERRUPTED if isinstance(exc, KeyboardInterrupt) else \
            f"{type(exc).__name__}: {exc}" if exc is not None else "the command ended without closing its log"
        recorder.close_open_logs(reason)


def entry() -> None:
    """The console script and `python -m nxtway.cli`: the command, then its exit status, whatever signal comes while the process ends.

    Once the command has returned its log is finished and its status decided; a
    SIGINT or SIGTERM during the interpreter's own teardown (a live view's server
    stopping, atexit handlers) would otherwise kill the process and hide that status,
    and so would CPython's record of a KeyboardInterrupt that main() caught after it
    left code run from a source string (core.interrupts.forget_handled_interrupt).
    """
    code = main()
    interrupts.ignore_further()
    interrupts.forget_handled_interrupt()  # main() handled any interrupt: it must not turn `python -m`'s exit into a death by SIGINT
    sys.exit(code)


if __name__ == "__main__":
    entry()
