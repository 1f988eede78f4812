"""Signals and the exit status of `python -m nxtway.cli`: an interrupt the command handled always exits 130, never a death by SIGINT.

CPython 3.11 remembers a KeyboardInterrupt that left code it ran from a source
string (collections.namedtuple's eval, dataclasses' exec) even when a caller
caught it, and `python -m` (Py_RunMain) then ends the process by SIGINT after
the command returned 130. bench/live_stress met it 3 times in 400 signalled
`nxtway sil --live --speed max` runs: the signal landed while numpy imported
numpy.random (lazily, as the run built its sensors), inside a namedtuple's
eval. These tests put a signal at exactly such a point.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parent.parent


def run_module(tmp_path: Path, source: str, *args: str) -> subprocess.CompletedProcess:
    """`python -m` a helper module (which ends in nxtway.cli.entry(), as `python -m nxtway.cli` does) with the command's arguments."""
    (tmp_path / "nx_helper.py").write_text(textwrap.dedent(source))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), str(ROOT)])}
    return subprocess.run([sys.executable, "-m", "nx_helper", *args], capture_output=True, text=True, cwd=tmp_path, env=env, timeout=120)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_inside_source_string_code_of_the_runs_lazy_import_exits_130(tmp_path, sig):
    """The signal comes inside the eval of a namedtuple numpy.random makes while numpy imports it during `nxtway sil` (as the run
    builds its sensors, before its log): exit 130, "interrupted", where it was a death by SIGINT (-2)."""
    helper = f"""
        import builtins, functools, os, signal, sys
        _eval = builtins.eval
        fired = []

        def eval(source, globals=None, locals=None):
            caller = sys._getframe(1)
            importing_random = any("numpy/random/" in f.f_code.co_filename for f in _frames(caller))
            if isinstance(source, str) and caller.f_code.co_name == "namedtuple" and importing_random and not fired:
                fired.append(source)
                globals["_nx_kill"] = functools.partial(os.kill, os.getpid(), {int(sig)})
                source = "(_nx_kill(), " + source + ")[1]"  # the signal lands inside the evaluated source
            return _eval(source, globals, locals)

        def _frames(f):
            while f is not None:
                yield f
                f = f.f_back

        builtins.eval = eval
        import nxtway.cli
        try:
            nxtway.cli.entry()
        finally:
            print("fired" if fired else "not fired", file=sys.stderr)
    """
    log = tmp_path / "run.mcap"
    r = run_module(tmp_path, helper, "sil", "--duration", "0.5", "--speed", "max", "--json", "--out", str(log))
    assert "fired" in r.stderr.splitlines()[-1:], r.stderr  # the point was reached (numpy.random not imported before the run)
    assert r.returncode == 130, r.stderr
    assert "nxtway sil: interrupted" in r.stderr and "Traceback" not in r.stderr
    assert list(tmp_path.glob("*.mcap")) == []  # the run was still building its world: no log begun, none left half-written


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_an_interrupt_main_handled_never_becomes_a_death_by_sigint(tmp_path, sig):
    """Whatever raises it, once main() has handled a KeyboardInterrupt that left source-string code, the exit status is 130."""
    helper = f"""
        import functools, os
        import nxtway.cmd_sil

        def run(args):
            eval("_kill()", {{"_kill": functools.partial(os.kill, os.getpid(), {int(sig)})}})
            raise AssertionError("the signal did not interrupt the command")

        nxtway.cmd_sil.run = run
        import nxtway.cli
        nxtway.cli.entry()
    """
    r = run_module(tmp_path, helper, "sil", "--out", str(tmp_path / "x.mcap"))
    assert r.returncode == 130, r.stderr
    assert r.stderr.strip().splitlines()[-1] == "nxtway sil: interrupted"


def test_no_source_string_code_runs_outside_a_held_block_during_a_live_run(tmp_path):
    """Every eval/exec of a source string during `nxtway sil --live` (imports: namedtuple, dataclasses) runs held, where a signal
    waits for the end of the block; before, numpy.random's lazy import (and foxglove's, in --live) ran them unheld."""
    helper = """
        import builtins, json, sys
        from core import interrupts
        _eval, _exec = builtins.eval, builtins.exec
        unheld = []

        def _note(source):
            if isinstance(source, str) and interrupts._signal.getsignal(2) is interrupts._on_signal and not interrupts.is_held():
                f = sys._getframe(2)
                unheld.append(f"{f.f_code.co_filename}:{f.f_lineno} {source[:60]!r}")

        def eval(source, *args, **kwargs):
            _note(source)
            return _eval(source, *args, **kwargs)

        def exec(source, *args, **kwargs):
            _note(source)
            return _exec(source, *args, **kwargs)

        builtins.eval, builtins.exec = eval, exec
        import nxtway.cli
        try:
            nxtway.cli.entry()
        finally:
            print("UNHELD " + json.dumps(unheld), file=sys.stderr)
    """
    r = run_module(tmp_path, helper, "sil", "--duration", "0.5", "--speed", "max", "--json", "--out", str(tmp_path / "x.mcap"),
                   "--live", "127.0.0.1:0")
    assert r.returncode in (0, 1), r.stderr
    line = next(x for x in r.stderr.splitlines() if x.startswith("UNHELD "))
    assert json.loads(line[len("UNHELD "):]) == []


