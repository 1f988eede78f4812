"""Recorder -> LogReader round trips, channel schemas, finalization on errors, hard kills, flat memory."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import jsonschema
import orjson
import pytest
from mcap.reader import make_reader

from core.errors import NxtwayError
from core.records import Fault
from hil_testing.harness import readline_within
from logs.log_file import partial_path
from logs.reader import LogReader
from logs.recorder import Recorder
from logs.synthetic import random_ticks
from plant.truth import PlantTruth

pytestmark = pytest.mark.e2e

TICK_NS = 4_000_000
METADATA = {
    "nxtway.run": {"software_version": "0.1.0", "firmware_version": "1.0.0", "kind": "sil", "command_line": "nxtway sil x.toml", "seed": 7,
                   "scenario_name": "x"},
    "nxtway.firmware_config": {"k_f": [-0.87, -31.99, -1.15, -2.78], "k_i": -0.44721, "calib_window_ticks": 250},
    "nxtway.scenario": {"name": "x", "commands": [{"t": 1.0, "forward": 30}], "nested": {"a": [1, 2, {"b": None}]}},
}


def _truth(k: int) -> PlantTruth:
    return PlantTruth(k * 4000, 0.001 * k, -0.5, 0.01 * k, 1.25, 0.002 * k, 0.0, 1e-4 * k, -1e-5 * k, 3.3, -3.1, 0.2, 0.19, 8.05,
                      600.5 + k * 1e-6, False, k < 10)


def _write(path, n: int, seed: int = 1, metadata=METADATA, chunk_size: int = 1 << 20):
    ticks = list(random_ticks(n, seed))
    with Recorder(path, metadata, chunk_size=chunk_size) as rec:
        for t in ticks:
            k = t.timing.tick
            rec.record_tick(t, k * TICK_NS)
            rec.record_truth(_truth(k), k, k * TICK_NS)
            if k % 250 == 0:
                rec.record_link_stats({"frames_ok": k, "crc_errors": 0, "latency_us": 812.5}, k, k * TICK_NS)
        rec.record_fault(Fault(17, "sil", 3, "gyro stuck at 512"), 17 * TICK_NS)
        rec.add_metadata("nxtway.result", {"passed": False, "criteria": [{"name": "upright", "passed": False, "value": 1.0, "limit": 0.0}]})
    return ticks


def test_ticks_and_metadata_round_trip_identical(tmp_path):
    path = tmp_path / "run.mcap"
    ticks = _write(path, 2600, chunk_size=64 * 1024)  # several chunks
    with LogReader(path) as r:
        got = list(r.timed_ticks())
        meta = r.metadata()
        assert r.problems == []
        assert r.finished
    assert len(got) == len(ticks)
    for t, (time_ns, g) in zip(ticks, got):
        assert time_ns == t.timing.tick * TICK_NS
        assert g == t  # the same TickRecord the firmware produced: timing, inputs, outputs and mode events
    assert meta["nxtway.run"] == METADATA["nxtway.run"]
    assert meta["nxtway.scenario"] == METADATA["nxtway.scenario"]
    assert meta["nxtway.firmware_config"] == METADATA["nxtway.firmware_config"]
    assert meta["nxtway.result"]["passed"] is False


def test_every_channel_round_trips_and_counts(tmp_path):
    path = tmp_path / "run.mcap"
    ticks = _write(path, 1200)
    with LogReader(path) as r:
        counts = r.message_counts()
        modes = [m.data for m in r.messages(["/firmware/mode"])]
        faults = [m.data for m in r.messages(["/faults"])]
        truths = [m for m in r.messages(["/plant/truth"])]
        outputs = [m.data for m in r.messages(["/firmware/output"])]
        links = [m.data for m in r.messages(["/link/stats"])]
    assert counts["/firmware/input"] == counts["/firmware/output"] == counts["/plant/truth"] == 1200
    assert counts["/tf"] == 120  # 25 Hz
    expected_events = [e for t in ticks for e in t.events]
    assert ([(m["tick"], m["from_mode"], m["to_mode"], m["reason"]) for m in modes]
            == [(e.tick, e.from_mode, e.to_mode, e.reason) for e in expected_events])
    assert modes[0]["to_name"] == "BALANCING"
    assert faults == [{"tick": 17, "source": "sil", "code": 3, "detail": "gyro stuck at 512"}]
    assert PlantTruth.from_dict(truths[33].data) == _truth(33) and truths[33].data["tick"] == 33 and truths[33].log_time_ns == 33 * TICK_NS
    assert links[2] == {"tick": 500, "frames_ok": 500, "crc_errors": 0, "latency_us": 812.5}
    # physical values are raw * 2^-q, named without the _qNN suffix
    state = ticks[5].state
    assert outputs[5]["phys"]["psi"] == state.psi_q24 * 2.0**-24
    assert outputs[5]["phys"]["theta_ref"] == state.theta_ref_q32 * 2.0**-32
    assert outputs[5]["timing"] == ticks[5].timing.to_dict()


def test_messages_validate_against_their_channel_schemas(tmp_path):
    path = tmp_path / "run.mcap"
    _write(path, 600)
    checked = set()
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            if channel.topic in checked:
                continue
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            js = orjson.loads(schema.data)
            jsonschema.Draft202012Validator.check_schema(js)
            jsonschema.validate(orjson.loads(message.data), js)
            checked.add(channel.topic)
    assert checked == {"/firmware/input", "/firmware/output", "/plant/truth", "/firmware/mode", "/faults", "/link/stats", "/tf", "/robot/scene"}


def test_schema_descriptions_carry_units_and_q_formats(tmp_path):
    path = tmp_path / "run.mcap"
    _write(path, 10)
    with LogReader(path) as r:
        list(r.messages())
        by_name = {name: orjson.loads(data) for name, _enc, data in r.schemas.values()}
    out = by_name["nxtway.FirmwareOutput"]["properties"]
    assert "[rad]" in out["state"]["properties"]["psi_q24"]["description"] and "Q24" in out["state"]["properties"]["psi_q24"]["description"]
    assert "[rad]" in out["phys"]["properties"]["psi"]["description"]
    assert out["actuator"]["properties"]["pwm_l"]["minimum"] == -100
    assert "[mV]" in by_name["nxtway.FirmwareInput"]["properties"]["sensor"]["properties"]["battery_mv"]["description"]
    assert "[V]" in by_name["nxtway.PlantTruth"]["properties"]["battery_v"]["description"]


def test_header_and_independent_reader_agree(tmp_path):
    path = tmp_path / "run.mcap"
    _write(path, 500)
    with open(path, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        n = sum(1 for _ in reader.iter_messages())
    assert header.profile == "nxtway" and header.library.startswith("nxtway ")
    assert summary.statistics.message_count == n
    assert summary.chunk_indexes and all(ci.compression == "zstd" and ci.message_index_offsets for ci in summary.chunk_indexes)


@pytest.mark.parametrize("exc", [RuntimeError("boom"), KeyboardInterrupt()])
def test_finalized_on_exception_and_ctrl_c(tmp_path, exc):
    path = tmp_path / "run.mcap"
    with pytest.raises(type(exc)):
        with Recorder(path, METADATA) as rec:
            for t in random_ticks(100, 3):
                rec.record_tick(t, t.timing.tick * TICK_NS)
            raise exc
    with LogReader(path) as r:
        assert r.finished and r.problems == []
        assert len(list(r.ticks())) == 100
        reason = r.metadata()["nxtway.aborted"]["reason"]
    assert ("interrupted" in reason) if isinstance(exc, KeyboardInterrupt) else ("boom" in reason)


def test_close_twice_and_write_after_close(tmp_path):
    rec = Recorder(tmp_path / "a.mcap", {})
    rec.close()
    rec.close()
    with pytest.raises(NxtwayError):
        rec.record_fault(Fault(0, "sil", 1, "late"), 0)
    with pytest.raises(NxtwayError):
        rec.add_metadata("x", {})


def test_unwritable_path_is_a_clear_error(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(NxtwayError, match="cannot write log"):
        Recorder(tmp_path / "file" / "run.mcap", {})


def test_sigkill_leaves_completed_chunks_readable_in_the_partial_file_never_at_the_logs_name(tmp_path):
    path = tmp_path / "killed.mcap"
    script = textwrap.dedent(f"""
        import sys
        from logs.recorder import Recorder
        from logs.synthetic import random_ticks
        rec = Recorder({str(path)!r}, {{"nxtway.run": {{"kind": "sil"}}}}, chunk_size=32 * 1024)
        for i, t in enumerate(random_ticks(10**7, 5)):
            rec.record_tick(t, t.timing.tick * 4000000)
            if i == 3000:
                print("ready", flush=True)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, cwd=os.getcwd())
    try:
        assert readline_within(proc, proc.stdout).strip() == b"ready"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert not path.exists()  # an unfinished log is never mistaken for a finished one
    with LogReader(tmp_path / "killed.partial.mcap") as r:
        ticks = [t.tick for t in r.ticks()]
        meta = r.metadata()
        assert not r.finished
        assert any("no footer" in p for p in r.problems)
    assert len(ticks) >= 2000
    assert ticks == list(range(len(ticks)))
    assert meta["nxtway.run"] == {"kind": "sil"}


