"""nxtway info on SIL logs and on damaged files (truncated, corrupt chunk, not MCAP, empty): exit codes and messages."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import orjson
import pytest
from mcap.reader import make_reader

from logs.recorder import Recorder
from sim.scenario import load_scenario
from sim.sil import run_scenario

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parents[1]


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "nxtway.cli", *args], capture_output=True, text=True, cwd=ROOT, timeout=300)


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("info")
    out = {}
    for name, rel, duration in (("drive", "scenarios/drive_1m.toml", 12.0), ("fall", "scenarios/expected_fail/push_too_hard.toml", 10.0)):
        path = tmp / f"{name}.mcap"
        result = run_scenario(load_scenario(ROOT / rel).with_run_overrides(duration, None), path)
        out[name] = (path, result)
    data = out["drive"][0].read_bytes()
    with open(out["drive"][0], "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    cut = tmp / "truncated.mcap"
    cut.write_bytes(data[:chunks[1].chunk_start_offset + chunks[1].chunk_length // 2])
    bad = bytearray(data)
    c = chunks[1]
    for i in range(c.chunk_start_offset + 100, c.chunk_start_offset + 400):
        bad[i] ^= 0x5A
    corrupt = tmp / "corrupt.mcap"
    corrupt.write_bytes(bytes(bad))
    text = tmp / "notes.mcap"
    text.write_text("these are my notes, not a log\n")
    empty = tmp / "empty.mcap"
    empty.write_bytes(b"")
    out.update(truncated=cut, corrupt=corrupt, text=text, empty=empty, chunk1=c)
    return out


def test_info_text_of_a_passing_run(logs):
    path, result = logs["drive"]
    res = cli("info", str(path))
    assert res.returncode == 0 and res.stderr == ""
    out = res.stdout
    assert out.splitlines()[0].endswith("MB, finished)")
    assert "scenario: drive-1m: PASSED" in out
    assert "duration: 12.000 s, 3000 ticks, ticks 0..2999" in out
    assert "/firmware/input" in out and "3000 messages" in out
    assert "CALIBRATING -> BALANCING: calibrated" in out
    assert "task overruns: 0" in out and "fixed-point saturations: none" in out


def test_info_json_of_a_failing_run_with_a_fall(logs):
    path, result = logs["fall"]
    res = cli("info", str(path), "--json")
    assert res.returncode == 0
    s = orjson.loads(res.stdout)
    assert s["passed"] is False and s["passed"] == result.passed
    assert s["ticks"] == 2500 and s["channels"]["/firmware/output"] == 2500 and s["channels"]["/plant/truth"] == 2500
    assert s["initial_mode"] == "CALIBRATING"
    assert [e["to"] for e in s["mode_events"]][:2] == ["BALANCING", "FALLEN"]
    assert any(not c["passed"] for c in s["criteria"])
    assert s["complete"] is True and s["problems"] == []
    assert abs(s["duration_s"] - 10.0) < 1e-9


def test_info_truncated_log(logs):
    res = cli("info", str(logs["truncated"]))
    assert res.returncode == 3 and "Traceback" not in res.stderr
    assert "TRUNCATED: the recording did not finish" in res.stdout.splitlines()[0]
    assert "no result recorded (the run did not finish)" in res.stdout
    assert "no footer" in res.stderr and "truncated" in res.stderr
    s = orjson.loads(cli("info", str(logs["truncated"]), "--json").stdout)
    assert 0 < s["ticks"] < 3000 and s["finished"] is False and s["verdict"] == "truncated"


def test_info_corrupt_chunk(logs):
    res = cli("info", "--json", str(logs["corrupt"]))
    assert res.returncode == 3 and "Traceback" not in res.stderr
    s = orjson.loads(res.stdout)
    c = logs["chunk1"]
    assert len(s["problems"]) == 1 and s["problems"][0].startswith(f"chunk at byte {c.chunk_start_offset}: ")
    assert "ticks after tick" in s["problems"][0] and "could not be read" in s["problems"][0]
    assert s["passed"] is True and s["complete"] is False  # the metadata at the end survived
    assert s["verdict"] == "corrupt"
    assert 0 < s["ticks"] < 3000


@pytest.mark.parametrize("which, message", [("text", "not an MCAP log"), ("empty", "empty file (0 bytes)")])
def test_info_not_a_log(logs, which, message):
    res = cli("info", str(logs[which]))
    assert res.returncode == 2 and res.stdout == ""
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("nxtway info: error: ") and message in lines[0]


def test_info_missing_file(tmp_path):
    res = cli("info", str(tmp_path / "nope.mcap"))
    assert res.returncode == 2 and "cannot read log" in res.stderr and "No such file" in res.stderr and "Traceback" not in res.stderr


def test_replay_damaged_logs(logs):
    res = cli("replay", str(logs["truncated"]))
    assert res.returncode == 3 and "Traceback" not in res.stderr
    assert res.stdout.startswith("identical: ") and "(the readable part of a damaged log)" in res.stdout
    assert "no footer" in res.stderr
    res = cli("replay", "--json", str(logs["corrupt"]))
    assert res.returncode == 3 and "Traceback" not in res.stderr
    js = orjson.loads(res.stdout)
    assert js["identical"] is True and js["complete"] is False and "missing from the log; replay stopped at tick" in js["stopped_early"]
    assert 0 < js["ticks"] < 3000
    for which, message in (("text", "not an MCAP log"), ("empty", "empty file")):
        res = cli("replay", str(logs[which]))
        assert res.returncode == 2 and message in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_plot_damaged_logs(logs, tmp_path):
    for which in ("truncated", "corrupt"):
        png = tmp_path / f"{which}.png"
        res = cli("plot", str(logs[which]), "-o", str(png))
        assert res.returncode == 0 and "Traceback" not in res.stderr, res.stderr
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert "warning" in res.stderr
    for which, message in (("text", "not an MCAP log"), ("empty", "empty file")):
        res = cli("plot", str(logs[which]), "-o", str(tmp_path / "x.png"))
        assert res.returncode == 2 and message in res.stderr and len(res.stderr.strip().splitlines()) == 1
        assert not (tmp_path / "x.png").exists()


def test_info_on_messages_of_another_shape_reports_them_without_a_traceback(tmp_path):
    """Valid JSON that is not what nxtway writes (possible in a chunk that carries no CRC): skipped, counted, named."""
    import struct

    from mcap.data_stream import RecordBuilder
    from mcap.records import Channel, Chunk, Header, Schema

    def rec(r) -> bytes:
        b = RecordBuilder()
        r.write(b)
        return b.end()

    topics = ("/firmware/input", "/firmware/output", "/firmware/mode", "/faults")
    payloads = (b'{"tick": 0, "sensor": 3}', b'{"tick": 0, "actuator": [1], "timing": 5}',
                b'{"tick": "a", "from_mode": [], "to_mode": {}}', b'{"tick": [], "code": "x"}')
    inner = rec(Schema(id=1, name="s", encoding="jsonschema", data=b"{}"))
    for cid, topic in enumerate(topics, 1):
        inner += rec(Channel(id=cid, topic=topic, message_encoding="json", schema_id=1, metadata={}))
    for cid, payload in enumerate(payloads, 1):
        inner += struct.pack("<BQHIQQ", 5, 22 + len(payload), cid, 0, 0, 0) + payload
    path = tmp_path / "shapes.mcap"
    path.write_bytes(b"\x89MCAP0\r\n" + rec(Header(profile="nxtway", library="test")) + rec(Chunk(
        message_start_time=0, message_end_time=0, uncompressed_size=len(inner), uncompressed_crc=0, compression="", data=inner)))
    for args in ((), ("--json",)):
        res = cli("info", str(path), *args)
        assert res.returncode == 3 and "Traceback" not in res.stderr, res.stderr  # misshapen messages: corrupt
        assert "1 message(s) on /firmware/output do not have the fields nxtway writes" in res.stdout + res.stderr
    s = orjson.loads(cli("info", str(path), "--json").stdout)
    assert s["channels"]["/firmware/output"] == 1 and s["fault_count"] == 1


def _info_in_process(capsys, path) -> tuple[int, str, str]:
    from nxtway.cli import main

    code = main(["info", str(path)])
    out, err = capsys.readouterr()
    return code, out, err


def _other_programs_log(path: Path) -> None:
    import json

    from mcap.writer import Writer

    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start(profile="ros2", library="someone-else")
        sid = writer.register_schema(name="Imu", encoding="jsonschema", data=b"{}")
        for topic in ("/imu", "/camera/info", "/tf"):
            cid = writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            for i in range(10):
                writer.add_message(cid, log_time=i * 1000, publish_time=i * 1000, data=json.dumps({"tick": i}).encode())
        writer.add_metadata("calibration", {"a": "1"})
        writer.finish()


def _footer_start(data: bytes) -> int:
    return len(data) - (9 + 20 + 8)


@pytest.mark.parametrize("case, code, words", [
    ("finished", 0, ["MB, finished)"]),
    ("aborted", 0, ["MB, finished, the run aborted)", "aborted: interrupted"]),
    ("cut in a chunk", 3, ["TRUNCATED"]),
    ("cut after the header", 3, ["TRUNCATED"]),
    ("chunk bytes flipped", 3, ["CORRUPT"]),
    ("footer length flipped", 3, ["CORRUPT"]),
    ("summary CRC flipped", 3, ["CORRUPT"]),
    ("closing magic flipped", 3, ["CORRUPT"]),
    ("magic only", 2, ["nothing readable", "ends before its first record"]),
    ("magic and zeros", 2, ["nothing readable", "no valid MCAP record follows"]),
    ("four bytes", 2, ["too short to be an MCAP log"]),
    ("text", 2, ["not an MCAP log"]),
    ("empty", 2, ["empty file (0 bytes)"]),
    ("another program's", 2, ["not an nxtway log", "'ros2'", "/camera/info"]),
    ("/dev/zero", 2, ["must be a regular file", "character device"]),
])
def test_info_verdicts_and_exit_codes_agree(logs, tmp_path, capsys, case, code, words):
    """One table (docs/logs.md, What `nxtway info` says): 0 finished, 3 truncated or corrupt with a summary, 2 nothing to summarise."""
    data = logs["drive"][0].read_bytes()
    c = logs["chunk1"]
    path = tmp_path / "case.mcap"
    footer = _footer_start(data)
    flips = {"footer length flipped": footer + 7, "summary CRC flipped": footer + 9 + 16 + 1, "closing magic flipped": len(data) - 3,
             "chunk bytes flipped": c.chunk_start_offset + 200}
    if case == "finished":
        path = logs["drive"][0]
    elif case == "aborted":
        path = tmp_path / "aborted.mcap"
        with pytest.raises(KeyboardInterrupt):
            with Recorder(path, {"nxtway.run": {"kind": "sil"}}):
                raise KeyboardInterrupt
    elif case == "cut in a chunk":
        path.write_bytes(data[:c.chunk_start_offset + c.chunk_length // 2])
    elif case == "cut after the header":
        path.write_bytes(data[:200])
    elif case in flips:
        bad = bytearray(data)
        bad[flips[case]] ^= 0xFF
        path.write_bytes(bytes(bad))
    elif case == "magic only":
        path.write_bytes(data[:8])
    elif case == "magic and zeros":
        path.write_bytes(data[:8] + bytes(100))
    elif case == "four bytes":
        path.write_bytes(data[:4])
    elif case in ("text", "empty"):
        path = logs[case]
    elif case == "another program's":
        _other_programs_log(path)
    else:
        path = Path(case)
    got, out, err = _info_in_process(capsys, path)
    assert got == code, (out, err)
    assert "Traceback" not in err
    text = out.splitlines()[0] + "\n" + out if out else err
    for word in words:
        assert word in text, (word, text)
    if code == 2:
        assert out == "" and len(err.strip().splitlines()) == 1 and err.startswith("nxtway info: error: ")
    if case == "footer length flipped":
        assert "71776119061217309" not in err or "truncated" not in err.lower()
        assert "(corrupt: the file was finished by its writer" in err
    if code == 3:
        assert err and all(line.startswith("nxtway info: warning: ") for line in err.strip().splitlines())
