"""What a device emulator's log (`nxtway device --out`) says about the end of its session, for tests.

A test that freezes or kills the host wants the device's reaction to that
event alone: on a loaded machine a real-time host may also miss 3 ticks in a
row while it still runs (a real HOST_SILENT, answered again afterwards), and
the session totals count those too. The log tells them apart: every applied
command says whether it was the host's answer, and every fault has its tick.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from hil.link import FaultCode
from logs.reader import LogReader
from logs.schemas import DEVICE_ACTUATOR_TOPIC, FAULT_TOPIC


@dataclass(frozen=True)
class SessionEnd:
    """The device's last answered tick and what it did after it."""

    last_answer_tick: int  # plant tick of the last command that was the host's answer (-1: none)
    last_tick: int  # plant tick of the last command applied
    host_silent_after: list[int]  # ticks of the HOST_SILENT faults after the last answer
    host_silent_total: int  # HOST_SILENT faults in the whole session
    nonzero_after: int  # commands with a PWM other than 0 applied after the HOST_SILENT that followed the last answer


def session_end(path: str | Path) -> SessionEnd:
    """Read a finished device log: where the host's answers stopped and what the device did from there."""
    with LogReader(path) as r:
        applied = [m.data for m in r.messages([DEVICE_ACTUATOR_TOPIC])]
        faults = [m.data for m in r.messages([FAULT_TOPIC])]
    answered = [a["tick"] for a in applied if a["answered"]]
    last_answer = answered[-1] if answered else -1
    silent = [f["tick"] for f in faults if f["code"] == FaultCode.HOST_SILENT]
    after = [t for t in silent if t > last_answer]
    off_from = after[0] if after else None
    nonzero = 0 if off_from is None else sum(1 for a in applied if a["tick"] >= off_from and (a["pwm_l"] or a["pwm_r"]))
    return SessionEnd(last_answer, applied[-1]["tick"] if applied else -1, after, len(silent), nonzero)
