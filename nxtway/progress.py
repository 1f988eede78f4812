"""Progress of a long run on a terminal (tqdm); silent when stderr is not a terminal."""

from __future__ import annotations

import sys


class Progress:
    """A progress bar over a run's ticks, shown only when stderr is a terminal (tqdm is imported only then: it costs about
    40 ms of a command's start)."""

    def __init__(self, label: str, total_ticks: int):
        self._bar = None
        if sys.stderr.isatty():
            from tqdm import tqdm

            self._bar = tqdm(total=total_ticks, desc=label, unit="tick", unit_scale=True, leave=False, mininterval=0.2)
        self._done = 0

    def update(self, tick: int, total: int | None = None) -> None:  # noqa: ARG002 - total is fixed at construction
        """Report that `tick` ticks are done."""
        if self._bar is not None:
            self._bar.update(tick - self._done)
        self._done = tick

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        if self._bar is not None:
            self._bar.close()
