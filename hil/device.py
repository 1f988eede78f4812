"""The device emulator: the SIL runner's scenario-driven plant and NXT sensor models behind a DeviceLink.

Lockstep: one 4 ms plant step per actuator answer, the unanswered sample
re-sent every 20 ms. Real time: the device's own drift-free 4 ms clock, the
answer to sample k driving the period from tick k+1 to k+2; a missing answer keeps the previous PWM for two ticks, then the motors stop
(HOST_SILENT fault) until answers come back. Both: a host silent for 5 s
ends the session with the motors off.

With a log path, the session is logged through the run layer like any run:
the plant's truth (the one thing the host cannot see), every sample sent,
every command applied and the link's statistics, on the device's own tick.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from core.records import ActuatorCommand, Fault, SensorSample, StatusFlag
from core.timebase import TICK_NS
from hil.link import (
    HOST_SILENT_TICKS,
    LOCKSTEP_HOST_SILENT_S,
    LOCKSTEP_RESEND_S,
    PROTOCOL_VERSION,
    SESSION_TIMEOUT_S,
    Capability,
    DeviceInfo,
    DeviceLink,
    FaultCode,
    LinkError,
    StopRequested,
    TimingMode,
    next_seq,
)
from hil.pacer import reduce_timer_slack
from hil.timing_stats import LatencyStats
from logs.recorder import INTERRUPTED, Recorder
from sim.run import RunSession, run_record
from sim.scenario import Scenario
from sim.world import World

DEVICE_ID = "nxtway-emu"
STATS_EVERY_TICKS = 250  # link statistics into the log once a second of plant time
STOPPED_BY_HOST = "stopped: the host sent STOP"
LOG_CHUNK_BYTES = 1 << 16  # small chunks: compressing one must not take a real-time period


@dataclass
class DeviceResult:
    """What the emulator reports at the end of a session."""

    mode: str
    ticks: int
    ended: str
    stats: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The --json object."""
        return dataclasses.asdict(self)


class _Session:
    """One session's plant, counters and motor state; what it sends and applies goes to its log, if any."""

    def __init__(self, world: World, link: DeviceLink, recorder: Recorder | None = None):
        self.world = world
        self.link = link
        self.recorder = recorder
        self.seq = 0
        self.sample: SensorSample | None = None
        self.resends = 0
        self.deadline_misses = 0
        self.host_silent_events = 0
        self.motors_disabled = False
        self.round_trip = LatencyStats()
        self.last_command = ActuatorCommand(0, 0, 0)
        self.missing = 0  # real time: consecutive periods without a valid answer
        self.stalled_periods = 0  # real time: periods the device slept through (its machine stalled), PWM held
        self.last_valid = 0.0  # time.monotonic() of the last valid answer

    def sample_now(self) -> SensorSample:
        """Sample the plant now (MOTORS_DISABLED set while the motors are off) and keep it for re-sending."""
        world, recorder = self.world, self.recorder
        if recorder is not None:
            recorder.record_truth(world.truth(), world.tick, world.tick * TICK_NS)
        s = world.read_sensors()
        if self.motors_disabled:
            s = dataclasses.replace(s, status=s.status | StatusFlag.MOTORS_DISABLED)
        self.sample = s
        if recorder is not None:
            recorder.record_sent_sample(world.tick, self.seq, s, world.tick * TICK_NS)
        return s

    def apply(self, command: ActuatorCommand, answered: bool = True, seq: int | None = None) -> None:
        """Step the plant 4 ms under `command`: the host's answer to sample `seq` (default: the latest), or (not answered) the PWM held."""
        world, recorder = self.world, self.recorder
        if recorder is not None:
            recorder.record_applied_command(world.tick, self.seq if seq is None else seq, answered, command, world.tick * TICK_NS)
        world.apply(command)
        if recorder is not None and world.tick % STATS_EVERY_TICKS == 0:
            recorder.record_link_stats(self.stats(), world.tick, world.tick * TICK_NS)

    def send_fault(self, code: FaultCode, detail: str) -> None:
        """Report a fault to the host, and log it."""
        fault = Fault(self.world.tick, "device", int(code), detail)
        self.link.send_fault(fault)
        if self.recorder is not None:
            self.recorder.record_fault(fault, self.world.tick * TICK_NS)

    def stats(self) -> dict[str, Any]:
        """The link's counters and the session's own."""
        return {**self.link.stats(), "ticks": self.world.tick, "resends": self.resends, "deadline_misses": self.deadline_misses,
                "host_silent_events": self.host_silent_events}


