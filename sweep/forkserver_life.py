"""Imported by the process pool's fork server as it starts (its first preload module): the fork server ends with the
sweep's main process, even one killed with SIGKILL (Linux: PR_SET_PDEATHSIG), and its workers end with it
(sweep.engines._worker_start), so no process of a sweep outlives it. Acts only in the fork server whose parent is the
sweep that named itself in NXTWAY_SWEEP_MAIN_PID before starting it; anywhere else, importing it does nothing."""

from __future__ import annotations

import os
import signal

_PR_SET_PDEATHSIG = 1


def die_with_the_sweep() -> bool:
    """Ask the kernel to SIGKILL this process when its parent ends; True if it applies here and took effect."""
    main_pid = os.environ.get("NXTWAY_SWEEP_MAIN_PID")
    if main_pid is None or str(os.getppid()) != main_pid:
        return False
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: the main process ends the pool it knows, as before
        return False
    if str(os.getppid()) != main_pid:  # the sweep was gone before the call took effect
        os._exit(1)
    return True


die_with_the_sweep()
