"""The live view (--live): a real WebSocket client speaking Foxglove's protocol gets the run's own log messages, in order, none missing."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("foxglove", reason="the live extra (foxglove-sdk) is part of the test extra")
pytest.importorskip("websockets")

from hil_testing.foxglove_client import FoxgloveClient, Received, live_url  # noqa: E402
from hil_testing.harness import NXTWAY, start_device  # noqa: E402
from logs.reader import LogReader  # noqa: E402
from logs.schemas import FAULT_TOPIC, INPUT_TOPIC, MODE_TOPIC, OUTPUT_TOPIC, TF_TOPIC, TRUTH_TOPIC  # noqa: E402

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parent.parent


def start(*args: str) -> subprocess.Popen:
    """An nxtway command with its live view on a free loopback port; stdout and stderr piped."""
    return subprocess.Popen([*NXTWAY, *args, "--live", "127.0.0.1:0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)


def logged(path: Path, topics: set[str]) -> list[Received]:
    """The log's messages on `topics`, in file order, as the client's records."""
    with LogReader(path) as reader:
        return [Received(topic, t, bytes(data)) for topic, t, _seq, data in reader.raw_messages(topics)]


def assert_tail_of(received: list[Received], log: list[Received], at_least: int) -> None:
    """The client got a contiguous run of the log's messages from where it joined to the very end, byte for byte and time for time."""
    assert len(received) >= at_least, f"only {len(received)} messages received"
    start = next((i for i, m in enumerate(log) if m == received[0]), None)
    assert start is not None, f"the first message received is not in the log: {received[0]}"
    assert received == log[start:], f"received {len(received)} messages, the log has {len(log) - start} from where the client joined"
    assert [json.loads(m.payload) for m in received] == [json.loads(m.payload) for m in log[start:]]


def finished(proc: subprocess.Popen, timeout_s: float = 300.0) -> tuple[int, str, str]:
    out, err = proc.communicate(timeout=timeout_s)
    return proc.returncode, out, err


def watch(proc: subprocess.Popen, topics: list[str]) -> tuple[FoxgloveClient, list[Received], int, str, str]:
    """Connect a client to the command's live view, subscribe to `topics`, read until the command ends;
    the client, its messages, exit, stdout, stderr."""
    try:
        client = FoxgloveClient(live_url(proc)).connect()
        client.subscribe(topics)
        received = client.receive_all()
        code, out, err = finished(proc)
    finally:
        proc.kill()
    assert client.unknown_channel_statuses() == []
    return client, received, code, out, err


def test_sil_live_client_gets_the_logs_messages_in_order(tmp_path):
    log = tmp_path / "live.mcap"
    # paced at real time: the client joins while it runs
    client, received, code, _out, err = watch(start("sil", "--duration", "3", "--out", str(log)), [OUTPUT_TOPIC])
    assert code in (0, 1), err
    with LogReader(log) as reader:
        reader.require_readable()
        schema_id = next(c.schema_id for c in reader.channels.values() if c.topic == OUTPUT_TOPIC)
        name, encoding, data = reader.schemas[schema_id]
    channel = client.advertised[OUTPUT_TOPIC]
    assert (channel["encoding"], channel["schemaName"], channel["schemaEncoding"], channel["schema"]) == ("json", name, encoding, data.decode())
    assert {m.topic for m in received} == {OUTPUT_TOPIC}
    assert_tail_of(received, logged(log, {OUTPUT_TOPIC}), at_least=300)  # of 750 ticks, 3 s at real time


def test_every_log_topic_is_advertised_with_the_logs_schema(tmp_path):
    log = tmp_path / "topics.mcap"
    client, _received, code, _out, err = watch(start("sil", "--duration", "1.2", "--out", str(log)), [OUTPUT_TOPIC, TRUTH_TOPIC, TF_TOPIC])
    assert code in (0, 1), err
    with LogReader(log) as reader:
        in_log = {c.topic: (c.message_encoding, *reader.schemas[c.schema_id]) for c in reader.channels.values()}
    live = {c["topic"]: (c["encoding"], c["schemaName"], c["schemaEncoding"], c["schema"].encode()) for c in client.advertised.values()}
    assert live == in_log
    advertised = [topic for op in client.advertisements for topic in op]
    assert sorted(advertised) == sorted(in_log)  # each topic once: the live view's channels are the log's, none made twice


