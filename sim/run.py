"""The run layer: one lifecycle for every run, SIL, HIL, replay or the device emulator's.

A RunSession builds the firmware (the implementation chosen by name, in one
place), opens the run's log with its metadata, runs ticks against whatever
HAL the runner supplies and hands each TickRecord to its observers (the
recorder first, then the metrics, a progress bar, the runner's own); at the
end it writes the range report and the result. The runners supply only their
HAL and the observers that are theirs alone.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any, Protocol

from core import interrupts
from core.errors import NxtwayError
from core.records import ControllerState, TickRecord
from core.timebase import TICK_NS, TICK_US
from core.version import software_version
from firmware_py.config import FIRMWARE_VERSION, FirmwareConfig
from firmware_py.firmware import Firmware
from firmware_py.hal import Hal
from logs.recorder import INTERRUPTED, LOG_FORMAT_VERSION, Recorder
from sim.criteria import Observation, RunMetrics, evaluate
from sim.pacing import PaceObserver
from sim.scenario import Scenario

if TYPE_CHECKING:
    from logs.live import LiveServer

PROGRESS_EVERY_TICKS = 250

def _c_firmware(config: FirmwareConfig) -> Firmware:
    """firmware_c's CFirmware (its extension compiled on first use); NxtwayError saying why when it cannot be had."""
    try:
        from firmware_c.build import BuildError
        from firmware_c.firmware import CFirmware
    except ImportError as exc:
        raise NxtwayError(f"the C firmware was not built: {exc} (cffi, a dependency of nxtway, is missing: pip install cffi)") from None
    try:
        return CFirmware(config)  # type: ignore[return-value]  # the interface of Firmware
    except BuildError as exc:
        raise NxtwayError(f"the C firmware was not built: {exc}") from None


# The firmware implementations a run can use, by the name --firmware takes.
FIRMWARES: dict[str, Callable[[FirmwareConfig], Firmware]] = {"py": Firmware, "c": _c_firmware}
DEFAULT_FIRMWARE = "py"


class TickObserver(Protocol):
    """Something that watches each tick of a run (it may end the run by raising RunEnded)."""

    def __call__(self, rec: TickRecord, time_ns: int) -> None:
        """See one tick's record at its log time."""
        ...


class RunEnded(Exception):
    """Raised by an observer to end the run after the tick it just saw; the argument says why."""


class TimedHal(Hal, Protocol):
    """A HAL that also says the log time of the tick it is serving."""

    def tick_time_ns(self) -> int:
        """The log time of the tick just read, in ns."""
        ...


def make_firmware(config: FirmwareConfig, implementation: str = DEFAULT_FIRMWARE) -> Firmware:
    """The firmware implementation named `implementation`, configured by `config`."""
    try:
        factory = FIRMWARES[implementation]
    except KeyError:
        raise ValueError(f"unknown firmware implementation {implementation!r} (known: {', '.join(FIRMWARES)})") from None
    return factory(config)


def add_firmware_argument(parser: argparse.ArgumentParser) -> None:
    """The --firmware option every command that runs the firmware takes (sil, replay, hil)."""
    parser.add_argument("--firmware", choices=tuple(FIRMWARES), default=DEFAULT_FIRMWARE,
                        help=f"firmware implementation to run (default {DEFAULT_FIRMWARE}: firmware_py)")


def run_record(kind: str, seed: int | None, scenario_name: str, implementation: str | None = DEFAULT_FIRMWARE) -> dict[str, Any]:
    """The "nxtway.run" metadata of a log: which software, firmware (None: the run had none) and log format wrote it, and how."""
    return {
        "software_version": software_version(),
        "firmware_version": FIRMWARE_VERSION if implementation is not None else None,
        "firmware_implementation": implementation,
        "log_format_version": LOG_FORMAT_VERSION,
        "kind": kind,
        "command_line": " ".join(sys.argv),
        "seed": seed,
        "scenario_name": scenario_name,
        "tick_period_us": TICK_US,
    }


