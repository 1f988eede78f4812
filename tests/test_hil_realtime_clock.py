"""Real-time timing rules: telling this tick's sample from a late one, skipping periods a stall ate, no catch-up bursts."""

from __future__ import annotations

import dataclasses
import os
import signal
import time

import pytest

from core.records import ActuatorCommand, SensorSample
from core.timebase import TICK_US
from hil.link import REALTIME_FOLLOW_NS, TimingMode
from hil.link_hal import LinkHal
from hil.pacer import Pacer
from hil.sample_clock import UNTRUSTED_AFTER_SAMPLES, SampleClock, clock_diff_us
from hil.serial_link import open_host_link
from hil_testing.harness import start_device
from sim.scenario import default_scenario
from sim.world import CommandSchedule

pytestmark = pytest.mark.realtime

P_NS = TICK_US * 1000
DELAY_NS = 150_000


def test_the_previous_ticks_sample_is_late_and_this_ticks_is_not():
    clock = SampleClock(10 * P_NS + DELAY_NS, 10 * TICK_US)
    for k in range(11, 50):
        clock.observe(k * P_NS + DELAY_NS + (k % 7) * 20_000, k * TICK_US)  # arrival jitter 0..120 us
    due_ns = 50 * P_NS + 100_000
    assert not clock.is_late(due_ns, 50 * TICK_US)
    assert not clock.is_late(due_ns, 51 * TICK_US)
    assert clock.is_late(due_ns, 49 * TICK_US)
    assert clock.is_late(due_ns, 40 * TICK_US)


def test_a_burst_of_delayed_samples_creeps_the_delay_and_an_early_one_lowers_it_at_once():
    clock = SampleClock(DELAY_NS, 0)
    for k in range(1, 6):  # samples 1..5 arriving together, when sample 6 is due
        clock.observe(6 * P_NS + DELAY_NS, k * TICK_US)
    assert clock.expected_arrival_ns(6 * TICK_US) - (6 * P_NS + DELAY_NS) == 5 * REALTIME_FOLLOW_NS
    assert clock.is_late(6 * P_NS, 5 * TICK_US)
    clock.observe(7 * P_NS + 50_000, 7 * TICK_US)
    assert clock.expected_arrival_ns(8 * TICK_US) == 8 * P_NS + 50_000


def test_a_device_clock_500_ppm_slow_or_fast_is_followed_for_an_hour():
    for device_period_ns in (P_NS + 2_000, P_NS - 2_000):  # each device tick 2 us longer (shorter) than the host's 4 ms
        clock = SampleClock(DELAY_NS, 0)
        for k in range(1, 900_000):
            arrival_ns = k * device_period_ns + DELAY_NS
            due_ns = arrival_ns - 100_000
            device_us = (k * TICK_US) % 2**32
            assert not clock.is_late(due_ns, device_us)
            if k % 1000 == 0:
                assert clock.is_late(due_ns, (device_us - TICK_US) % 2**32)
            clock.observe(arrival_ns, device_us)
        assert clock.trusted


def test_a_queued_sample_can_only_lower_the_delay():
    clock = SampleClock(P_NS + DELAY_NS, TICK_US)
    clock.bound(2 * P_NS + 3 * DELAY_NS, 2 * TICK_US)  # found queued later than expected: says nothing
    assert clock.expected_arrival_ns(3 * TICK_US) == 3 * P_NS + DELAY_NS
    clock.bound(2 * P_NS + 50_000, 2 * TICK_US)
    assert clock.expected_arrival_ns(3 * TICK_US) == 3 * P_NS + 50_000


def test_time_stamps_that_do_not_advance_switch_the_late_check_off_instead_of_dropping_samples():
    clock = SampleClock(DELAY_NS, 0)
    for k in range(1, UNTRUSTED_AFTER_SAMPLES + 1):
        assert clock.trusted
        clock.observe(k * P_NS + DELAY_NS, 0)  # a device that leaves device_time_us at 0
    assert not clock.trusted
    assert not clock.is_late(100 * P_NS, 0)