def test_a_client_connecting_at_any_time_finds_every_channel_and_gets_the_output(tmp_path):
    """The run's channels exist before the server listens: whenever a client connects (the instant the server listens, while the
    run opens its log, in the middle of the run), every topic is advertised to it at once, before any message, and a subscription
    sent the instant the advertisement arrives is never answered "Unknown channel ID" (foxglove-sdk 0.30's answer for a channel
    made while the client was connected); each client gets /firmware/output to the end of the run."""
    log = tmp_path / "anytime.mcap"
    proc = start("sil", "--duration", "2.5", "--out", str(log))
    clients: dict[float, FoxgloveClient] = {}
    received: dict[float, list[Received]] = {}
    errors: list[str] = []

    def join(delay_s: float, url: str, t0: float) -> None:
        try:
            time.sleep(max(0.0, t0 + delay_s - time.monotonic()))
            client = clients[delay_s] = FoxgloveClient(url).connect()
            client.subscribe([OUTPUT_TOPIC, INPUT_TOPIC, TRUTH_TOPIC, TF_TOPIC, MODE_TOPIC, FAULT_TOPIC])
            received[delay_s] = client.receive_all(timeout_s=120)
        except Exception as exc:  # noqa: BLE001 - reported below
            errors.append(f"client at +{delay_s} s: {type(exc).__name__}: {exc}")

    try:
        url = live_url(proc)
        t0 = time.monotonic()
        threads = [threading.Thread(target=join, args=(d, url, t0), daemon=True) for d in (0.0, 0.05, 0.2, 1.0)]
        for t in threads:
            t.start()
        code, _out, err = finished(proc)
        for t in threads:
            t.join(timeout=60)
    finally:
        proc.kill()
    assert code in (0, 1), err
    assert errors == []
    with LogReader(log) as reader:
        in_log = sorted(c.topic for c in reader.channels.values())
    output = logged(log, {OUTPUT_TOPIC})
    for delay_s, client in sorted(clients.items()):
        assert client.unknown_channel_statuses() == [], f"client at +{delay_s} s"
        assert [sorted(op) for op in client.advertisements] == [in_log], f"client at +{delay_s} s: {client.advertisements}"  # one advertise, all
        got = [m for m in received[delay_s] if m.topic == OUTPUT_TOPIC]
        assert_tail_of(got, output, at_least=100)


def test_a_client_that_never_reads_does_not_hold_up_the_run(tmp_path):
    """It subscribes to everything, then reads nothing, nor answers pings: the SDK drops its oldest messages, the run ends on its own,
    the command exits (the server's close is bounded) and the log is whole."""
    log = tmp_path / "stalled.mcap"
    proc = start("sil", "--duration", "40", "--speed", "max", "--out", str(log), "--json")
    try:
        client = FoxgloveClient(live_url(proc), max_queue=1, keepalive=False).connect()
        client.subscribe([INPUT_TOPIC, OUTPUT_TOPIC, TRUTH_TOPIC, TF_TOPIC])
        code, out, err = finished(proc, timeout_s=120)  # the client reads nothing from here on; it is still connected when the run ends
        client.close()
    finally:
        proc.kill()
    assert code in (0, 1), err  # it exited: foxglove-sdk 0.30's own stop() never returns with such a client (logs.live bounds it)
    assert json.loads(out.splitlines()[-1])["ticks"] == 10_000
    with LogReader(log) as reader:
        assert reader.message_counts()[OUTPUT_TOPIC] == 10_000
        assert not reader.problems


def test_replay_live_sends_the_replay_and_the_recorded_truth(tmp_path):
    source = tmp_path / "source.mcap"
    subprocess.run([*NXTWAY, "sil", "--duration", "3", "--out", str(source)], check=False, capture_output=True, cwd=ROOT)
    _client, received, code, out, err = watch(start("replay", str(source)), [OUTPUT_TOPIC, TRUTH_TOPIC])  # at the recorded pace
    assert code == 0, err
    assert "identical: 750 ticks" in out
    by_topic = {t: [m for m in received if m.topic == t] for t in (OUTPUT_TOPIC, TRUTH_TOPIC)}
    for topic, got in by_topic.items():
        assert_tail_of(got, logged(source, {topic}), at_least=300)


def test_hil_live_client_gets_the_logs_messages(tmp_path):
    log = tmp_path / "hil.mcap"
    device = start_device(hold_port=True)
    try:
        bridge = start("hil", "--serial", device.port, "--json", "--duration", "3", "--handshake-timeout", "60", "--out", str(log))
        _client, received, code, _out, err = watch(bridge, [OUTPUT_TOPIC, MODE_TOPIC])
    finally:
        device.release_port()
        device.proc.kill()
        device.proc.communicate()
    assert code in (0, 1), err
    got = [m for m in received if m.topic == OUTPUT_TOPIC]
    assert_tail_of(got, logged(log, {OUTPUT_TOPIC}), at_least=100)


