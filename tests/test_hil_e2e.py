"""End to end over real pseudo-terminals: `nxtway device` and `nxtway hil` in separate processes, lockstep.

The default scenario balances and drives; the HIL log replays bit-identical
with `nxtway replay`; SIL and lockstep HIL give the same firmware inputs and
outputs, message for message.
"""

from __future__ import annotations

import os
import subprocess

import pytest

from hil.cpu_latency import PM_QOS_CPU_LATENCY
from hil_testing.harness import NXTWAY, bridge_result, readline_within, start_bridge, start_device
from logs.reader import LogReader
from logs.schemas import INPUT_TOPIC, OUTPUT_TOPIC
from sim.scenario import default_scenario
from sim.sil import run_scenario

pytestmark = pytest.mark.e2e


def firmware_messages(path) -> list[tuple[str, int, bytes]]:
    """(topic, log time, payload) of every firmware input/output message, in order."""
    with LogReader(path) as reader:
        msgs = [(t, lt, p) for t, lt, _s, p in reader.raw_messages([INPUT_TOPIC, OUTPUT_TOPIC])]
        assert reader.problems == []
    return msgs


@pytest.fixture(scope="module")
def hil_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("hil") / "hil.mcap"
    device = start_device()
    # --stale-timeout 1: only a machine stall of 100 ms could otherwise make a tick stale, and this test is not about that
    rc, result, err = bridge_result(start_bridge(device.port, "--out", str(out), "--stale-timeout", "1"))
    drc, dres = device.result()
    return {"rc": rc, "result": result, "err": err, "device_rc": drc, "device": dres, "log": out}


@pytest.fixture(scope="module")
def sil_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("sil") / "sil.mcap"
    run_scenario(default_scenario(), path)
    return path


def test_default_scenario_balances_and_drives_over_a_pty(hil_run):
    r = hil_run["result"]
    assert hil_run["rc"] == 0, hil_run["err"]
    assert r["passed"] and r["ended"] == "completed"
    crit = {c["name"]: c for c in r["criteria"]}
    assert crit["upright"]["passed"] and crit["distance_m"]["passed"] and crit["heading_deg"]["passed"]
    assert r["summary"]["distance_m"] > 0.3 and not r["summary"]["fell"]
    assert r["ticks"] == default_scenario().ticks
    s = r["stats"]
    # one answer per tick, HELLO (repeated every 100 ms until answered), STOP (up to three times, until the device closes),
    # and one re-sent answer per lockstep re-send of the device (after 20 ms unanswered: a stall of the shared machine),
    # but none to a re-send of the sample sent after the last answer, drained after the STOP (docs/protocol.md)
    resends = hil_run["device"]["stats"]["resends"]
    assert s["retransmits"] <= s["duplicate"] and resends - 1 <= s["duplicate"] <= resends
    assert r["ticks"] + 2 <= s["frames_tx"] - s["retransmits"] <= r["ticks"] + 6
    assert all(s[k] == 0 for k in ("crc_errors", "malformed", "lost", "out_of_order", "stale_ticks"))
    assert s["round_trip_count"] == r["ticks"] - 1
    assert r["device"]["device_id"] == "nxtway-emu" and r["mode"] == "lockstep"


def test_device_served_the_whole_run_and_stopped_on_stop(hil_run):
    d = hil_run["device"]
    assert hil_run["device_rc"] == 0
    assert d["ended"] == "stopped: the host sent STOP"
    assert d["ticks"] == default_scenario().ticks
    assert d["stats"]["crc_errors"] == 0 and d["stats"]["out_of_order"] == 0
    # each answer the host re-sent for a re-sent sample reaches the device as a repeat or, once it moved on, as late
    assert d["stats"]["duplicate"] + d["stats"]["late"] == hil_run["result"]["stats"]["retransmits"]


def test_hil_log_has_the_sil_metadata_names_and_link_stats(hil_run):
    with LogReader(hil_run["log"]) as reader:
        meta = reader.metadata()
        counts = reader.message_counts()
    assert meta["nxtway.run"]["kind"] == "hil"
    for name in ("nxtway.firmware_config", "nxtway.q_formats", "nxtway.robot_params", "nxtway.scenario", "nxtway.result", "nxtway.hil"):
        assert name in meta, name
    assert meta["nxtway.hil"]["timing_mode"] == "lockstep"
    assert meta["nxtway.result"]["ended"] == "completed"
    assert counts["/link/stats"] >= default_scenario().ticks // 250


