"""`nxtway hil` over CAN: bridge and device emulator on the virtual bus (one process) and over a pty (two processes).

The default scenario must balance and drive in lockstep, its log must replay
bit-identical with `nxtway replay`, and the firmware outputs must equal the
SIL run's. Faults injected on the bus must be detected and, where they last,
put the firmware in its safe state.
"""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import threading
import time
import tty

import can
import cantools
import pytest

from core.records import ActuatorCommand, SensorSample, StatusFlag
from hil.bridge import run_bridge
from hil.can_dbc import DBC_PATH
from hil.can_link import CanDeviceLink, CanHostLink
from hil.device import run_device
from hil_testing.can_relay import Blackout, CanRelay, RandomFaults, forward, until_stop
from logs.log_file import partial_path
from logs.reader import LogReader
from sim.scenario import default_scenario
from sim.sil import run_scenario

pytestmark = pytest.mark.e2e

NXTWAY = [sys.executable, "-m", "nxtway.cli"]
DB = cantools.database.load_file(str(DBC_PATH))
_names = itertools.count()


def replay(log) -> dict:
    out = subprocess.run([*NXTWAY, "replay", "--json", str(log)], capture_output=True, text=True, timeout=300)
    return json.loads(out.stdout)


def actuator_stream(log) -> list[tuple[int, int, int]]:
    with LogReader(log) as r:
        return [t.actuator.values() for t in r.ticks()]


@pytest.fixture(scope="module")
def sil_outputs(tmp_path_factory):
    log = tmp_path_factory.mktemp("sil") / "sil.mcap"
    run_scenario(default_scenario(), log)
    return actuator_stream(log)


def run_virtual(tmp_path, scenario, to_host=None, to_device=None, sniffer: list | None = None, stale_s: float | None = None):
    """Bridge and device emulator in one process, on virtual buses joined by a CanRelay (or one bus, with a sniffer)."""
    name = f"hil{next(_names)}"
    relay = None
    if to_host is None and to_device is None:
        if sniffer is not None:
            sniffer.append(can.Bus(interface="virtual", channel=name))
        host, device = CanHostLink(f"virtual:{name}"), CanDeviceLink(f"virtual:{name}")
    else:
        relay = CanRelay.virtual(name, to_host or forward, to_device or forward)
        host, device = CanHostLink(f"virtual:{name}-host"), CanDeviceLink(f"virtual:{name}-dev")
    out = {}
    t = threading.Thread(target=lambda: out.setdefault("device", run_device(device, scenario, handshake_timeout_s=10)))
    t.start()
    try:
        result = run_bridge(host, scenario, tmp_path / "hil.mcap", link_name=f"can virtual:{name}", lockstep_stale_s=stale_s)
        t.join(30)
    finally:
        host.close(), device.close()
        if relay is not None:
            relay.close()
    return result, out["device"]


def test_default_scenario_over_the_virtual_bus_balances_replays_and_matches_sil(tmp_path, sil_outputs):
    sniffer: list = []
    # stale_s 1: only a machine stall of 100 ms could otherwise make a tick stale, and this test is not about that
    result, device = run_virtual(tmp_path, default_scenario(), sniffer=sniffer, stale_s=1.0)
    assert result.passed and result.ended == "completed", result.criteria
    assert device.ended == "stopped: the host sent STOP"
    s = result.stats
    # 4 ANSWER/DEVICE_INFO/DEVICE_ID frames, then 3 per sample: one per tick, each lockstep re-send the host took in (the device
    # re-sends a sample after 20 ms unanswered: a stall of the shared machine, not a fault; the host counts it a
    # duplicate, also after its STOP), and the sample the device sends after the last answer. That last one races the
    # host's STOP: on a loaded machine the device thread may send it after the host's drain went quiet for 100 ms.
    resends = device.stats["resends"]
    tail = (s["frames_rx"] - 4) // 3 - result.ticks - s["duplicate"]
    assert (s["frames_rx"] - 4) % 3 == 0 and tail in (0, 1) and s["stale_ticks"] == 0
    assert resends - 1 <= s["duplicate"] <= resends  # one re-send of a device stalled past the drain is never seen
    assert all(s[k] == 0 for k in ("crc_errors", "malformed", "lost", "out_of_order", "incomplete"))
    rep = replay(result.log)
    assert rep["identical"] and rep["ticks"] == result.ticks == len(sil_outputs)
    assert actuator_stream(result.log) == sil_outputs
    with LogReader(result.log) as r:
        assert r.metadata()["nxtway.hil"]["link"].startswith("can virtual:")
        assert r.message_counts()["/link/stats"] > 0
        ticks = list(r.ticks())
    # the bus traffic, decoded by cantools from the shipped DBC, is what the bridge logged it read and wrote
    bus = sniffer[0]
    frames = []
    while (m := bus.recv(0)) is not None:
        frames.append(DB.decode_message(m.arbitration_id, m.data, decode_choices=False) | {"id": m.arbitration_id})
    bus.shutdown()
    parts = [f for f in frames if 0x120 <= f["id"] <= 0x122]
    sent = [SensorSample.from_dict(a | b | c) for a, b, c in zip(parts[0::3], parts[1::3], parts[2::3])]
    # a lockstep re-send (a machine stall left a sample unanswered 20 ms) is the same sample again on the bus: taken once
    samples = [x for i, x in enumerate(sent) if i == 0 or x != sent[i - 1]]
    assert len(sent) - len(samples) == resends
    on_bus = [f for f in frames if f["id"] == 0x110]
    # the host answers a re-sent sample again, byte for byte (hil/session.py: counted in retransmits): taken once
    answers = [f for i, f in enumerate(on_bus) if i == 0 or f["seq"] != on_bus[i - 1]["seq"]]
    again = [(f, on_bus[i - 1]) for i, f in enumerate(on_bus) if i and f["seq"] == on_bus[i - 1]["seq"]]
    assert all(f == g for f, g in again) and len(again) == s["retransmits"]
    assert samples[:len(ticks)] == [t.sensor for t in ticks]
    assert [ActuatorCommand.from_dict(f) for f in answers] == [t.actuator for t in ticks]
    assert [f["seq"] for f in answers] == list(range(len(ticks)))