def test_the_port_in_use_is_a_clear_error(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        r = subprocess.run([*NXTWAY, "sil", "--duration", "0.4", "--out", str(tmp_path / "x.mcap"), "--live", str(port)],
                           capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 2
    assert f"--live 127.0.0.1:{port}: cannot serve the live view" in r.stderr and "Address already in use" in r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "x.mcap").exists()


@pytest.mark.parametrize("args, message", [
    (["--live", "localhost:http"], "expected [HOST:]PORT"),
    (["--live", "70000"], "the port must be in 0..65535"),
    (["--speed", "0"], "--speed '0': expected a factor on real time from 0.001 to 1e+06"),
    (["--speed", "fast"], "--speed 'fast': expected a factor on real time from 0.001 to 1e+06"),
])
def test_bad_live_options_are_clear_errors(tmp_path, args, message):
    r = subprocess.run([*NXTWAY, "sil", "--duration", "0.4", "--out", str(tmp_path / "x.mcap"), *args], capture_output=True, text=True, cwd=ROOT,
                       timeout=120)
    assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr


def test_without_the_sdk_the_message_names_the_extra(tmp_path):
    code = ("import sys; sys.modules['foxglove'] = None; from nxtway.cli import main; "
            f"sys.argv = ['nxtway', 'sil', '--duration', '0.4', '--out', {str(tmp_path / 'x.mcap')!r}, '--live', '0']; sys.exit(main())")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert r.returncode == 2
    assert "foxglove-sdk" in r.stderr and "[live]" in r.stderr and "Traceback" not in r.stderr


def test_speed_paces_a_run_without_live_too(tmp_path):
    """--speed 2 on a 1 s run takes at least half a second of wall time; the same run at max speed gives the same log payloads."""
    runs = {}
    for speed in ("2", "max"):
        out = tmp_path / f"{speed}.mcap"
        r = subprocess.run([*NXTWAY, "sil", "--duration", "1", "--speed", speed, "--json", "--out", str(out)], capture_output=True, text=True,
                           cwd=ROOT, timeout=120)
        assert r.returncode in (0, 1), r.stderr
        runs[speed] = (json.loads(r.stdout.splitlines()[-1]), logged(out, {INPUT_TOPIC, OUTPUT_TOPIC, TRUTH_TOPIC, FAULT_TOPIC}))
    assert runs["2"][0]["wall_time_s"] >= 0.5
    assert runs["2"][1] == runs["max"][1]


@pytest.mark.parametrize("command", ["sil", "replay"])
def test_a_run_makes_no_channel_after_its_live_view_listens(tmp_path, command):
    """Every topic a run publishes is declared before the server listens (sim.live_options.run_channels): a channel
    made later is advertised to a connected client from another thread, and a quick subscribe to it can be refused."""
    import argparse

    from logs.live import LiveServer
    from sim.live_options import run_channels
    from sim.replay import replay_log
    from sim.scenario import default_scenario
    from sim.sil import run_scenario

    scenario = default_scenario().with_run_overrides(duration_s=2.0)
    recorded = tmp_path / "recorded.mcap"
    run_scenario(scenario, recorded)
    args = argparse.Namespace(log=str(recorded))
    with LiveServer("127.0.0.1", 0, channels=run_channels(args, command)) as server:
        if command == "sil":
            run_scenario(scenario, tmp_path / "live.mcap", live=server)
        else:
            replay_log(recorded, out=tmp_path / "live.mcap", live=server)
        assert server.late_topics == []


def test_a_signal_after_the_last_tick_while_the_live_view_closes_changes_nothing(tmp_path):
    """Issue 32, probe m3: SIGTERM once the run's result is printed (the live view closing) gave exit 130 on a complete,
    passed log; now, as for a sweep's late signal, the run's own status stands."""
    import signal

    for k in range(3):
        log = tmp_path / f"late{k}.mcap"
        proc = start("sil", "scenarios/stand_still.toml", "--duration", "1", "--speed", "max", "--json", "--out", str(log))
        line = proc.stdout.readline()  # the result: every tick is run and logged
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=120)
        result = json.loads(line)
        with LogReader(log) as reader:
            meta = reader.metadata()
            assert reader.finished and "nxtway.aborted" not in meta
        assert proc.returncode == (0 if result["passed"] else 1), (proc.returncode, err)
