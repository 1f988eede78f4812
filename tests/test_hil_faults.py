"""Faults between the bridge and the device (separate processes, real ptys, lockstep), and what they must cause.

A FaultInjector relays frames between the two ptys: random drops, corruption,
duplicates and delays are detected, counted exactly and repaired by the
lockstep re-send, so the firmware sees exactly what SIL gives it; a blackout
makes ticks stale, the firmware's output safe (PWM 0), and is logged; a
vanished device and SIGTERM end the run cleanly with a complete log.
"""

from __future__ import annotations

import os
import signal
import time

import pytest

from core.records import Mode, StatusFlag
from hil.serial_protocol import FaultCode
from hil_testing.fault_injector import FaultPlan
from hil_testing.harness import bridge_result, relay, start_bridge, start_device
from logs.log_file import partial_path
from logs.reader import LogReader
from logs.schemas import FAULT_TOPIC, INPUT_TOPIC, MODE_TOPIC, OUTPUT_TOPIC
from sim.replay import replay_log
from sim.scenario import default_scenario
from sim.sil import run_scenario

pytestmark = pytest.mark.e2e

REJECTIONS = ("crc_errors", "malformed", "truncated", "oversized", "unknown_type")


def _run_with_faults(tmp_path, plan: FaultPlan, *bridge_args: str):
    out = tmp_path / "hil.mcap"
    device = start_device()
    injector, port, fds = relay(device.port, plan)
    try:
        rc, result, err = bridge_result(start_bridge(port, "--out", str(out), *bridge_args))
        drc, dres = device.result()
    finally:
        injector.stop()
        for fd in fds:
            os.close(fd)
    return rc, result, err, dres, injector, out


def _firmware_messages(path):
    with LogReader(path) as reader:
        return [(t, lt, p) for t, lt, _s, p in reader.raw_messages([INPUT_TOPIC, OUTPUT_TOPIC])]


@pytest.fixture(scope="module")
def random_faults(tmp_path_factory):
    plan = FaultPlan(drop=0.01, corrupt=0.01, duplicate=0.01, delay=0.01, delay_s=0.03, seed=7)
    # a stale tick here would need a re-send delayed 100 ms by machine load; 2 s keeps this test about the re-send
    return _run_with_faults(tmp_path_factory.mktemp("random"), plan, "--stale-timeout", "2")


def test_random_faults_are_counted_exactly(random_faults):
    rc, r, err, d, injector, _ = random_faults
    counts = injector.counts
    assert rc == 0 and r["passed"], err
    host, dev = r["stats"], d["stats"]
    assert counts["to_host"]["corrupted"] > 0 and counts["to_device"]["corrupted"] > 0
    assert sum(host[k] for k in REJECTIONS) == counts["to_host"]["corrupted"], (host, counts)
    assert sum(dev[k] for k in REJECTIONS) == counts["to_device"]["corrupted"], (dev, counts)
    assert host["retransmits"] > 0 and d["stats"]["resends"] > 0  # lost answers repaired by the re-send
    assert host["duplicate"] >= counts["to_host"]["duplicated"]
    assert host["lost"] == 0 and host["stale_ticks"] == 0  # lockstep loses nothing


def test_random_faults_leave_the_firmware_run_identical_to_sil(random_faults, tmp_path):
    sil = tmp_path / "sil.mcap"
    run_scenario(default_scenario(), sil)
    assert _firmware_messages(random_faults[5]) == _firmware_messages(sil)


@pytest.fixture(scope="module")
def blackout(tmp_path_factory):
    plan = FaultPlan(blackout_after_frames=1500, blackout_s=0.8, seed=1)
    return _run_with_faults(tmp_path_factory.mktemp("blackout"), plan, "--duration", "10")


def _episodes(ticks: list[int]) -> list[list[int]]:
    """Runs of consecutive tick numbers."""
    runs: list[list[int]] = []
    for t in ticks:
        if runs and t == runs[-1][-1] + 1:
            runs[-1].append(t)
        else:
            runs.append([t])
    return runs