def test_lossy_bus_costs_resends_not_results(tmp_path, sil_outputs):
    """1 % of frames dropped, corrupted or repeated each way: lockstep re-sends recover every one of them."""
    scenario = default_scenario().with_run_overrides(8.0)
    up, down = RandomFaults(1, 0.004, 0.003, 0.003), RandomFaults(2, 0.004, 0.003, 0.003)
    # the stale timeout is wall-clock: widened, so machine load cannot turn a 20 ms re-send into a stale tick
    result, device = run_virtual(tmp_path, scenario, *until_stop(up, down), stale_s=5.0)
    assert result.ended == "completed"
    s, d = result.stats, device.stats
    assert s["crc_errors"] + d["crc_errors"] == up.counts["corrupted"] + down.counts["corrupted"] > 0
    assert s["incomplete"] > 0 and s["duplicate"] > 0 and s["retransmits"] > 0 and device.stats["resends"] > 0
    assert s["stale_ticks"] == 0
    assert actuator_stream(result.log) == sil_outputs[:result.ticks]  # bit for bit the clean run's outputs
    assert replay(result.log)["identical"]


def test_sensor_blackout_makes_the_firmware_safe_and_the_run_resumes(tmp_path):
    """75 sensor frames lost (25 device re-sends, at least 500 ms): stale ticks with PWM 0, faults logged."""
    sensor = lambda m: 0x120 <= m.arbitration_id <= 0x122  # noqa: E731
    blackout = Blackout(sensor, after=3 * 1500, count=75)
    result, device = run_virtual(tmp_path, default_scenario().with_run_overrides(10.0), to_host=blackout)
    assert result.ended == "completed" and blackout.dropped == 75
    assert result.stats["stale_ticks"] > 0
    with LogReader(result.log) as r:
        ticks = list(r.ticks())
        faults = [m.data for m in r.messages(["/faults"])]
    stale = [t for t in ticks if t.sensor.status & StatusFlag.LINK_STALE]
    assert len(stale) == result.stats["stale_ticks"]
    assert all(t.actuator.pwm_l == 0 and t.actuator.pwm_r == 0 for t in stale)
    text = json.dumps(faults)
    assert "LINK_STALE" in text or "no fresh sensor frame" in text
    assert "sensor frames back" in text
    assert replay(result.log)["identical"]  # the stale period replays too


def test_actuator_blackout_makes_the_device_stop_its_motors(tmp_path):
    answers = Blackout(lambda m: m.arbitration_id == 0x110, after=1000, count=40)  # >= 40 x 20 ms without an answer
    # a wide stale timeout keeps the host waiting, so only the device side reacts
    result, device = run_virtual(tmp_path, default_scenario().with_run_overrides(6.0), to_device=answers, stale_s=5.0)
    assert result.ended == "completed"
    assert device.stats["host_silent_events"] == 1
    with LogReader(result.log) as r:
        faults = [m.data for m in r.messages(["/faults"])]
    assert any("motors off" in json.dumps(f) for f in faults)  # the device's HOST_SILENT report reached the log
    assert device.stats["resends"] >= 40 and result.stats["retransmits"] >= 40  # every lost answer was asked for again