def scenario_metadata(kind: str, scenario: Scenario, config: FirmwareConfig, robot_params: dict[str, float],
                      implementation: str = DEFAULT_FIRMWARE) -> dict[str, dict]:
    """The metadata records a scenario run's log starts with: enough to reproduce or replay it."""
    return {
        "nxtway.run": run_record(kind, scenario.seed, scenario.name, implementation),
        "nxtway.firmware_config": config.to_dict(),
        "nxtway.q_formats": {f.name: {"q": f.q, "unit": f.unit} for f in ControllerState.FIELDS},
        "nxtway.robot_params": robot_params,
        "nxtway.scenario": scenario.to_metadata(),
    }


@dataclass
class Verdict:
    """A scenario run judged against its criteria."""

    passed: bool
    summary: dict[str, Any]
    criteria: list[dict[str, Any]]
    calibration: dict[str, Any]

    def result(self, **extra: Any) -> dict[str, Any]:
        """The "nxtway.result" metadata of the run."""
        return {"passed": self.passed, **extra, "summary": self.summary, "criteria": self.criteria, "calibration": self.calibration}


def judge(scenario: Scenario, summary: dict[str, Any], calibration: dict[str, Any], completed: bool = True) -> Verdict:
    """The scenario's criteria on a run's summary and its firmware's calibration report; passes only if `completed`."""
    criteria = evaluate(scenario.criteria, summary, bool(calibration.get("converged")))
    return Verdict(completed and all(c["passed"] for c in criteria), summary, criteria, calibration)


class MetricsObserver:
    """Feeds the scenario's run metrics one Observation per tick (the truth in SIL, the firmware's estimates in HIL)."""

    def __init__(self, metrics: RunMetrics, observe: Callable[[TickRecord], Observation]):
        self.metrics = metrics
        self._update = metrics.update
        self._observe = observe

    def __call__(self, rec: TickRecord, time_ns: int) -> None:
        """Take one tick."""
        self._update(rec, self._observe(rec))


class ProgressObserver:
    """Reports ticks done to a progress callback every PROGRESS_EVERY_TICKS ticks."""

    def __init__(self, progress: Callable[[int, int], None], total_ticks: int):
        self._progress = progress
        self._total = total_ticks

    def __call__(self, rec: TickRecord, time_ns: int) -> None:
        """Take one tick."""
        self.at(rec.timing.tick)

    def at(self, tick: int) -> None:
        """Tick `tick` is done."""
        if tick % PROGRESS_EVERY_TICKS == PROGRESS_EVERY_TICKS - 1:
            self._progress(tick + 1, self._total)