def _blackout_episode(stale_ticks: list[int], injector) -> list[int]:
    """The stale ticks the blackout made: from the tick that waited for the first sample the blackout dropped.

    In lockstep tick k takes sample k, each stale tick before it (a stall of the shared machine longer than the stale
    time-out, not a fault of the test) putting the ticks one ahead of the samples.
    """
    last = injector.last_sample_before_blackout
    assert last is not None and injector.counts["to_host"]["blackout_dropped"] > 0
    for run in _episodes(stale_ticks):
        if run[0] - sum(1 for t in stale_ticks if t < run[0]) == last + 1:
            return run
    raise AssertionError(f"no stale episode starts at the sample after {last}: stale ticks {stale_ticks}")


def test_blackout_makes_ticks_stale_with_safe_output(blackout):
    rc, r, err, d, injector, log = blackout
    assert r["ended"] == "completed", err
    stale = []
    with LogReader(log) as reader:
        for t in reader.ticks():
            if t.sensor.status & StatusFlag.LINK_STALE:
                stale.append(t)
    assert len(stale) == r["stats"]["stale_ticks"]
    assert all(t.actuator.pwm_l == 0 and t.actuator.pwm_r == 0 for t in stale)
    assert len(_blackout_episode([t.tick for t in stale], injector)) >= 5  # 0.8 s at one stale tick per 100 ms


def test_blackout_is_in_the_log_and_the_device_stopped_its_motors(blackout):
    rc, r, err, d, _, log = blackout
    with LogReader(log) as reader:
        faults = [m.data for m in reader.messages([FAULT_TOPIC])]
        modes = [m.data for m in reader.messages([MODE_TOPIC])]
    codes = [(f["source"], f["code"]) for f in faults]
    assert ("link", FaultCode.LINK_STALE) in codes and ("link", FaultCode.LINK_RESTORED) in codes
    assert codes.index(("link", FaultCode.LINK_STALE)) < codes.index(("link", FaultCode.LINK_RESTORED))
    assert any("link stale" in m["reason"] for m in modes) and any("link fresh again" in m["reason"] for m in modes)
    assert d["stats"]["host_silent_events"] == 1  # 0.8 s > 0.5 s: the device stopped its motors once


def test_on_link_loss_stop_ends_the_run_when_frames_come_back(tmp_path):
    # a 0.25 s stale time-out: the run stops at its first stale episode, which must be the blackout's, not a stall's
    plan = FaultPlan(blackout_after_frames=1000, blackout_s=0.6, seed=1)
    rc, r, err, d, injector, log = _run_with_faults(tmp_path, plan, "--on-link-loss", "stop", "--stale-timeout", "0.25")
    assert rc == 1 and r["ended"] == "stopped after link loss" and not r["passed"]
    with LogReader(log) as reader:
        ticks = list(reader.ticks())
    stale = [t.tick for t in ticks if t.sensor.status & StatusFlag.LINK_STALE]
    assert stale == _blackout_episode(stale, injector) and len(stale) >= 1
    assert r["ticks"] == len(ticks) == stale[-1] + 3  # a fresh tick when the link came back, then the stop's
    last = ticks[-1]
    assert last.actuator.mode == Mode.STOPPED and last.actuator.pwm_l == last.actuator.pwm_r == 0
    # the stop request is a logged input of the last tick only (the tick after the link came back), and the firmware's own doing
    assert [t.tick for t in ticks if t.command.stop] == [last.tick]
    assert [(e.tick, e.to_mode, e.reason) for e in last.events] == [(last.tick, Mode.STOPPED, "stop requested")]
    assert replay_log(log).identical
    assert d["ended"] == "stopped: the host sent STOP"