def _pty_pair():
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    return master, slave


class _DeviceOnPty:
    """`nxtway device --can IFACE:fd://N ...` serving a new pty's master (our copy closed); the bridge opens `slave_path`.

    The test keeps the slave open until it calls close_slave() or the block ends,
    so the device never sees a hang-up before the bridge has the port.
    """

    def __init__(self, interface: str, *extra: str, output=subprocess.PIPE):
        master, self._slave = _pty_pair()
        try:
            self.proc = subprocess.Popen([*NXTWAY, "device", "--can", f"{interface}:fd://{master}", *extra], pass_fds=(master,),
                                         stdout=output, stderr=output, text=True)
        finally:
            os.close(master)
        self.slave_path = os.ttyname(self._slave)

    def close_slave(self) -> None:
        """Close our end of the slave (the bridge then holds the only one)."""
        if self._slave >= 0:
            os.close(self._slave)
            self._slave = -1

    def __enter__(self) -> _DeviceOnPty:
        return self

    def __exit__(self, *exc) -> None:
        self.close_slave()


@pytest.mark.parametrize("interface", ["slcan", "serial"])
def test_two_processes_over_a_pty_pair(tmp_path, interface, sil_outputs):
    """`nxtway device --can IFACE:fd://N` on the pty master, `nxtway hil --can IFACE:/dev/pts/M` on the slave."""
    with _DeviceOnPty(interface, "--json", "--handshake-timeout", "30") as device:
        dev = device.proc
        log = tmp_path / "hil.mcap"
        # a 1 s stale wait: a 100 ms stall of either process would otherwise make a tick stale; not what this test is about
        br = subprocess.run([*NXTWAY, "hil", "--can", f"{interface}:{device.slave_path}", "--json", "--out", str(log),
                             "--stale-timeout", "1"], capture_output=True, text=True, timeout=300)
        dev_out, dev_err = dev.communicate(timeout=60)
    assert br.returncode == 0, br.stderr
    result = json.loads(br.stdout.strip().splitlines()[-1])
    assert result["passed"] and result["ended"] == "completed"
    assert result["stats"]["crc_errors"] == 0 and result["stats"]["stale_ticks"] == 0
    assert dev.returncode == 0, dev_err
    assert json.loads(dev_out.strip().splitlines()[-1])["ended"] == "stopped: the host sent STOP"
    assert replay(log)["identical"]
    assert actuator_stream(log) == sil_outputs


