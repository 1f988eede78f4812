"""The HIL bridge: the unchanged firmware against a device, run by the run layer through a LinkHal over any HostLink.

The bridge supplies the HAL (hil/link_hal.py, which also gives the firmware
the stop request after a link loss, an input like any other) and its own
observer: the device's and the link's faults into the log, link statistics
once a second, and the end of the run on the tick that carried the stop.
The run is logged like a SIL run.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from core.records import Fault, Mode, TickRecord
from hil.link import LINK_LOST_S, DeviceInfo, FaultCode, HostLink, LinkError, TimingMode
from hil.link_hal import LinkHal
from logs.live import LiveServer
from logs.recorder import Recorder
from plant.params import RobotParams
from sim.criteria import Observation, RunMetrics
from sim.run import DEFAULT_FIRMWARE, MetricsObserver, ProgressObserver, RunEnded, RunSession
from sim.scenario import Scenario
from sim.world import CommandSchedule

STATS_EVERY_TICKS = 250  # link statistics into the log once a second of run time
REALTIME_LOG_CHUNK_BYTES = 1 << 16  # compressing a 1 MiB chunk took 3 ms inside a tick; 64 KiB stays under 0.3 ms
ON_LINK_LOSS = ("resume", "stop")


@dataclass
class BridgeResult:
    """The outcome of one HIL run, as `nxtway hil` reports it."""

    scenario: str
    mode: str
    device: dict[str, Any]
    ticks: int
    wall_time_s: float
    log: str
    passed: bool
    ended: str  # "completed", "interrupted", "link lost: ...", "stopped after link loss"
    stats: dict[str, Any]
    summary: dict[str, Any] = field(default_factory=dict)
    criteria: list[dict[str, Any]] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        """The --json object."""
        return dataclasses.asdict(self)


def observation_from_firmware(rec: TickRecord, params: RobotParams) -> Observation:
    """What the criteria see in HIL, where there is no truth: the firmware's own estimates."""
    st = rec.state
    s = rec.sensor
    mode = rec.actuator.mode
    return Observation(
        psi_rad=st.psi_q24 / 2**24,
        theta_rad=st.theta_q16 / 2**16,
        phi_rad=params.R / params.W * math.radians(s.enc_r_deg - s.enc_l_deg),
        fallen=mode == Mode.FALLEN,
        held=mode == Mode.CALIBRATING,
    )


class _LinkObserver:
    """HIL's own observer: device and link faults into the log, link statistics once a second, the stop after a link loss."""

    def __init__(self, link: HostLink, hal: LinkHal, recorder: Recorder):
        self._link = link
        self._hal = hal
        self._recorder = recorder
        self._was_stale = False

    def __call__(self, rec: TickRecord, time_ns: int) -> None:
        """Take one tick; raises RunEnded on the tick that ran with the stop request (the HAL's input, seen in the record)."""
        tick = rec.timing.tick
        hal, record_fault = self._hal, self._recorder.record_fault
        for fault in self._link.poll_faults():
            record_fault(dataclasses.replace(fault, tick=tick), time_ns)
        if not hal.fresh and not self._was_stale:
            self._was_stale = True
            record_fault(Fault(tick, "link", int(FaultCode.LINK_STALE), "no fresh sensor frame: last good sample, LINK_STALE set"), time_ns)
        elif hal.fresh and self._was_stale:
            self._was_stale = False
            record_fault(Fault(tick, "link", int(FaultCode.LINK_RESTORED), f"sensor frames back after {hal.last_stale_run} stale ticks"), time_ns)
        if tick % STATS_EVERY_TICKS == STATS_EVERY_TICKS - 1:
            self._recorder.record_link_stats(_numeric({**self._link.stats(), **hal.stats()}), tick, time_ns)
        if rec.command.stop:
            raise RunEnded("stopped after link loss")


