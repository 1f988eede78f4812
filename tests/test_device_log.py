"""The device emulator's log (`nxtway device --out`): the plant's truth, the samples sent and the commands applied of a HIL session,
read by `nxtway info`, overlaid on the bridge's log by `nxtway plot --truth`, refused by replay with a clear message."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import time

import orjson
import pytest

from core.records import ActuatorCommand, SensorSample, StatusFlag
from hil_testing.harness import NXTWAY, bridge_result, start_bridge, start_device
from logs.plot import collect, device_truth
from logs.reader import LogReader
from logs.schemas import DEVICE_ACTUATOR_TOPIC, DEVICE_SENSOR_TOPIC, TRUTH_TOPIC

pytestmark = pytest.mark.e2e

DURATION_S = 3


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    folder = tmp_path_factory.mktemp("device_log")
    bridge_log, device_log = folder / "bridge.mcap", folder / "device.mcap"
    device = start_device("--out", str(device_log))
    # --stale-timeout 1: only a machine stall of 100 ms could otherwise make a tick stale, and this test is not about that
    rc, result, err = bridge_result(start_bridge(device.port, "--out", str(bridge_log), "--duration", str(DURATION_S), "--stale-timeout", "1"))
    drc, dres = device.result()
    assert drc == 0 and dres["ended"] == "stopped: the host sent STOP", dres
    assert result["ended"] == "completed", err
    return {"bridge": bridge_log, "device": device_log, "result": result, "device_result": dres}


def _device_messages(path, topic):
    with LogReader(path) as r:
        out = [orjson.loads(p) for _t, _lt, _s, p in r.raw_messages([topic])]
        assert r.problems == [] and r.finished
    return out


def test_device_log_has_the_run_metadata_of_the_session(session):
    with LogReader(session["device"]) as dev, LogReader(session["bridge"]) as br:
        dmeta, bmeta = dev.metadata(), br.metadata()
    run = dmeta["nxtway.run"]
    assert (run["kind"] == "device" and run["firmware_implementation"] is None
            and run["log_format_version"] == bmeta["nxtway.run"]["log_format_version"])
    assert dmeta["nxtway.robot_params"] == bmeta["nxtway.robot_params"]
    assert dmeta["nxtway.scenario"]["name"] == bmeta["nxtway.scenario"]["name"]
    assert dmeta["nxtway.device"]["timing_mode"] == "lockstep" and dmeta["nxtway.device"]["device_id"] == "nxtway-emu"
    assert dmeta["nxtway.device"]["link"].startswith("serial ")
    assert dmeta["nxtway.result"]["ended"] == "stopped: the host sent STOP"
    assert dmeta["nxtway.result"]["stats"]["ticks"] == session["device_result"]["ticks"]
    assert "nxtway.range_report" not in dmeta  # no firmware ran on the device side


def test_every_sample_the_firmware_read_is_the_one_the_device_logged(session):
    sent = {m["device_time_us"]: m for m in _device_messages(session["device"], DEVICE_SENSOR_TOPIC)}
    with LogReader(session["bridge"]) as r:
        ticks = list(r.ticks())
    fresh = [t for t in ticks if not t.sensor.status & StatusFlag.LINK_STALE]
    assert len(ticks) == DURATION_S * 250 and len(fresh) == len(ticks)
    for t in fresh:
        logged = sent[t.sensor.device_time_us]
        assert SensorSample.from_dict(logged) == t.sensor
        assert logged["seq"] == logged["tick"] == t.tick  # lockstep: one plant tick and one sample per firmware tick


def test_every_command_the_firmware_wrote_is_the_one_the_device_applied(session):
    applied = _device_messages(session["device"], DEVICE_ACTUATOR_TOPIC)
    with LogReader(session["bridge"]) as r:
        written = [t.actuator for t in r.ticks()]
    assert [m["seq"] for m in applied] == list(range(len(written)))
    assert [ActuatorCommand.from_dict(m) for m in applied] == written


def test_truth_is_logged_at_each_sample_on_the_device_tick(session):
    truth = _device_messages(session["device"], TRUTH_TOPIC)
    sent = _device_messages(session["device"], DEVICE_SENSOR_TOPIC)
    assert [m["tick"] for m in truth] == [m["tick"] for m in sent] == list(range(len(sent)))
    assert [m["time_us"] for m in truth] == [m["device_time_us"] for m in sent]
    assert truth[0]["held"] and not truth[-1]["held"]  # held for calibration, then released to balance


def test_plot_overlays_the_device_truth_on_the_bridge_log(session, tmp_path):
    truth_by_time = {m["time_us"]: m for m in _device_messages(session["device"], TRUTH_TOPIC)}
    with LogReader(session["bridge"]) as br, LogReader(session["device"]) as dev:
        data = collect(br, device_truth(dev))
    with LogReader(session["bridge"]) as br:
        read = [t.sensor.device_time_us for t in br.ticks()]
    psi = data["series"]["psi_true"]
    assert psi.width == 1 and len(psi.t) == len(read)  # one truth point per firmware tick, none lost
    assert psi.lo == [truth_by_time[us]["psi_rad"] * (180.0 / math.pi) for us in read]
    png = tmp_path / "overlay.png"
    res = subprocess.run([*NXTWAY, "plot", str(session["bridge"]), "--truth", str(session["device"]), "-o", str(png)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert png.stat().st_size > 10_000


def test_info_reads_a_device_log(session):
    res = subprocess.run([*NXTWAY, "info", str(session["device"]), "--json"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout)
    assert info["complete"] and info["run"]["kind"] == "device" and info["ended"] == "stopped: the host sent STOP"
    assert info["ticks"] == info["channels"][DEVICE_SENSOR_TOPIC] == session["device_result"]["ticks"] + 1  # the last sample, unanswered: STOP came
    assert abs(info["duration_s"] - info["ticks"] * 0.004) < 1e-9
    text = subprocess.run([*NXTWAY, "info", str(session["device"])], capture_output=True, text=True, timeout=60).stdout
    assert "run: device, software" in text and "no firmware" in text and "device session ended (stopped: the host sent STOP)" in text
    assert "firmware: no firmware output in this log" in text and "the bridge's log holds them" in text
    assert "modes:" not in text and "PWM saturated" not in text and "task overruns" not in text


def test_replay_and_plot_of_a_device_log_say_what_to_do_instead(session):
    res = subprocess.run([*NXTWAY, "replay", str(session["device"])], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "device emulator's log" in res.stderr and "replay the bridge's log" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    res = subprocess.run([*NXTWAY, "plot", str(session["device"])], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and f"--truth {session['device']}" in res.stderr and "Traceback" not in res.stderr
    res = subprocess.run([*NXTWAY, "plot", str(session["bridge"]), "--truth", str(session["bridge"])], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "not a device emulator's log" in res.stderr


@pytest.fixture(scope="module")
def realtime_blackout(tmp_path_factory):
    """A real-time session whose link goes dark for 0.3 s (both ways, at a relay): the device holds the PWM, then stops its motors."""
    import os

    from hil_testing.fault_injector import FaultPlan
    from hil_testing.harness import relay

    folder = tmp_path_factory.mktemp("device_log_rt")
    bridge_log, device_log = folder / "bridge.mcap", folder / "device.mcap"
    device = start_device("--out", str(device_log))
    injector, port, fds = relay(device.port, FaultPlan(blackout_after_frames=500, blackout_s=0.3, seed=1))
    try:
        rc, result, err = bridge_result(start_bridge(port, "--out", str(bridge_log), "--mode", "realtime", "--duration", "3"))
        drc, dres = device.result()
    finally:
        injector.stop()
        for fd in fds:
            os.close(fd)
    assert result["ended"] == "completed", err
    return {"bridge": bridge_log, "device": device_log, "result": result, "device_result": dres}


def test_realtime_device_log_tells_answers_from_held_pwm(realtime_blackout):
    applied = _device_messages(realtime_blackout["device"], DEVICE_ACTUATOR_TOPIC)
    faults = _device_messages(realtime_blackout["device"], "/faults")
    with LogReader(realtime_blackout["device"]) as r:
        assert r.metadata()["nxtway.device"]["timing_mode"] == "realtime"  # the record written after the handshake wins
    answered = [m for m in applied if m["answered"]]
    held = [m for m in applied if not m["answered"]]
    dev = realtime_blackout["device_result"]
    assert len(answered) + len(held) == dev["ticks"]
    # every period without an answer, and every period the device itself slept through, is a held step; the blackout made some
    # (and the first period, before any answer can have come: the answer to sample k drives the period from tick k+1)
    assert len(held) == dev["stats"]["deadline_misses"] + dev["stats"]["stalled_periods"] + 1 and len(held) >= 3
    assert not applied[0]["answered"] and all(m["seq"] == m["tick"] - 1 for m in answered if not dev["stats"]["stalled_periods"])
    assert [m["tick"] for m in applied] == list(range(len(applied)))  # one message per plant step
    assert all(b["seq"] > a["seq"] for a, b in zip(answered, answered[1:]))
    last = None
    for m in applied:
        pwm = (m["pwm_l"], m["pwm_r"])
        if m["answered"]:
            last = pwm
        else:
            assert pwm in (last, (0, 0))  # the last PWM held, or the motors off
    host_silent = [f for f in faults if f["code"] == 1]
    assert host_silent and all(f["source"] == "device" for f in host_silent)
    assert dev["stats"]["host_silent_events"] == len(host_silent)
    for f in host_silent:  # the step the device reported HOST_SILENT in ran with its motors off, and was no answer
        step = applied[f["tick"]]
        assert not step["answered"] and (step["pwm_l"], step["pwm_r"]) == (0, 0)


def test_plot_draws_no_frozen_truth_on_stale_ticks(realtime_blackout):
    with LogReader(realtime_blackout["bridge"]) as br:
        ticks = list(br.ticks())
    fresh = [t for t in ticks if not t.sensor.status & StatusFlag.LINK_STALE]
    assert len(fresh) < len(ticks)  # the blackout made ticks stale
    sent = {m["device_time_us"] for m in _device_messages(realtime_blackout["device"], DEVICE_SENSOR_TOPIC)}
    with LogReader(realtime_blackout["bridge"]) as br, LogReader(realtime_blackout["device"]) as dev:
        data = collect(br, device_truth(dev))
    psi = data["series"]["psi_true"]
    assert psi.width == 1 and len(psi.t) == sum(1 for t in fresh if t.sensor.device_time_us in sent)


def test_device_log_is_opened_before_any_host_is_served(tmp_path):
    """A bad --out fails before a host's session is taken; a wait for a host cut short still leaves a finished log saying why."""
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    res = subprocess.run([*NXTWAY, "device", "--serial", "pty", "--out", str(blocker / "x.mcap"), "--handshake-timeout", "30"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and f"cannot write log {blocker / 'x.mcap'}" in res.stderr and "Traceback" not in res.stderr
    log = tmp_path / "waited.mcap"
    res = subprocess.run([*NXTWAY, "device", "--serial", "pty", "--out", str(log), "--handshake-timeout", "0.3"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "no host said HELLO within 0.3 s" in res.stderr
    with LogReader(log) as r:
        meta = r.metadata()
        assert r.finished and r.problems == []
    assert meta["nxtway.run"]["kind"] == "device" and "no host said HELLO" in meta["nxtway.aborted"]["reason"]
    assert "timing_mode" not in meta["nxtway.device"]  # no session was agreed


def test_device_time_stamps_unwrap_past_2_pow_32():
    from logs.plot import _Unwrap32

    unwrap = _Unwrap32()
    stamps = [2**32 - 8000, 2**32 - 4000, 704, 4704, 4704, 8704]  # 32-bit microseconds wrap after 71 minutes; a stale repeat
    assert [unwrap(s) for s in stamps] == [2**32 - 8000, 2**32 - 4000, 2**32 + 704, 2**32 + 4704, 2**32 + 4704, 2**32 + 8704]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_an_interrupted_device_session_is_logged_as_aborted(tmp_path, sig):
    """Issue 32, probe m2: Ctrl-C or SIGTERM to `nxtway device --out` in a session: exit 130 and a finished log that says
    it was interrupted (nxtway.aborted), as every other command's log does."""
    device_log = tmp_path / "device.mcap"
    device = start_device("--out", str(device_log))
    bridge = start_bridge(device.port, "--out", str(tmp_path / "hil.mcap"), "--duration", "120")
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not (device_log.with_name("device.partial.mcap").exists() and bridge.poll() is None
                                                  and (tmp_path / "hil.partial.mcap").exists()):
            time.sleep(0.05)
        time.sleep(1.0)  # the session runs
        device.proc.send_signal(sig)
        rc, result = device.result(timeout_s=60)
    finally:
        bridge.kill()
        bridge.communicate()
    assert rc == 130 and result["ended"] == "interrupted", result
    with LogReader(device_log) as r:
        meta = r.metadata()
        assert r.finished and not r.problems
    assert meta["nxtway.aborted"]["reason"] == "interrupted (Ctrl-C or SIGTERM)"
    info = subprocess.run([*NXTWAY, "info", str(device_log)], capture_output=True, text=True, timeout=60)
    assert info.returncode == 0 and "finished, the run aborted" in info.stdout, info.stdout