def test_device_process_killed_mid_run_ends_the_bridge_with_a_clear_message(tmp_path):
    with _DeviceOnPty("slcan", "--handshake-timeout", "30", output=subprocess.DEVNULL) as device:
        dev = device.proc
        log = tmp_path / "hil.mcap"
        br = subprocess.Popen([*NXTWAY, "hil", "--can", f"slcan:{device.slave_path}", "--json", "--out", str(log),
                               "--duration", "600"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        wait_until_logging(log)
        device.close_slave()  # the bridge holds the only other end now (closed earlier, the device would see a hang-up)
        dev.kill()
        out, err = br.communicate(timeout=60)
        dev.wait(10)
    assert br.returncode == 3, err  # EXIT_LINK_LOST
    assert "link lost" in err and "Traceback" not in err
    result = json.loads(out.strip().splitlines()[-1])
    assert result["ended"].startswith("link lost")
    with LogReader(log) as r:
        assert r.message_counts()["/firmware/output"] == result["ticks"] > 0  # the log is complete up to there


def wait_until_logging(path, timeout_s: float = 60.0) -> None:
    """Return once the bridge has written tick data to its log (the run is under way), or after `timeout_s`.

    The log's header, schemas and metadata are about 16 kB; 100 kB means chunks of ticks have been written.
    """
    deadline, partial = time.monotonic() + timeout_s, partial_path(path)  # the log takes its own name only when finished
    while time.monotonic() < deadline and not (partial.exists() and partial.stat().st_size > 100_000):
        time.sleep(0.02)


def test_sigterm_on_the_bridge_stops_the_device_and_finalizes_the_log(tmp_path):
    with _DeviceOnPty("serial", "--json", "--handshake-timeout", "30") as device:
        dev = device.proc
        log = tmp_path / "hil.mcap"
        br = subprocess.Popen([*NXTWAY, "hil", "--can", f"serial:{device.slave_path}", "--json", "--out", str(log),
                               "--duration", "600"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        wait_until_logging(log)
        br.terminate()
        out, err = br.communicate(timeout=60)
        dev_out, _ = dev.communicate(timeout=60)
    assert br.returncode == 130 and "interrupted" in err and "Traceback" not in err
    result = json.loads(out.strip().splitlines()[-1])
    assert result["ended"] == "interrupted"
    assert json.loads(dev_out.strip().splitlines()[-1])["ended"] == "stopped: the host sent STOP"
    with LogReader(log) as r:
        assert r.metadata()["nxtway.result"]["ended"] == "interrupted"  # the summary was written: the log is final
        assert r.message_counts()["/firmware/output"] == result["ticks"] > 0
    assert replay(log)["identical"]


@pytest.mark.parametrize("interface", ["serial", "slcan"])
def test_realtime_mode_over_a_pty_runs_to_the_end(tmp_path, interface):
    """Real time over CAN (serial-line interfaces): the run completes and its log replays; timing figures are bench work."""
    with _DeviceOnPty(interface, "--json", "--handshake-timeout", "30") as device:
        dev = device.proc
        log = tmp_path / "rt.mcap"
        br = subprocess.run([*NXTWAY, "hil", "--can", f"{interface}:{device.slave_path}", "--json", "--mode", "realtime",
                             "--duration", "3", "--out", str(log)], capture_output=True, text=True, timeout=120)
        dev_out, _ = dev.communicate(timeout=60)
    assert br.returncode in (0, 1), br.stderr  # 1 = a criterion failed on a loaded machine; the run itself completed
    result = json.loads(br.stdout.strip().splitlines()[-1])
    assert result["mode"] == "realtime" and result["ended"] == "completed" and result["ticks"] == 750
    assert result["stats"]["crc_errors"] == 0 and "period_jitter_p99_us" in result["stats"]
    device = json.loads(dev_out.strip().splitlines()[-1])
    assert device["mode"] == "realtime" and device["ended"] == "stopped: the host sent STOP"
    assert replay(log)["identical"]


def test_bridge_killed_mid_run_ends_the_device_with_a_clear_message(tmp_path):
    with _DeviceOnPty("slcan", "--json") as device:
        dev = device.proc
        log = tmp_path / "hil.mcap"
        br = subprocess.Popen([*NXTWAY, "hil", "--can", f"slcan:{device.slave_path}", "--out", str(log), "--duration", "600"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        wait_until_logging(log)
        device.close_slave()
        br.kill()
        br.wait(10)
        out, err = dev.communicate(timeout=30)
    assert dev.returncode == 1 and "Traceback" not in err
    result = json.loads(out.strip().splitlines()[-1])
    assert "CAN receive failed on slcan:fd://" in result["ended"] and result["ticks"] > 0


@pytest.mark.parametrize("interface", ["serial", "slcan"])
def test_a_frozen_bridge_does_not_hang_the_device_on_a_serial_line(tmp_path, interface):
    """A bridge frozen (SIGSTOP) mid-run stops reading the line, which fills: the real-time device's CAN sends must not
    wait (frames dropped and counted in tx_dropped) and it ends on its 5 s host silence, motors off, on time."""
    from hil.link import SESSION_TIMEOUT_S
    from hil_testing.device_log import session_end
    from hil_testing.harness import wait_until_logging as wait_until_ticking

    dev_log = tmp_path / "device.mcap"
    with _DeviceOnPty(interface, "--json", "--mode", "realtime", "--handshake-timeout", "60", "--out", str(dev_log)) as device:
        dev = device.proc
        log = tmp_path / "hil.mcap"
        br = subprocess.Popen([*NXTWAY, "hil", "--can", f"{interface}:{device.slave_path}", "--mode", "realtime", "--out", str(log),
                               "--duration", "600"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            wait_until_ticking(log, br)  # the host is running ticks: it answers the device
            device.close_slave()
            os.kill(br.pid, signal.SIGSTOP)
            frozen_at = time.monotonic()
            out, err = dev.communicate(timeout=SESSION_TIMEOUT_S + 10)  # generous: a loaded machine schedules it late
            took_s = time.monotonic() - frozen_at
        finally:
            os.kill(br.pid, signal.SIGCONT)
            br.kill()
            br.wait(30)
    assert dev.returncode == 1 and "Traceback" not in err, err
    result = json.loads(out.strip().splitlines()[-1])
    assert result["ended"] == f"host silent for {SESSION_TIMEOUT_S:g} s: motors off", result["ended"]
    assert SESSION_TIMEOUT_S - 0.5 < took_s
    stats = result["stats"]
    assert stats["tx_dropped"] > 0 and stats["ticks"] >= 1000, stats  # 5 s of samples fill the line: frames were dropped
    end = session_end(dev_log)  # the freeze: one HOST_SILENT after the last answer, motors off from there (see test_hil_hangs)
    assert end.last_answer_tick > 0 and len(end.host_silent_after) == 1 and end.nonzero_after == 0, end
    assert stats["host_silent_events"] == end.host_silent_total, (stats, end)