def run_bridge(
    link: HostLink,
    scenario: Scenario,
    log_path: str | Path,
    *,
    mode: TimingMode = TimingMode.LOCKSTEP,
    link_name: str = "",
    on_link_loss: str = "resume",
    link_lost_s: float = LINK_LOST_S,
    handshake_timeout_s: float = 5.0,
    lockstep_stale_s: float | None = None,
    progress: Callable[[int, int], None] | None = None,
    cpu_latency_held: bool = False,
    implementation: str = DEFAULT_FIRMWARE,
    live: LiveServer | None = None,
) -> BridgeResult:
    """Handshake, then run the scenario's ticks through the link, logging every tick; always finalizes the log.

    `cpu_latency_held` says whether the caller holds idle CPUs quick to wake
    (hil.cpu_latency); it goes into the log and the statistics. With `live`,
    the log's messages also go to that live view (the device paces the run).

    KeyboardInterrupt (Ctrl-C, SIGTERM via the CLI) during the run sends STOP,
    finalizes the log and returns with ended == "interrupted"; a lost link
    returns with ended == "link lost: ...".
    """
    if on_link_loss not in ON_LINK_LOSS:
        raise ValueError(f"on_link_loss must be one of {ON_LINK_LOSS}")
    params = scenario.robot
    hal = LinkHal(link, mode, CommandSchedule(scenario), link_lost_s, lockstep_stale_s, stop_on_restore=on_link_loss == "stop")
    metrics = RunMetrics(params.R)
    total = scenario.ticks
    hil = {"link": link_name, "timing_mode": mode.name.lower(), "on_link_loss": on_link_loss, "link_lost_s": link_lost_s,
           "lockstep_stale_s": hal.lockstep_stale_s, "cpu_latency_held": cpu_latency_held}
    ended = "completed"
    chunk = REALTIME_LOG_CHUNK_BYTES if mode == TimingMode.REALTIME else None
    # the log is open before the handshake: a bad path fails before the device's one session is used up
    with RunSession.for_scenario("hil", scenario, log_path, params.to_dict(), implementation, {"nxtway.hil": hil}, chunk_size=chunk,
                                live=live) as run:
        recorder = run.recorder
        info = link.handshake(mode, handshake_timeout_s)
        hal.capabilities = info.capabilities
        hil["device"] = _device_dict(info)
        recorder.add_metadata("nxtway.hil", hil)  # a later record of the same name wins: the link with the device it found
        t0 = time.perf_counter()
        run.observe(MetricsObserver(metrics, lambda rec: observation_from_firmware(rec, params)))
        run.observe(_LinkObserver(link, hal, recorder))
        if progress is not None:
            run.observe(ProgressObserver(progress, total))
        try:
            hal.start(link_lost_s)
            ended = run.run(hal, total) or "completed"
        except KeyboardInterrupt:
            ended = "interrupted"
        except LinkError as exc:
            ended = f"link lost: {exc}"
            recorder.record_fault(Fault(hal.tick, "link", int(FaultCode.LINK_LOST), str(exc)), hal.time_ns())
        wall_s = time.perf_counter() - t0
        _safe_stop(link)
        for fault in link.poll_faults():  # reported while STOP drained the link
            recorder.record_fault(dataclasses.replace(fault, tick=hal.tick), hal.time_ns())
        stats = {**link.stats(), **hal.stats(), "cpu_latency_held": int(cpu_latency_held)}
        recorder.record_link_stats(_numeric(stats), hal.tick, hal.time_ns())
        verdict = run.judge(scenario, metrics.summary(), completed=ended == "completed")
        run.finish(verdict.result(ended=ended), link_stats=stats, firmware_link=run.firmware.link_report())
    return BridgeResult(scenario.name, mode.name.lower(), _device_dict(info), hal.tick, round(wall_s, 3), str(log_path),
                        verdict.passed, ended, stats, verdict.summary, verdict.criteria)


def _safe_stop(link: HostLink) -> None:
    try:
        link.send_stop()
    except LinkError:
        pass


def _numeric(stats: dict[str, Any]) -> dict[str, int | float]:
    return {k: v for k, v in stats.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}


def _device_dict(info: DeviceInfo) -> dict[str, Any]:
    return {"protocol_version": info.protocol_version, "device_id": info.device_id, "capabilities": info.capabilities,
            "timing_mode": info.timing_mode.name.lower()}