def device_metadata(scenario: Scenario, world: World, info: DeviceInfo, link_name: str) -> dict[str, dict]:
    """The metadata a device emulator's log starts with: the run, the robot, the scenario and the device (its session's mode follows)."""
    return {
        "nxtway.run": run_record("device", scenario.seed, scenario.name, implementation=None),
        "nxtway.robot_params": world.params.to_dict(),
        "nxtway.scenario": scenario.to_metadata(),
        "nxtway.device": {"device_id": info.device_id, "protocol_version": info.protocol_version, "capabilities": info.capabilities,
                          "link": link_name},
    }


def run_device(link: DeviceLink, scenario: Scenario, *, handshake_timeout_s: float = float("inf"),
               modes: tuple[TimingMode, ...] = (TimingMode.LOCKSTEP, TimingMode.REALTIME),
               device_id: str = DEVICE_ID, log_path: str | Path | None = None, link_name: str = "") -> DeviceResult:
    """Serve one session: wait for the host's HELLO, then play the scenario's plant until STOP or host silence; log it to `log_path`."""
    caps = Capability.FAULT_REPORTS | Capability.LOCKSTEP_RESEND
    caps |= Capability.LOCKSTEP if TimingMode.LOCKSTEP in modes else 0
    caps |= Capability.REALTIME if TimingMode.REALTIME in modes else 0
    info = DeviceInfo(PROTOCOL_VERSION, device_id, int(caps), TimingMode.LOCKSTEP)
    world = World(scenario)
    path = None if log_path is None else Path(log_path)
    # the log is open before the handshake: a bad path fails before a host's session is taken, and a wait cut short is logged
    with RunSession("device", None, path, device_metadata(scenario, world, info, link_name), None, chunk_size=LOG_CHUNK_BYTES) as run:
        mode = link.wait_handshake(info, handshake_timeout_s)
        if run.recorder is not None:  # a later record of the same name wins: the device as the session found it
            run.recorder.add_metadata("nxtway.device", {**run.metadata["nxtway.device"], "timing_mode": mode.name.lower()})
        session = _Session(world, link, run.recorder)
        try:
            if mode == TimingMode.LOCKSTEP:
                ended = _lockstep(link, session)
            else:
                ended = _realtime(link, session)
        except StopRequested as exc:
            ended = f"stopped: {exc}"
        except LinkError as exc:
            ended = f"link lost: {exc}"
        except KeyboardInterrupt:
            ended = "interrupted"
            if run.recorder is not None:  # the session's end is logged, and so is why it came early, as any run's
                run.recorder.mark_aborted(INTERRUPTED)
        ended = _motors_off(session, ended)
        stats = session.stats()
        if mode == TimingMode.REALTIME:
            stats["stalled_periods"] = session.stalled_periods
            stats.update(session.round_trip.summary("round_trip"))
        if run.recorder is not None:
            run.recorder.record_link_stats({k: v for k, v in stats.items() if isinstance(v, (int, float))}, world.tick, world.tick * TICK_NS)
        run.finish({"passed": ended.startswith("stopped"), "ended": ended, "stats": stats})
    return DeviceResult(mode.name.lower(), world.tick, ended, stats)


def _motors_off(s: _Session, ended: str) -> str:
    """Whatever ended the session, the motors are off now: say so (in the result and the log's) unless the host's STOP asked for it."""
    s.motors_disabled = True
    return ended if ended in (STOPPED_BY_HOST, "interrupted") else f"{ended}: motors off"


def _lockstep(link: DeviceLink, s: _Session) -> str:
    link.send_sensor(s.seq, s.sample_now())
    last_answer = time.monotonic()
    while True:
        got = link.recv_actuator(LOCKSTEP_RESEND_S)
        now = time.monotonic()
        if got is not None:
            last_answer = now
            s.motors_disabled = False
            s.last_command = got[1]
            s.apply(got[1])
            s.seq = next_seq(s.seq)
            link.send_sensor(s.seq, s.sample_now())
            continue
        silent_s = now - last_answer
        if silent_s > SESSION_TIMEOUT_S:
            return f"host silent for {SESSION_TIMEOUT_S:g} s"
        if silent_s > LOCKSTEP_HOST_SILENT_S and not s.motors_disabled:
            s.motors_disabled = True
            s.host_silent_events += 1
            s.send_fault(FaultCode.HOST_SILENT, f"no answer for {LOCKSTEP_HOST_SILENT_S * 1000:g} ms: motors off")
        link.send_sensor(s.seq, s.sample)  # the same frame again, byte for byte
        s.resends += 1