@dataclass
class RunSession:
    """One run's firmware, log and observers, from the first tick to the result written at the end.

    Use it as a context manager: an exception or Ctrl-C inside marks the log
    aborted and still finalizes it.
    """

    kind: str
    config: FirmwareConfig | None  # None (and implementation None): a run without firmware, the device emulator's
    log_path: Path | None
    metadata: dict[str, dict]
    implementation: str | None = DEFAULT_FIRMWARE
    chunk_size: int | None = None
    observers: list[TickObserver] = field(default_factory=list)
    live: LiveServer | None = None  # the live view the log's messages also go to
    speed: float | None = None  # pace at this multiple of real time (by the HAL's log time); None: as fast as it runs
    firmware: Any = None  # made from config and implementation when None; given: what judge() and finish() read (run_elsewhere)

    def __post_init__(self) -> None:
        if self.firmware is None and self.config is not None:
            self.firmware = make_firmware(self.config, self.implementation)
        self.interrupted = False
        self.recorder: Recorder | None = None
        if self.log_path is not None or self.live is not None:
            kwargs = {} if self.chunk_size is None else {"chunk_size": self.chunk_size}
            self.recorder = Recorder(self.log_path, self.metadata, live=self.live, **kwargs)
            self.observers.insert(0, self.recorder.record_tick)

    @classmethod
    def for_scenario(cls, kind: str, scenario: Scenario, log_path: str | Path | None, robot_params: dict[str, float],
                     implementation: str = DEFAULT_FIRMWARE, extra_metadata: dict[str, dict] | None = None, **kwargs: Any) -> RunSession:
        """A session for a scenario run: the scenario's firmware configuration and metadata."""
        config = scenario.firmware
        metadata = {**scenario_metadata(kind, scenario, config, robot_params, implementation), **(extra_metadata or {})}
        return cls(kind, config, None if log_path is None else Path(log_path), metadata, implementation, **kwargs)

    def __enter__(self) -> RunSession:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        if self.recorder is not None:
            self.recorder.__exit__(exc_type, exc, tb)

    def observe(self, observer: TickObserver) -> None:
        """Add an observer; observers see each tick in the order they were added, after the recorder."""
        self.observers.append(observer)

    def run(self, hal: TimedHal, ticks: int) -> str | None:
        """Run up to `ticks` ticks against `hal`, each seen by every observer; None if all ran, else why an observer ended it.

        Ctrl-C and SIGTERM take effect between ticks (KeyboardInterrupt after the
        tick's observers), so the log holds every tick whose outputs went out.
        A paced session's last observer waits for each tick's moment.
        """
        tick_fw, time_of, observers, pending = self.firmware.tick, hal.tick_time_ns, self.observers, interrupts.pending
        if self.speed is not None:
            observers = [*observers, PaceObserver(self.speed)]

        def loop() -> None:
            for _ in range(ticks):
                rec = tick_fw(hal)
                time_ns = time_of()
                for observer in observers:
                    observer(rec, time_ns)
                if pending() is not None:
                    raise KeyboardInterrupt

        return self._drive(loop)

    def run_elsewhere(self, loop: Callable[[], None]) -> str | None:
        """Run ticks made elsewhere (a SIL run's closed loop in the vector kernels): loop() runs them all and logs each through
        self.recorder, checking interrupts.pending() between blocks; Ctrl-C, SIGTERM and RunEnded as run() takes them."""
        return self._drive(loop)

    def _drive(self, loop: Callable[[], None]) -> str | None:
        with interrupts.held():
            try:
                loop()
            except RunEnded as ended:
                return str(ended)
            except KeyboardInterrupt:
                self.interrupted = True  # a runner that catches it and finishes the run still gets a log marked aborted
                raise
        return None

    def judge(self, scenario: Scenario, summary: dict[str, Any], completed: bool = True) -> Verdict:
        """The scenario's criteria on the run's summary and the firmware's calibration; passes only if `completed`."""
        if self.firmware is None:
            raise TypeError(f"a {self.kind} run has no firmware to judge")
        return judge(scenario, summary, self.firmware.calibration_report(), completed)

    def finish(self, result: dict[str, Any], **metadata: dict) -> dict[str, dict]:
        """Write the range report (of a run with firmware), any further metadata records and the result; returns the range report."""
        report = self.firmware.range_report() if self.firmware is not None else {}
        if self.recorder is not None:
            if self.interrupted:
                self.recorder.mark_aborted(INTERRUPTED)
            if self.firmware is not None:
                self.recorder.add_metadata("nxtway.range_report", report)
            for name, data in metadata.items():
                self.recorder.add_metadata(f"nxtway.{name}", data)
            self.recorder.add_metadata("nxtway.result", result)
        return report


def saturations_of(range_report: dict[str, dict]) -> dict[str, int]:
    """{variable: saturation count} of the variables that saturated at least once."""
    return {name: r["saturations"] for name, r in range_report.items() if r.get("saturations")}


def sim_time_s(ticks: int) -> float:
    """The run time of `ticks` ticks in seconds."""
    return ticks * TICK_NS / 1e9