def test_the_device_clock_difference_wraps_at_32_bits():
    assert clock_diff_us(5, 2**32 - 3) == 8
    assert clock_diff_us(2**32 - 3, 5) == -8
    clock = SampleClock(0, 2**32 - TICK_US)
    assert clock.expected_arrival_ns(TICK_US) == 2 * P_NS


def test_the_pacer_skips_the_periods_a_stall_ate_instead_of_running_them_back_to_back():
    period_ns = 1_000_000_000
    pacer = Pacer(period_ns)
    first = time.perf_counter_ns() - 2 * period_ns - period_ns // 2
    pacer.start(first)
    assert pacer.wait() == first + 2 * period_ns
    assert pacer.skipped_periods == 2
    assert pacer.deadline_ns == first + 3 * period_ns
    assert pacer.jitter.max_us >= 2.5e6


def test_a_stalled_device_sends_one_sample_of_now_not_a_burst_of_old_ones():
    """SIGSTOP holds the emulator for 100 ms (25 periods); after it, the next sample is stamped 25 periods later."""
    device = start_device("--mode", "realtime")
    link = open_host_link(device.port)
    try:
        link.handshake(TimingMode.REALTIME, 5.0)
        samples = []
        stopped = False
        while len(samples) < 120:
            got = link.recv_sensor(1.0)
            assert got is not None, "the device stopped sending"
            seq, sample = got
            samples.append((seq, sample.device_time_us))
            link.send_actuator(seq, ActuatorCommand(0, 0, 1))
            if len(samples) == 40 and not stopped:
                os.kill(device.proc.pid, signal.SIGSTOP)
                time.sleep(0.1)
                os.kill(device.proc.pid, signal.SIGCONT)
                stopped = True
        link.send_stop()
    finally:
        link.close()
    _, result = device.result()
    steps = [(b[0] - a[0], b[1] - a[1]) for a, b in zip(samples, samples[1:])]
    assert all(dseq == 1 for dseq, _ in steps)
    assert all(dt_us % TICK_US == 0 and dt_us >= TICK_US for _, dt_us in steps)
    assert max(dt_us for _, dt_us in steps) >= 25 * TICK_US  # a burst would step 4000 us at a time
    stats = result["stats"]
    assert stats["stalled_periods"] >= 24  # counted as the device's own stall ...
    # ... not blamed on the host: the 25 periods it slept through are not deadline misses (a loaded machine may make the
    # host miss a few of its own), and HOST_SILENT only ever follows 3 real misses, never the stall
    assert stats["deadline_misses"] < stats["stalled_periods"]
    assert stats["host_silent_events"] * 3 <= stats["deadline_misses"]