def _wait_for_ticks(path, proc, timeout_s: float = 30.0) -> None:
    """Until the bridge has logged a first chunk (so it is mid-run), or it exited."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and proc.poll() is None:
        partial = partial_path(path)  # the log being written; it takes its own name when finished
        if partial.exists() and partial.stat().st_size > 200_000:
            return
        time.sleep(0.05)


def test_device_vanishing_ends_the_run_with_a_clear_message_and_a_complete_log(tmp_path):
    out = tmp_path / "hil.mcap"
    device = start_device()
    # a 1 s stale wait: a 100 ms stall of the device would otherwise log a stale episode before the loss (seen in CI
    # under load), and this test is about the loss
    bridge = start_bridge(device.port, "--out", str(out), "--duration", "600", "--stale-timeout", "1")
    _wait_for_ticks(out, bridge)
    device.proc.kill()
    device.proc.communicate()
    rc, r, err = bridge_result(bridge)
    assert rc == 3
    assert "link lost" in err and "closed the port or vanished" in err and "Traceback" not in err
    assert r["ended"].startswith("link lost") and 0 < r["ticks"] < 150_000
    with LogReader(out) as reader:
        ticks = sum(1 for _ in reader.ticks())
        meta = reader.metadata()
        assert reader.problems == []
        faults = [m.data for m in reader.messages([FAULT_TOPIC])]
    assert meta["nxtway.result"]["ended"] == r["ended"]
    assert ticks == r["ticks"]
    assert [f["code"] for f in faults] == [FaultCode.LINK_LOST]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_sigterm_or_ctrl_c_stops_the_device_and_finalizes_the_log(tmp_path, sig):
    out = tmp_path / "hil.mcap"
    device = start_device()
    bridge = start_bridge(device.port, "--out", str(out), "--duration", "600")
    _wait_for_ticks(out, bridge)
    bridge.send_signal(sig)
    rc, r, err = bridge_result(bridge)
    drc, d = device.result()
    assert rc == 130 and r["ended"] == "interrupted" and "interrupted" in err
    assert drc == 0 and d["ended"] == "stopped: the host sent STOP"
    with LogReader(out) as reader:
        ticks = sum(1 for _ in reader.ticks())
        meta = reader.metadata()
        assert reader.problems == []
    assert ticks == r["ticks"] > 0 and meta["nxtway.result"]["ended"] == "interrupted"


def test_realtime_blackout_stops_the_device_motors_and_makes_the_firmware_safe(tmp_path):
    plan = FaultPlan(blackout_after_frames=500, blackout_s=0.3, seed=1)
    rc, r, err, d, injector, log = _run_with_faults(tmp_path, plan, "--mode", "realtime", "--duration", "3")
    assert r["ended"] == "completed", err
    assert injector.counts["to_host"]["blackout_dropped"] > 0  # the host answers only fresh samples, so it fell silent too
    dev = d["stats"]
    assert d["mode"] == "realtime" and dev["host_silent_events"] >= 1  # 300 ms > 3 ticks without an answer
    assert dev["deadline_misses"] >= 3
    with LogReader(log) as reader:
        stale = [t for t in reader.ticks() if t.sensor.status & StatusFlag.LINK_STALE]
        faults = [m.data for m in reader.messages([FAULT_TOPIC])]
    assert len(stale) == r["stats"]["stale_ticks"] >= 1
    assert all(t.actuator.pwm_l == 0 and t.actuator.pwm_r == 0 for t in stale)
    codes = {(f["source"], f["code"]) for f in faults}
    assert ("link", FaultCode.LINK_STALE) in codes and ("link", FaultCode.LINK_RESTORED) in codes


def test_a_log_with_stale_ticks_replays_bit_identical(blackout):
    import subprocess

    from hil_testing.harness import NXTWAY

    log = blackout[5]
    proc = subprocess.run([*NXTWAY, "replay", str(log), "--json"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and '"identical":true' in proc.stdout, proc.stderr + proc.stdout