HOLD_SCRIPT = r"""
import os, signal, sys
from core import interrupts

case = sys.argv[1]
if case == "ignored":  # a sweep pool worker's SIGINT: ignored, and a hold must leave it so
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with interrupts.held():
        os.kill(os.getpid(), signal.SIGINT)
    print("ok", signal.getsignal(signal.SIGINT) is signal.SIG_IGN, signal.getsignal(signal.SIGTERM) is signal.SIG_DFL)
elif case == "entering":  # a signal while the outermost hold puts its handler on: Python's default handler raises there
    real = interrupts.signal.getsignal
    sent = []

    def getsignal_sending_sigint_first(sig):
        if not sent:
            sent.append(sig)
            os.kill(os.getpid(), signal.SIGINT)  # the default handler still in place: it raises at the next bytecode
        return real(sig)

    interrupts.signal.getsignal = getsignal_sending_sigint_first
    try:
        with interrupts.held():
            print("the block ran")
    except KeyboardInterrupt:
        interrupts.signal.getsignal = real
        print("interrupted", signal.getsignal(signal.SIGINT) is signal.default_int_handler,
              signal.getsignal(signal.SIGTERM) is signal.SIG_DFL, interrupts.is_held())
else:  # a signal while the outermost hold puts the handlers back
    real = signal.signal
    sent = []

    def signal_sending_sigint_first(sig, handler):
        if not sent and handler is not interrupts._on_signal:
            sent.append(sig)
            os.kill(os.getpid(), signal.SIGINT)  # the handler still ours: it runs at the next bytecode
        return real(sig, handler)

    interrupts.signal.signal = signal_sending_sigint_first
    try:
        with interrupts.held():
            pass
    except KeyboardInterrupt:
        interrupts.signal.signal = real
        print("interrupted", signal.getsignal(signal.SIGINT) is signal.default_int_handler,
              signal.getsignal(signal.SIGTERM) is signal.SIG_DFL, interrupts.is_held())
"""


@pytest.mark.parametrize("case, expected", [("ignored", "ok True True"), ("restoring", "interrupted True True False"),
                                            ("entering", "interrupted True True False")])
def test_a_hold_outside_routed_keeps_ignored_signals_ignored_and_restores_handlers_whatever_comes(case, expected):
    """held() in a process that did not route signals (a sweep's pool worker): SIGINT ignored stays ignored; a signal
    arriving while the handlers are put on raises from held() with the count back down (it used to stay up for good); one
    arriving while they are put back raises once the hold has ended; either way the handlers are back in place."""
    proc = subprocess.run([sys.executable, "-c", HOLD_SCRIPT, case], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout.strip() == expected, proc.stdout + proc.stderr


HOLDS_UNDER_FIRE = r"""
import os, random, signal, threading, time
from core import interrupts

rng = random.Random(1)
left_up = interrupted = 0
for i in range(300):
    delay = rng.uniform(0.0, 0.002)
    sender = threading.Thread(target=lambda: (time.sleep(delay), os.kill(os.getpid(), signal.SIGINT)))
    try:
        sender.start()
        end = time.monotonic() + 0.01
        while time.monotonic() < end:
            with interrupts.held():
                pass
        sender.join()  # the signal is in by now: its handler runs at the latest as the join returns
    except KeyboardInterrupt:
        interrupted += 1
        sender.join()
    left_up += interrupts.is_held()
    interrupts._state.depth = 0
print(interrupted, left_up)
"""


def test_holds_entered_and_left_under_a_stream_of_signals_never_stay_up():
    """300 SIGINTs from another thread while the main thread enters and leaves holds (not routed, Python's default handler):
    every one interrupts, and after each the hold count is back to zero (before the fix about 4 in 10 left it up)."""
    proc = subprocess.run([sys.executable, "-c", HOLDS_UNDER_FIRE], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    interrupted, left_up = map(int, proc.stdout.split())
    assert left_up == 0 and interrupted == 300


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_a_signal_while_the_command_line_loads_is_exit_130_not_a_traceback(sig):
    """Issue 32, probe m4: from nxtway.cli's first line until main() routes signals, a Ctrl-C or SIGTERM ends the command
    at once with 130 (nothing is open yet). Imported by anything but the command, the module leaves the handlers alone."""
    code = ("import os, signal, sys\nsys.argv[0] = 'nxtway'\nimport nxtway.cli\n"
            f"os.kill(os.getpid(), signal.{sig})\nsignal.pause()\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 130 and r.stderr == "nxtway: interrupted\n", (r.returncode, r.stderr)
    r = subprocess.run([sys.executable, "-c", "import signal, nxtway.cli; print(signal.getsignal(signal.SIGTERM) is signal.SIG_DFL)"],
                       capture_output=True, text=True, timeout=60, env=env)
    assert r.stdout.strip() == "True", r.stdout + r.stderr