def test_memory_stays_flat_in_the_writer(tmp_path):
    rec = Recorder(tmp_path / "long.mcap", {}, chunk_size=64 * 1024)
    w = rec._writer
    for t in random_ticks(6000, 9):
        rec.record_tick(t, t.timing.tick * TICK_NS)
        assert len(w._chunk) < 64 * 1024 + 4096
        assert all(len(a) <= 2 * 1000 for a in w._chunk_index.values())
    # only one small index entry per finished chunk is kept for the summary
    assert 0 < len(w._chunk_indexes) < 6000 // 20
    rec.close()


@pytest.mark.parametrize("firmware", ["py", "c"])  # c: the closed loop in the vector kernels, interrupted between blocks
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_sil_command_interrupted_leaves_a_finished_log(tmp_path, sig, firmware):
    """`nxtway sil` stopped by SIGTERM or Ctrl-C: the log is finalized, says why, and holds every tick run, whole."""
    log = tmp_path / "interrupted.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "nxtway.cli", "sil", "--firmware", firmware, "--duration", "36000", "--out", str(log)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=os.getcwd())
    try:
        partial = partial_path(log)
        while not (partial.exists() and partial.stat().st_size > 400_000):  # a few chunks written
            if proc.poll() is not None:
                raise AssertionError(f"nxtway sil ended early: {proc.stderr.read()}")
            time.sleep(0.05)
    finally:
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "interrupted" in err.decode() and "Traceback" not in err.decode()
    with LogReader(log) as r:
        counts = r.message_counts()
        ticks = [t.tick for t in r.ticks()]
        meta = r.metadata()
        assert r.finished and r.problems == []
    assert len(ticks) > 1000 and ticks == list(range(len(ticks)))
    assert counts["/firmware/input"] == counts["/firmware/output"] == counts["/plant/truth"] == len(ticks)
    assert "interrupted" in meta["nxtway.aborted"]["reason"]
    assert ("nxtway.sil_loop" in meta) is (firmware == "c")
