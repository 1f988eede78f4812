"""The command line itself: help, unknown commands, and one-line errors without tracebacks."""

from __future__ import annotations

import subprocess
import sys

import pytest

from nxtway.cli import COMMANDS, main

pytestmark = pytest.mark.e2e


def test_help_lists_every_command(capsys):
    assert main([]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in COMMANDS)


def test_unknown_command_is_named_and_exits_2(capsys):
    assert main(["fly"]) == 2
    err = capsys.readouterr().err
    assert "unknown command 'fly'" in err and "sil" in err


def test_every_command_has_help():
    for name in COMMANDS:
        proc = subprocess.run([sys.executable, "-m", "nxtway.cli", name, "--help"], capture_output=True, text=True)
        assert proc.returncode == 0, (name, proc.stderr)
        assert "usage: nxtway " + name in proc.stdout
