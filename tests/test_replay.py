"""nxtway replay: SIL record -> replay is bit-identical; --set reports differences; a tampered PWM is named."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import orjson
import pytest
from mcap.reader import make_reader

from core.records import DriveCommand, Fault, Mode
from firmware_py.config import FIRMWARE_VERSION, FirmwareConfig
from firmware_py.firmware import Firmware
from logs.mcap_writer import McapFileWriter
from logs.reader import LogReader
from logs.recorder import Recorder, encode_metadata
from nxtway.cli import main
from plant.sim import Plant
from sim.replay import ReplayError, replay_log
from sim.run import run_record
from sim.scenario import load_scenario
from sim.sil import run_scenario

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = {  # scenario file -> simulated seconds recorded (shortened to keep the test quick)
    "scenarios/drive_1m.toml": 12.0,
    "scenarios/spin_360.toml": 8.0,
    "scenarios/push_recover.toml": 10.0,
    "scenarios/low_battery.toml": 6.0,
    "scenarios/expected_fail/push_too_hard.toml": 10.0,
}


@pytest.fixture(scope="module")
def sil_logs(tmp_path_factory) -> dict[str, Path]:
    out = {}
    tmp = tmp_path_factory.mktemp("sil")
    for rel, duration in SCENARIOS.items():
        scenario = load_scenario(ROOT / rel).with_run_overrides(duration, None)
        path = tmp / (Path(rel).stem + ".mcap")
        run_scenario(scenario, path)
        out[Path(rel).stem] = path
    return out


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "nxtway.cli", *args], capture_output=True, text=True, cwd=ROOT, timeout=300)


@pytest.mark.parametrize("name", [Path(p).stem for p in SCENARIOS])
def test_sil_log_replays_bit_identical(sil_logs, name):
    path = sil_logs[name]
    report = replay_log(path)
    with LogReader(path) as r:
        recorded = sum(1 for _ in r.tick_payloads())
    assert report.identical and report.diverged_ticks == 0 and report.first_divergence is None
    assert report.ticks == recorded == int(SCENARIOS[next(k for k in SCENARIOS if Path(k).stem == name)] / 0.004)
    assert report.problems == [] and report.stopped_early is None


def test_expected_fail_log_covers_a_fall(sil_logs):
    with LogReader(sil_logs["push_too_hard"]) as r:
        modes = [m.data["to_mode"] for m in r.messages(["/firmware/mode"])]
    assert Mode.FALLEN in modes  # the replay above reproduced the fall too


def test_cli_identical_text_and_json(sil_logs):
    path = str(sil_logs["drive_1m"])
    res = _cli("replay", path)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "identical: 3000 ticks"
    res = _cli("replay", path, "--json")
    assert res.returncode == 0
    js = orjson.loads(res.stdout)
    assert js["ticks"] == 3000 and js["identical"] is True and js["first_divergence"] is None and js["diverged_ticks"] == 0


def test_set_reports_max_and_rms_differences(sil_logs, capsys):
    path = str(sil_logs["drive_1m"])
    assert main(["replay", path, "--set", "k_i=-0.6"]) == 0
    text = capsys.readouterr().out
    assert "what-if replay with k_i=-0.6" in text and "actuator.pwm_l" in text and "state.u_q16" in text
    report = replay_log(path, overrides={"k_i": "-0.6"})
    d = report.differences
    assert not report.identical and report.diverged_ticks > 0
    assert d["actuator.pwm_l"]["max_abs"] >= 1 and 0 < d["actuator.pwm_l"]["rms"] <= d["actuator.pwm_l"]["max_abs"]
    assert d["state.psi_q24"]["max_abs"] == 0  # open loop: the recorded sensor stream does not change
    assert main(["replay", path, "--json", "--set", "k_f.1=-30"]) == 0
    js = orjson.loads(capsys.readouterr().out)
    assert js["overrides"] == {"k_f.1": "-30"} and js["differences"]["actuator.pwm_r"]["max_abs"] > 0


def test_set_unknown_key_and_bad_syntax_are_one_line_errors(sil_logs):
    path = str(sil_logs["drive_1m"])
    res = _cli("replay", path, "--set", "k_q=1")
    assert res.returncode == 2 and "unknown firmware setting 'k_q'" in res.stderr and "Traceback" not in res.stderr
    res = _cli("replay", path, "--set", "k_i")
    assert res.returncode == 2 and "expected KEY=VALUE" in res.stderr and "Traceback" not in res.stderr


def _rewrite(src: Path, dst: Path, change_message=None, change_metadata=None) -> None:
    """Copy a log record by record (read with mcap's reader), optionally changing messages or metadata."""
    with open(src, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        header = reader.get_header()
        w = McapFileWriter(dst, profile=header.profile, library=header.library)
        schema_ids = {sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
        channel_ids = {cid: w.register_channel(c.topic, c.message_encoding, schema_ids[c.schema_id]) for cid, c in summary.channels.items()}
        for md in reader.iter_metadata():
            data = md.metadata
            if change_metadata:
                data = change_metadata(md.name, data)
            w.add_metadata(md.name, data)
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            data = message.data
            if change_message:
                data = change_message(channel.topic, data)
            w.add_message(channel_ids[channel.id], message.log_time, data, message.sequence)
        w.finish()


def test_tampered_pwm_is_named_with_its_tick(sil_logs, tmp_path):
    src = sil_logs["drive_1m"]
    dst = tmp_path / "tampered.mcap"
    target = 1234

    def bump(topic: str, data: bytes) -> bytes:
        if topic != "/firmware/output":
            return data
        msg = orjson.loads(data)
        if msg["tick"] != target:
            return data
        msg["actuator"]["pwm_r"] += 1
        return orjson.dumps(msg)

    _rewrite(src, dst, change_message=bump)
    with LogReader(src) as r:
        recorded = next(t.actuator.pwm_r for t in r.ticks() if t.tick == target)
    res = _cli("replay", str(dst))
    assert res.returncode == 1, res.stdout + res.stderr
    assert "diverged: 1 of 3000 ticks differ" in res.stdout
    assert f"tick {target} (t = {target * 0.004:.3f} s), actuator.pwm_r: recorded {recorded + 1}, replayed {recorded}" in res.stdout
    js = orjson.loads(_cli("replay", str(dst), "--json").stdout)
    assert js["identical"] is False and js["diverged_ticks"] == 1
    assert js["first_divergence"] == {"tick": target, "time_s": target * 0.004, "field": "actuator.pwm_r", "recorded": recorded + 1,
                                      "replayed": recorded}


def test_other_firmware_version_is_refused_clearly(sil_logs, tmp_path):
    dst = tmp_path / "old.mcap"

    def old(name, data):
        if name == "nxtway.run":
            data = {**data, "firmware_version": '"0.9.0"'}
        return data

    _rewrite(sil_logs["spin_360"], dst, change_metadata=old)
    res = _cli("replay", str(dst))
    assert (res.returncode == 2 and f"recorded with firmware 0.9.0, this is firmware {FIRMWARE_VERSION}" in res.stderr
            and "Traceback" not in res.stderr)


@pytest.mark.parametrize("log_format", [None, 1, 3])
def test_other_log_format_is_refused_naming_both_versions(sil_logs, tmp_path, log_format):
    """A log of format 1 (before the stop request was a logged input), or of a later format, gets one clear line."""
    dst = tmp_path / "other_format.mcap"

    def other(name, data):
        if name == "nxtway.run":
            data = {k: v for k, v in data.items() if k != "log_format_version"}
            if log_format is not None:
                data["log_format_version"] = str(log_format)
        return data

    _rewrite(sil_logs["spin_360"], dst, change_metadata=other)
    res = _cli("replay", str(dst))
    shown = 1 if log_format is None else log_format
    assert res.returncode == 2 and "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert f"the log is in log format {shown}, this nxtway replays log format 2" in res.stderr
    assert ("logged the runner's stop request only as a mode event" in res.stderr) == (shown == 1)


def test_a_tick_with_a_missing_field_is_named_with_its_cause(sil_logs, tmp_path):
    """A tick whose input lacks a field stops the replay there, and the report says which tick and why."""
    dst = tmp_path / "malformed.mcap"

    def drop_gyro(topic, data):
        if topic == "/firmware/input":
            msg = orjson.loads(data)
            if msg["tick"] == 100:
                del msg["sensor"]["gyro_adc"]
                return orjson.dumps(msg)
        return data

    _rewrite(sil_logs["spin_360"], dst, change_message=drop_gyro)
    report = replay_log(dst)
    assert report.identical and report.ticks == 100
    assert report.stopped_early == "ticks 100..100 are missing from the log; replay stopped at tick 100"
    assert any(p.startswith("tick 100: the recorded messages do not hold the expected fields") and "gyro_adc" in p for p in report.problems)


def test_missing_metadata_is_named(tmp_path):
    path = tmp_path / "bare.mcap"
    with Recorder(path, {}) as rec:
        for k in range(10):
            rec.record_fault(Fault(k, "test", 0, "nothing"), k * 4_000_000)
    res = _cli("replay", str(path))
    assert res.returncode == 2 and "no 'nxtway.run' metadata" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    path2 = tmp_path / "noconfig.mcap"
    Recorder(path2, {"nxtway.run": run_record("sil", 0, "x")}).close()
    res = _cli("replay", str(path2))
    assert res.returncode == 2 and "no 'nxtway.firmware_config' metadata" in res.stderr


def test_out_writes_a_replayed_log_in_the_same_format(sil_logs, tmp_path):
    out = tmp_path / "replayed.mcap"
    report = replay_log(sil_logs["spin_360"], out=out)
    assert report.identical and report.out == str(out)
    with LogReader(sil_logs["spin_360"]) as a, LogReader(out) as b:
        ta = [(t.tick, t.sensor, t.command, t.actuator, t.state) for t in a.ticks()]
        tb = [(t.tick, t.sensor, t.command, t.actuator, t.state) for t in b.ticks()]
        meta = b.metadata()
        assert b.problems == []
    assert ta == tb
    assert meta["nxtway.run"]["kind"] == "replay" and meta["nxtway.run"]["replay_of"] == str(sil_logs["spin_360"])
    assert meta["nxtway.result"]["passed"] is True and "nxtway.range_report" in meta
    assert replay_log(out).identical  # the replayed log replays too
    with pytest.raises(Exception, match="that is the log being replayed"):
        replay_log(out, out=out)


def test_runner_stop_request_is_reproduced(tmp_path):
    """A run the runner stopped through the HAL (DriveCommand.stop) replays identically, the stop at the same tick."""
    path = tmp_path / "stopped.mcap"
    config = FirmwareConfig()
    stop_at = 900

    class Hal:
        def __init__(self, plant):
            self.plant = plant
            self.stop = 0

        def read_sensors(self):
            return self.plant.read_sensors()

        def read_command(self):
            return DriveCommand(20 if self.plant.time_us > 2_000_000 else 0, 0, self.stop)

        def write_actuators(self, cmd):
            self.plant.step(cmd.pwm_l, cmd.pwm_r)

        def now_us(self):
            return self.plant.time_us

    plant = Plant(seed=int(np.random.default_rng(3).integers(1000)))
    plant.hold()
    fw = Firmware(config)
    hal = Hal(plant)
    meta = {"nxtway.run": run_record("sil", 0, "stopped"), "nxtway.firmware_config": config.to_dict()}
    with Recorder(path, meta) as rec:
        for k in range(1500):
            if k == 240:
                plant.release()
            if k == stop_at:
                hal.stop = 1
            rec.record_tick(fw.tick(hal), k * 4_000_000)
            rec.record_truth(plant.truth(), k, k * 4_000_000)
    with LogReader(path) as r:
        stops = [m.data for m in r.messages(["/firmware/mode"]) if m.data["to_mode"] == Mode.STOPPED]
    assert [(s["tick"], s["reason"]) for s in stops] == [(stop_at, "stop requested")]
    with LogReader(path) as r:
        assert [t.command.stop for t in r.ticks()] == [0] * stop_at + [1] * (1500 - stop_at)  # the stop is a logged input
    out = tmp_path / "replayed.mcap"
    report = replay_log(path, out=out)
    assert report.identical and report.ticks == 1500
    with LogReader(out) as r:
        assert ([(m.data["tick"], m.data["reason"]) for m in r.messages(["/firmware/mode"]) if m.data["to_mode"] == Mode.STOPPED]
                == [(stop_at, "stop requested")])


def test_log_starting_after_tick_zero_is_refused(tmp_path):
    from logs.synthetic import random_ticks

    path = tmp_path / "late.mcap"
    with Recorder(path, {"nxtway.run": run_record("sil", 0, "x"), "nxtway.firmware_config": FirmwareConfig().to_dict()}) as rec:
        for t in random_ticks(20, 1):
            if t.timing.tick >= 5:
                rec.record_tick(t, t.timing.tick * 4_000_000)
    with pytest.raises(ReplayError, match="first readable tick is 5, not 0"):
        replay_log(path)


def test_encode_metadata_round_trips_through_strings():
    enc = encode_metadata({"a": "text", "b": 1, "c": [1.5, None], "d": {"x": True}})
    assert enc == {"a": '"text"', "b": "1", "c": "[1.5,null]", "d": '{"x":true}'}
    assert {k: orjson.loads(v) for k, v in enc.items()} == {"a": "text", "b": 1, "c": [1.5, None], "d": {"x": True}}


def test_replay_hal_serves_each_sample_exactly_once():
    from core.records import ActuatorCommand, DriveCommand, SensorSample
    from firmware_py.hal import Hal
    from sim.replay import ReplayHal

    hal = ReplayHal()
    assert isinstance(hal, Hal)
    s, c = SensorSample(4000, 601, 1, 2, 8000, 0), DriveCommand(10, -5)
    hal.load(s, c, 4000)
    assert hal.read_sensors() is s and hal.read_command() is c and hal.now_us() == 4000
    with pytest.raises(ReplayError, match="read the sensors twice"):
        hal.read_sensors()
    hal.load(s, c, 8000)
    with pytest.raises(ReplayError, match="did not read the sensors of the previous tick"):
        hal.load(s, c, 12000)
    hal.write_actuators(ActuatorCommand(1, 2, 1))
    assert hal.written == ActuatorCommand(1, 2, 1)


MALFORMED = [("sensor", "enc_l_deg", 2**31), ("sensor", "battery_mv", 2**62), ("sensor", "gyro_adc", 1024), ("sensor", "gyro_adc", 600.5),
             ("sensor", "status", "x"), ("sensor", "enc_r_deg", None), ("sensor", "battery_mv", [1, 2]), ("command", "forward", "x"),
             ("command", "stop", 2)]


@pytest.mark.parametrize("firmware", ["py", "c"])
@pytest.mark.parametrize("part, name, value", MALFORMED, ids=[f"{p}.{n}={v!r}" for p, n, v in MALFORMED])
def test_a_tick_no_device_can_send_stops_the_replay_there_naming_it_for_either_firmware(sil_logs, tmp_path, firmware, part, name, value):
    """Issue 32, item 2: a value outside its field's wire type is a malformed tick: the replay stops there with the exit
    code of a damaged log (3), naming the tick, the field and the value, the same for both firmwares; no traceback, and
    the replay's own log is whole up to the tick before."""
    target = 700
    dst, out = tmp_path / "malformed.mcap", tmp_path / "replayed.mcap"

    def poke(topic: str, data: bytes) -> bytes:
        msg = orjson.loads(data)
        if topic != "/firmware/input" or msg["tick"] != target:
            return data
        msg[part][name] = value
        return orjson.dumps(msg)

    _rewrite(sil_logs["drive_1m"], dst, change_message=poke)
    res = _cli("replay", str(dst), "--firmware", firmware, "--out", str(out))
    record = "SensorSample" if part == "sensor" else "DriveCommand"
    shown = value if isinstance(value, int) and not isinstance(value, bool) else None
    assert res.returncode == 3 and "Traceback" not in res.stderr, res.stdout + res.stderr
    warning = [line for line in res.stderr.splitlines() if "malformed tick" in line]
    assert len(warning) == 1 and f"tick {target}: {record}.{name} = " in warning[0], res.stderr
    assert (f"= {shown} is outside its type" if shown is not None else "is not an integer") in warning[0], warning
    assert f"replay stopped at tick {target}" in warning[0]
    assert f"identical: {target} ticks" in res.stdout, res.stdout
    with LogReader(out) as r:
        assert r.message_counts()["/firmware/output"] == target and not r.problems


@pytest.mark.parametrize("payload, said", [
    (b"not json", "do not have the fields nxtway writes"),
    (b"[1, 2, 3]", "do not have the fields nxtway writes"),
    ("no gyro", "do not have the fields nxtway writes"),
    ("huge encoder", "hold inputs no device can send (replay stops there), the first: tick 700: SensorSample.enc_l_deg = 2147483648"),
])
def test_info_calls_a_log_with_a_misshapen_or_malformed_input_corrupt(sil_logs, tmp_path, payload, said):
    """Issue 32, probe M2: what replay stops at, info does not call finished: corrupt, exit 3, the problem said."""
    dst = tmp_path / "bad.mcap"

    def poke(topic: str, data: bytes) -> bytes:
        msg = orjson.loads(data)
        if topic != "/firmware/input" or msg["tick"] != 700:
            return data
        if payload == "no gyro":
            del msg["sensor"]["gyro_adc"]
            return orjson.dumps(msg)
        if payload == "huge encoder":
            msg["sensor"]["enc_l_deg"] = 2**31
            return orjson.dumps(msg)
        return payload

    _rewrite(sil_logs["drive_1m"], dst, change_message=poke)
    res = _cli("info", str(dst))
    assert res.returncode == 3 and "CORRUPT" in res.stdout and said in res.stdout + res.stderr, res.stdout + res.stderr
    assert "Traceback" not in res.stderr
    assert _cli("info", str(sil_logs["drive_1m"])).returncode == 0