def _realtime(link: DeviceLink, s: _Session) -> str:
    """Own 4 ms clock: the answer to sample k, if it came before tick k+1, drives the motors from tick k+1 to k+2.

    Each tick samples first (the state the previous period left), then steps
    the plant one period under the PWM latched at that tick: the answer to the
    previous sample if it came in time, else the PWM held (or 0 once the motors
    are off). So sample k+1 never shows the answer to k; sample k+2 does. An
    answer that comes after tick k+1 is late and dropped (the device already
    sent sample k+1 and takes only its answer).

    The device does not spin: its wake-ups may be some 100 us late, which only
    gives the host more time; the host's own pacer is what holds 4 ms precisely.
    Woken a whole period late or more (its machine stalled), it steps the plant
    through the periods it slept through with the PWM held (stalled_periods,
    not the host's misses) and sends one sample, of now, not a burst of old ones.
    """
    reduce_timer_slack()
    period_ns = TICK_NS
    t_send = t0 = time.perf_counter_ns()
    link.send_sensor(s.seq, s.sample_now())
    s.last_valid = time.monotonic()
    s.apply(_held_command(s), answered=False)  # the first period: no answer can have come yet
    k = 0
    while True:
        k += 1
        deadline = t0 + k * period_ns
        got = None
        while got is None:  # the answer to the sample just sent, until the next tick is due
            remaining_ns = deadline - time.perf_counter_ns()
            got = link.recv_actuator(max(remaining_ns, 0) / 1e9)  # once more past the deadline: it may have come in time
            if remaining_ns <= 0:
                break
        if got is not None:
            s.round_trip.add_ns(time.perf_counter_ns() - t_send)
            s.missing = 0
            s.last_valid = time.monotonic()
            remaining_ns = deadline - time.perf_counter_ns()
            if remaining_ns > 0:
                time.sleep(remaining_ns / 1e9)
        elif (ended := _missed_period(link, s)) is not None:
            return ended
        while time.perf_counter_ns() >= deadline + period_ns:  # the device itself stalled: not the host's miss
            _latch(s, got)  # the period from the tick it slept through runs the answer that came in time, then held
            s.apply(_held_command(s), answered=got is not None, seq=None if got is None else got[0])
            got = None
            k += 1
            deadline += period_ns
            s.stalled_periods += 1
        s.seq = next_seq(s.seq)
        t_send = time.perf_counter_ns()
        link.send_sensor(s.seq, s.sample_now())
        _latch(s, got)
        s.apply(_held_command(s), answered=got is not None, seq=None if got is None else got[0])


def _latch(s: _Session, got: tuple[int, ActuatorCommand] | None) -> None:
    """Tick k+1: the answer to sample k, if it came, becomes the PWM (and re-enables motors the host's silence stopped)."""
    if got is not None:
        s.motors_disabled = False
        s.last_command = got[1]


def _missed_period(link: DeviceLink, s: _Session) -> str | None:
    """A period with no valid answer: the PWM is held, motors off after HOST_SILENT_TICKS; why the session ends, or None."""
    s.missing += 1
    s.deadline_misses += 1
    if s.missing >= HOST_SILENT_TICKS and not s.motors_disabled:
        s.motors_disabled = True
        s.host_silent_events += 1
        s.send_fault(FaultCode.HOST_SILENT, f"no answer for {HOST_SILENT_TICKS} ticks: motors off")
    if time.monotonic() - s.last_valid > SESSION_TIMEOUT_S:
        return f"host silent for {SESSION_TIMEOUT_S:g} s"
    return None


def _held_command(s: _Session) -> ActuatorCommand:
    """What drives the motors in a period without a new answer: the last PWM, or 0 once the motors are off."""
    return s.last_command if not s.motors_disabled else ActuatorCommand(0, 0, s.last_command.mode)