class _LateSampleLink:
    """A HostLink whose device sends sample LATE after the bridge gave up on it, so it is queued when the next tick wakes.

    A receive that finds nothing queued and may wait stands for the next
    sample's arrival, so samples follow the bridge's own ticks and a stall of
    the machine cannot make the script and the bridge disagree. Each sample is
    stamped on the host's own clock with the moment it was asked for (a device
    that samples on demand, its clock exactly the host's): however late a
    loaded machine wakes the bridge, a sample that arrives is never older than
    its stamp says, and only LATE, stamped at the tick that gave up on it and
    delivered at a later one, is a period old.
    """

    LATE = 12

    def __init__(self) -> None:
        self.k = -1
        self.queued: list = []
        self.answers: list[int] = []
        self._t0_ns = time.perf_counter_ns()

    def _sample(self, k: int, stamp_ns: int) -> tuple[int, SensorSample]:
        return k, SensorSample(((stamp_ns - self._t0_ns) // 1000) % 2**32, 600, 0, 0, 8000, 0)

    def recv_sensor(self, timeout_s: float):
        if self.queued:
            return self.queued.pop(0)
        if timeout_s == 0.0:
            return None
        now_ns = time.perf_counter_ns()
        self.k += 1
        if self.k == self.LATE:
            time.sleep(timeout_s)  # the tick gives up; the sample comes just after and waits in the queue
            self.queued.append(self._sample(self.k, now_ns))
            return None
        return self._sample(self.k, now_ns)

    def send_actuator(self, seq: int, command) -> None:
        self.answers.append(seq)


def test_a_sample_that_came_after_its_tick_gave_up_is_passed_over_not_answered_a_period_late():
    link = _LateSampleLink()
    hal = LinkHal(link, TimingMode.REALTIME, CommandSchedule(default_scenario()))
    hal.start(1.0)
    late = _LateSampleLink.LATE
    for _ in range(200):  # a loaded machine may wake the bridge after a whole window, which postpones the script
        hal.read_sensors()
        hal.write_actuators(ActuatorCommand(0, 0, 1))
        if link.k > late + 3:
            break
    assert late not in link.answers and late + 1 in link.answers
    assert link.answers == sorted(link.answers) and len(link.answers) == len(set(link.answers))
    assert hal.late_samples == 1 and hal.stale_ticks >= 1  # more stale ticks if a loaded machine wakes the bridge after a window
    assert hal.sample_clock.trusted


class _FirehoseLink:
    """A HostLink whose device sends faster than the host reads: every receive finds a newer sample queued.

    Each sample costs READ_US of the host's time to read, as a sample over a
    slow serial line does, and is stamped with the moment it was read, so it
    is never late. GIVE_UP samples read without an answer means the host
    never stopped draining (the test fails instead of hanging).
    """

    READ_US = 50
    GIVE_UP = 20_000

    def __init__(self) -> None:
        self.k = -1
        self.unanswered = 0
        self.answers: list[int] = []
        self._t0_ns = time.perf_counter_ns()

    def recv_sensor(self, timeout_s: float):
        self.k += 1
        self.unanswered += 1
        assert self.unanswered < self.GIVE_UP, "the host drained the queue without running a tick"
        start_ns = time.perf_counter_ns()
        while time.perf_counter_ns() - start_ns < self.READ_US * 1000:
            pass
        return self.k, SensorSample(((start_ns - self._t0_ns) // 1000) % 2**32, 600, 0, 0, 8000, 0)

    def send_actuator(self, seq: int, command) -> None:
        self.answers.append(seq)
        self.unanswered = 0


def _run_ticks(link: _FirehoseLink, ticks: int) -> LinkHal:
    """A real-time LinkHal over `link`, started and run for `ticks` ticks, each answered."""
    hal = LinkHal(link, TimingMode.REALTIME, CommandSchedule(default_scenario()))
    hal.start(1.0)
    for _ in range(ticks):
        hal.read_sensors()
        hal.write_actuators(ActuatorCommand(0, 0, 1))
    return hal


def test_a_host_that_reads_slower_than_the_device_sends_still_runs_every_tick():
    link, ticks = _FirehoseLink(), 30
    hal = _run_ticks(link, ticks)
    assert len(link.answers) == ticks and hal.stale_ticks == 0
    assert link.answers == sorted(link.answers) and len(link.answers) == len(set(link.answers))
    assert hal.backlogged_ticks == ticks - 1 == hal.stats()["backlogged_ticks"]  # the first answers the sample start() took
    assert hal.skipped > ticks


class _SlowStampFirehose(_FirehoseLink):
    """A firehose whose device clock runs at half speed: its samples look late, so a tick drains the queue twice."""

    def recv_sensor(self, timeout_s: float):
        k, sample = super().recv_sensor(timeout_s)
        return k, dataclasses.replace(sample, device_time_us=sample.device_time_us // 2)


def test_a_tick_whose_two_drains_both_run_out_counts_behind_once():
    ticks = 30
    hal = _run_ticks(_SlowStampFirehose(), ticks)
    assert hal.late_samples == UNTRUSTED_AFTER_SAMPLES  # a late sample, then a second drain, until the stamps lose trust
    assert hal.backlogged_ticks == ticks - 1  # counted once a tick: two drains a tick had made it 37 here