def test_hil_log_replays_bit_identical(hil_run):
    proc = subprocess.run([*NXTWAY, "replay", str(hil_run["log"]), "--json"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert '"identical":true' in proc.stdout and f'"ticks":{default_scenario().ticks}' in proc.stdout


def test_sil_and_lockstep_hil_give_the_same_firmware_inputs_and_outputs(hil_run, sil_log):
    hil = firmware_messages(hil_run["log"])
    sil = firmware_messages(sil_log)
    assert len(hil) == len(sil) == 2 * default_scenario().ticks
    first_diff = next((i for i, (a, b) in enumerate(zip(hil, sil)) if a != b), None)
    assert first_diff is None, (hil[first_diff], sil[first_diff])


def test_realtime_run_over_a_pty_completes_and_replays(tmp_path):
    out = tmp_path / "rt.mcap"
    device = start_device()
    rc, r, err = bridge_result(start_bridge(device.port, "--out", str(out), "--mode", "realtime", "--duration", "2"))
    drc, d = device.result()
    assert r["ended"] == "completed" and r["mode"] == "realtime", err
    s = r["stats"]
    assert s["period_jitter_count"] == r["ticks"] - 1 == 499
    assert "deadline_misses" in s and s["crc_errors"] == 0
    assert d["ended"] == "stopped: the host sent STOP" and d["stats"]["round_trip_count"] > 0
    held = int(os.access(PM_QOS_CPU_LATENCY, os.W_OK))
    assert s["cpu_latency_held"] == d["stats"]["cpu_latency_held"] == held
    proc = subprocess.run([*NXTWAY, "replay", str(out), "--json"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and '"identical":true' in proc.stdout, proc.stderr


def test_no_device_gives_a_one_line_error(tmp_path):
    master, slave = os.openpty()
    try:
        proc = subprocess.run([*NXTWAY, "hil", "--serial", os.ttyname(slave), "--handshake-timeout", "0.3", "--out", str(tmp_path / "x.mcap")],
                              capture_output=True, text=True, timeout=30)
    finally:
        os.close(master)
        os.close(slave)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "no answer from a device within 0.3 s" in proc.stderr
    assert "Traceback" not in proc.stderr
    with LogReader(tmp_path / "x.mcap") as reader:  # the log was open before the handshake: finished, and saying why it ends there
        assert reader.finished and reader.problems == []
        assert "no answer from a device within 0.3 s" in reader.metadata()["nxtway.aborted"]["reason"]


def test_a_bad_out_path_is_refused_before_the_handshake_so_the_device_keeps_its_session(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    device = start_device()
    rc, _result, err = bridge_result(start_bridge(device.port, "--out", str(blocker / "x.mcap"), "--duration", "1"))
    assert rc == 2 and f"cannot write log {blocker / 'x.mcap'}" in err and "Traceback" not in err
    out = tmp_path / "ok.mcap"
    rc, result, err = bridge_result(start_bridge(device.port, "--out", str(out), "--duration", "1", "--stale-timeout", "1"))
    assert rc in (0, 1) and result["ended"] == "completed", err  # 1: the default scenario's criteria need more than 1 s
    drc, dres = device.result()
    assert drc == 0 and dres["ended"] == "stopped: the host sent STOP" and dres["ticks"] == 250


def test_bad_port_and_bad_options_give_one_line_errors(tmp_path):
    proc = subprocess.run([*NXTWAY, "hil", "--serial", str(tmp_path / "no-such-tty")], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2 and "cannot open serial port" in proc.stderr and "Traceback" not in proc.stderr
    proc = subprocess.run([*NXTWAY, "hil", "--serial", "loop://", "--bitrate", "500000"], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2 and "--bitrate is for --can" in proc.stderr
    proc = subprocess.run([*NXTWAY, "device", "--listen", "127.0.0.1:99999"], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2 and "outside 0..65535" in proc.stderr


def test_device_listens_on_localhost_tcp_and_the_bridge_connects_with_socket_url(tmp_path):
    device = subprocess.Popen([*NXTWAY, "device", "--listen", "0", "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = readline_within(device, device.stdout)
    assert line.startswith("nxtway device: listening on socket://127.0.0.1:"), line
    url = line.rsplit(" ", 1)[1].strip()
    rc, r, err = bridge_result(start_bridge(url, "--out", str(tmp_path / "tcp.mcap"), "--duration", "2", "--stale-timeout", "1"))
    out, _ = device.communicate(timeout=30)
    assert r["ended"] == "completed" and r["ticks"] == 500 and r["stats"]["crc_errors"] == 0, err
    assert device.returncode == 0 and '"ended": "stopped: the host sent STOP"' in out


def test_device_listening_on_tcp_gives_up_after_its_handshake_timeout():
    """--handshake-timeout also bounds the wait for the host's TCP connection (it waited in accept() forever)."""
    proc = subprocess.run([*NXTWAY, "device", "--listen", "127.0.0.1:0", "--handshake-timeout", "0.5"],
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stdout.startswith("nxtway device: listening on socket://127.0.0.1:")
    port = proc.stdout.strip().rsplit(":", 1)[1]
    assert f"no host connected to 127.0.0.1:{port} within 0.5 s" in proc.stderr, proc.stderr


def test_the_device_loads_its_plant_before_it_announces_its_port(monkeypatch):
    """A C plant compiled on first use takes seconds: done after the port is announced, it would keep a host's HELLOs
    unanswered meanwhile (the frame count of test_default_scenario_balances_and_drives_over_a_pty relies on that not happening)."""
    from hil import cmd_device
    from hil.link import LinkError
    from nxtway.cli import build_parser

    order = []

    def no_link(args):
        order.append("port")
        raise LinkError("no link in this test")

    monkeypatch.setattr(cmd_device.cbody, "selected", lambda: order.append("plant"))
    monkeypatch.setattr(cmd_device, "open_link", no_link)
    with pytest.raises(LinkError):
        cmd_device.run(build_parser("device").parse_args(["device", "--serial", "pty", "--allow-cpu-sleep"]))
    assert order == ["plant", "port"]
