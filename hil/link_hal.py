"""LinkHal: the firmware's HAL when its sensors and motors are at the far end of a HostLink (HIL).

read_sensors waits for this tick's sensor frame; when none comes in time it
returns the last good sample with StatusFlag.LINK_STALE set, and the
firmware goes to its safe output by itself. Lockstep: one tick per sample,
as fast as the device answers. Real time: a drift-free 4 ms pacer locked to
the device's sample stream (hil/pacer.py, hil/sample_clock.py).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

from core.records import ActuatorCommand, DriveCommand, SensorSample, StatusFlag
from core.timebase import TICK_NS, TICK_US
from hil.link import (
    LINK_LOST_S,
    LOCKSTEP_STALE_S,
    REALTIME_FOLLOW_NS,
    REALTIME_LEAD_US,
    REALTIME_STALE_US,
    Capability,
    HostLink,
    LinkError,
    TimingMode,
)
from hil.pacer import Pacer
from hil.sample_clock import SampleClock
from hil.timing_stats import LatencyStats
from sim.world import CommandSchedule

PHASE_TARGET_NS = 100_000  # real time: a sample is expected this long after it is due (the device's send and the link)
PHASE_GAIN_DIV = 64
DRAIN_BUDGET_NS = REALTIME_STALE_US * 1000  # real time: the longest a tick reads queued samples before it runs


class LinkHal:
    """A firmware HAL whose sensors and motors are at the far end of a HostLink."""

    def __init__(self, link: HostLink, mode: TimingMode, schedule: CommandSchedule, link_lost_s: float = LINK_LOST_S,
                 lockstep_stale_s: float | None = None, stop_on_restore: bool = False):
        self.link = link
        self.stop_on_restore = stop_on_restore  # --on-link-loss stop: ask the firmware to stop on the tick after samples come back
        self.lockstep_stale_s = LOCKSTEP_STALE_S if lockstep_stale_s is None else lockstep_stale_s
        self.mode = mode
        self.capabilities: int | None = None  # the device's, once the handshake told them (run_bridge sets them)
        self.schedule = schedule
        self.link_lost_s = link_lost_s
        self.tick = 0
        self.fresh = False
        self.seq: int | None = None
        self.last_sample: SensorSample | None = None
        self.stale_ticks = 0
        self.stale_run = 0  # consecutive stale ticks so far
        self.last_stale_run = 0  # length of the stale run that the latest fresh sample ended
        self.skipped = 0  # fresh samples passed over because a newer one was already there
        self.late_samples = 0  # real time: samples that came after their tick gave up on them, passed over
        self.backlogged_ticks = 0  # real time: ticks whose reading of the queue ran out of DRAIN_BUDGET_NS (the host fell behind)
        self.sample_clock: SampleClock | None = None
        self.deadline_misses = 0
        self.round_trip = LatencyStats()
        self.host_latency = LatencyStats()
        self.pacer = Pacer(TICK_NS) if mode == TimingMode.REALTIME else None
        self._pending: tuple[int, SensorSample] | None = None
        self.stop_requested = False  # DriveCommand.stop of this tick and every later one
        self._stop_next = False
        self._tick_time_ns = 0  # the log time of the tick being run
        self._t0_ns = 0
        self._rx_ns = 0
        self._tx_ns: int | None = None
        self._last_fresh_ns = 0
        self._due_ns = 0

    def start(self, timeout_s: float) -> None:
        """Take the first sample of the session (it also locks the real-time pacer to the device's stream)."""
        got = self.link.recv_sensor(timeout_s)
        if got is not None and self.pacer is not None:
            # samples that queued up since the handshake say nothing of the device's phase: lock to one seen arriving
            # (if the queue outlasts a period, the host could not keep up anyway: lock to the newest and let phase
            # tracking move the deadlines)
            self._newest(got, TICK_NS)  # whether it ran out says nothing of a tick
            got = self.link.recv_sensor(timeout_s)
        if got is None:
            raise LinkError(f"the device sent no sensor frame within {timeout_s:g} s of the handshake")
        now = time.perf_counter_ns()
        self._t0_ns = self._rx_ns = self._last_fresh_ns = now
        self._pending = got
        if self.pacer is not None:
            self.pacer.start(now + TICK_NS - REALTIME_LEAD_US * 1000)
            self.sample_clock = SampleClock(now, got[1].device_time_us)

    def read_sensors(self) -> SensorSample:
        """This tick's sample; the last good one flagged LINK_STALE if the device did not deliver in time."""
        if self._stop_next:
            self.stop_requested = True
        got = self._pending
        self._pending = None
        if got is None:
            got = self._receive()
        self._tick_time_ns = self.tick * TICK_NS if self.pacer is None else time.perf_counter_ns() - self._t0_ns
        if got is not None:
            self.seq, sample = got
            self.fresh = True
            if self.stale_run and self.stop_on_restore:
                self._stop_next = True
            self.last_stale_run, self.stale_run = self.stale_run, 0
            self.last_sample = sample
            self._last_fresh_ns = self._rx_ns
            return sample
        self.fresh = False
        self.stale_ticks += 1
        self.stale_run += 1
        if (time.perf_counter_ns() - self._last_fresh_ns) / 1e9 > self.link_lost_s:
            raise LinkError(f"no valid sensor frame for {self.link_lost_s:g} s: the device stopped answering" + self._why_stalled())
        last = self.last_sample
        return dataclasses.replace(last, status=last.status | StatusFlag.LINK_STALE)

    def _why_stalled(self) -> str:
        """Lockstep with a device that does not re-send: what a lost SENSOR frame does to the session, for the link-lost error."""
        caps = self.capabilities
        if self.pacer is not None or caps is None or caps & Capability.LOCKSTEP_RESEND:
            return ""
        return (f"; it does not re-send in lockstep (capabilities 0x{caps:04x}, bit 3 clear), so a lost SENSOR frame "
                "stalls the session for good (the host re-sent its answer, which recovers only a lost ACTUATOR)")

    def _receive(self) -> tuple[int, SensorSample] | None:
        link = self.link
        if self.pacer is None:
            got = link.recv_sensor(self.lockstep_stale_s)
            self._rx_ns = now = time.perf_counter_ns()
            if got is not None and self._tx_ns is not None:
                self.round_trip.add_ns(now - self._tx_ns)
            return got
        deadline_ns = self.pacer.wait()
        self._due_ns = due_ns = deadline_ns + REALTIME_LEAD_US * 1000
        clock = self.sample_clock
        got, behind = self._newest(link.recv_sensor(0.0), DRAIN_BUDGET_NS)
        if got is not None:
            clock.bound(time.perf_counter_ns(), got[1].device_time_us)
            if clock.is_late(due_ns, got[1].device_time_us):
                self.late_samples += 1  # queued since an earlier tick gave up on it: answering it now would be a period late
                got = None
        seen_arriving = got is None
        if seen_arriving:
            wait_s = (due_ns + REALTIME_STALE_US * 1000 - time.perf_counter_ns()) / 1e9
            # blocking: busy-polling starved the pty's kernel worker
            got, behind_again = self._newest(link.recv_sensor(max(wait_s, 0.0)), DRAIN_BUDGET_NS)
            behind = behind or behind_again
        if behind:
            self.backlogged_ticks += 1  # once a tick, however many of its drains ran out
        self._rx_ns = now = time.perf_counter_ns()
        if got is not None:
            if seen_arriving:
                clock.observe(now, got[1].device_time_us)
            self._track_phase(now - due_ns)
        return got

    def _newest(self, got: tuple[int, SensorSample] | None,
                budget_ns: int) -> tuple[tuple[int, SensorSample] | None, bool]:
        """`got` or, if more samples are already queued behind it, the newest of them read within `budget_ns` (the
        others are skipped), and whether the budget ran out. Bounded, so that a host reading slower than the device
        sends still runs every tick: what is still queued when the budget is spent waits for the next tick."""
        until_ns = time.perf_counter_ns() + budget_ns
        while got is not None and (newer := self.link.recv_sensor(0.0)) is not None:
            self.skipped += 1
            got = newer
            if time.perf_counter_ns() >= until_ns:
                return got, True
        return got, False

    def _track_phase(self, arrival_ns: int) -> None:
        """Follow the device's clock: nudge the pacer so samples keep arriving about PHASE_TARGET after they are due.

        Without this, a device clock 50 ppm off would walk out of the wait window
        within a minute; the nudge (at most 2 us a tick, i.e. 500 ppm) keeps the
        deadlines absolute and merely moves their phase.
        """
        error = max(arrival_ns, -REALTIME_LEAD_US * 1000) - PHASE_TARGET_NS
        self.pacer.shift(max(-REALTIME_FOLLOW_NS, min(REALTIME_FOLLOW_NS, error // PHASE_GAIN_DIV)))

    def read_command(self) -> DriveCommand:
        """The scenario's drive command for this tick, with the runner's stop request."""
        command = self.schedule.at(self.tick)
        return dataclasses.replace(command, stop=1) if self.stop_requested else command

    def write_actuators(self, command: ActuatorCommand) -> None:
        """Answer this tick's sample; a stale tick sends nothing (answers are only ever for fresh samples)."""
        if self.fresh:
            self.link.send_actuator(self.seq, command)
            now = self._tx_ns = time.perf_counter_ns()
            self.host_latency.add_ns(now - self._rx_ns)
            if self.pacer is not None and now > self._due_ns + TICK_NS - REALTIME_LEAD_US * 1000:
                self.deadline_misses += 1
        self.tick += 1

    def now_us(self) -> int:
        """Lockstep: tick * 4000 (the device's simulated time); real time: microseconds since the first sample."""
        if self.pacer is None:
            return self.tick * TICK_US
        return (time.perf_counter_ns() - self._t0_ns) // 1000

    def tick_time_ns(self) -> int:
        """The log time of the tick being run (set when its sample was read)."""
        return self._tick_time_ns

    def time_ns(self) -> int:
        """The log time of the current tick, as now_us in nanoseconds."""
        if self.pacer is None:
            return self.tick * TICK_NS
        return time.perf_counter_ns() - self._t0_ns

    def stats(self) -> dict[str, Any]:
        """The bridge's own figures: stale ticks, skipped samples, deadline misses, timing percentiles."""
        out: dict[str, Any] = {"ticks": self.tick, "stale_ticks": self.stale_ticks, "skipped_samples": self.skipped}
        if self.pacer is not None:
            out["late_samples"] = self.late_samples
            out["backlogged_ticks"] = self.backlogged_ticks
            out["device_time_trusted"] = int(self.sample_clock is None or self.sample_clock.trusted)
            out["skipped_ticks"] = self.pacer.skipped_periods
            out["deadline_misses"] = self.deadline_misses + self.pacer.skipped_periods
            out.update(self.pacer.jitter.summary("period_jitter"))
        else:
            out.update(self.round_trip.summary("round_trip"))
        out.update(self.host_latency.summary("host_latency"))
        return out
