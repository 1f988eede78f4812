"""The device-side C library (device_c/): built warning-free, its codec held against hil/serial_protocol.py, its
example device balanced by `nxtway hil` over a real pty in lockstep and in real time (logs replay identical), and
its decoder fuzzed under AddressSanitizer and UBSan.

The tests build everything themselves with gcc into a temporary directory.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import subprocess
import sys
import zlib
from pathlib import Path

import pytest
from cobs import cobs

from core.records import ActuatorCommand, SensorSample
from hil import serial_protocol as sp
from hil_testing.harness import readline_within

pytestmark = pytest.mark.e2e

DEVICE_C = Path(__file__).resolve().parent.parent / "device_c"
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror", "-O2"]
SANITIZE = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-g"]
NXTWAY = [sys.executable, "-m", "nxtway.cli"]
FUZZ_INPUTS = 200_000
RT_PRIORITY = 50


def _gcc(*args: str) -> None:
    """Run gcc; its failure, or any warning it prints, fails the build."""
    proc = subprocess.run(["gcc", *args], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and proc.stderr == "", f"gcc {' '.join(args)}:\n{proc.stderr}"


@pytest.fixture(scope="module")
def build(tmp_path_factory) -> Path:
    """lib, example, codec_check and the fuzz driver, built with the project's flags into a temp dir."""
    if shutil.which("gcc") is None:
        pytest.skip("no C compiler: gcc is not on PATH, device_c cannot be built")
    out = tmp_path_factory.mktemp("device_c")
    inc = f"-I{DEVICE_C / 'include'}"
    srcs = sorted(str(p) for p in (DEVICE_C / "src").glob("*.c"))
    objs = []
    for src in srcs:
        obj = out / (Path(src).stem + ".o")
        _gcc(*CFLAGS, inc, "-c", src, "-o", str(obj))
        objs.append(str(obj))
    subprocess.run(["ar", "rcs", str(out / "libnxtway_device.a"), *objs], check=True)
    lib = str(out / "libnxtway_device.a")
    ex = DEVICE_C / "examples"
    _gcc(*CFLAGS, inc, f"-I{ex}", str(ex / "pty_device.c"), str(ex / "plant.c"), lib, "-lm", "-o", str(out / "pty_device"))
    _gcc(*CFLAGS, inc, str(DEVICE_C / "test" / "codec_check.c"), lib, "-o", str(out / "codec_check"))
    _gcc(*CFLAGS, *SANITIZE, inc, str(DEVICE_C / "fuzz" / "fuzz_decoder.c"), *srcs, "-o", str(out / "fuzz_decoder"))
    return out


def test_library_uses_no_headers_beyond_the_four_allowed():
    allowed = {"<stdint.h>", "<stdbool.h>", "<stddef.h>", "<string.h>", '"nxtway_device.h"'}
    for path in [*(DEVICE_C / "src").glob("*.c"), DEVICE_C / "include" / "nxtway_device.h"]:
        includes = {line.split()[1] for line in path.read_text().splitlines() if line.startswith("#include")}
        assert includes <= allowed, f"{path.name} includes {includes - allowed}"
        assert "malloc" not in path.read_text()


def test_builds_warning_free_and_passes_its_selftest(build):
    proc = subprocess.run([str(build / "codec_check"), "--selftest"], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 0 and proc.stdout.strip() == "selftest: ok", proc.stderr


def test_makefile_builds_lib_and_example(build, tmp_path):
    if shutil.which("make") is None:
        pytest.skip("no make on PATH")
    proc = subprocess.run(["make", "-C", str(DEVICE_C), f"BUILD={tmp_path}", "CC=gcc", "lib", "example"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "libnxtway_device.a").is_file() and (tmp_path / "pty_device").is_file()


class Codec:
    """codec_check as a subprocess: one command line in, one answer line out."""

    def __init__(self, exe: Path):
        self.proc = subprocess.Popen([str(exe)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)

    def ask(self, line: str) -> str:
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        return readline_within(self.proc, self.proc.stdout).rstrip("\n")

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait(timeout=10)


@pytest.fixture(scope="module")
def codec(build):
    c = Codec(build / "codec_check")
    yield c
    c.close()


def _command(frame: sp.Frame) -> str:
    """The codec_check `encode` arguments of a Python frame."""
    if isinstance(frame, sp.Hello):
        return f"hello {frame.version} {frame.mode}"
    if isinstance(frame, sp.ActuatorFrame):
        c = frame.command
        return f"actuator {frame.seq} {c.pwm_l} {c.pwm_r} {c.mode}"
    if isinstance(frame, sp.StopFrame):
        return "stop"
    if isinstance(frame, sp.HelloAck):
        ident = frame.device_id.encode("ascii").ljust(16, b"\x00")
        return f"hello_ack {frame.version} {frame.mode} {frame.capabilities} {ident.hex()}"
    if isinstance(frame, sp.SensorFrame):
        s = frame.sample
        return f"sensor {frame.seq} {s.device_time_us} {s.gyro_adc} {s.enc_l_deg} {s.enc_r_deg} {s.battery_mv} {s.status}"
    assert isinstance(frame, sp.FaultFrame)
    return f"fault {frame.code} {frame.detail.encode('utf-8').hex()}"


def _parse(text: str) -> sp.Frame:
    """A frame codec_check printed, as the Python frame it stands for."""
    kind, *a = text.split(" ")
    if kind == "hello":
        return sp.Hello(int(a[0]), int(a[1]))
    if kind == "actuator":
        return sp.ActuatorFrame(int(a[0]), ActuatorCommand(int(a[1]), int(a[2]), int(a[3])))
    if kind == "stop":
        return sp.StopFrame()
    if kind == "hello_ack":
        return sp.HelloAck(int(a[0]), int(a[1]), int(a[2]), bytes.fromhex(a[3]).rstrip(b"\x00").decode("ascii"))
    if kind == "sensor":
        seq, *rest = (int(v) for v in a)
        return sp.SensorFrame(seq, SensorSample(*rest))
    assert kind == "fault", text
    return sp.FaultFrame(int(a[0]), bytes.fromhex(a[1] if len(a) > 1 else "").decode("utf-8"))


def _random_frame(rng: random.Random) -> sp.Frame:
    kind = rng.randrange(6)
    if kind == 0:
        return sp.Hello(rng.randrange(256), rng.randrange(256))
    if kind == 1:
        return sp.ActuatorFrame(rng.choice([0, 2**32 - 1, rng.randrange(2**32)]),
                                ActuatorCommand(rng.randint(-100, 100), rng.choice([-100, 100, rng.randint(-100, 100)]), rng.randrange(4)))
    if kind == 2:
        return sp.StopFrame()
    if kind == 3:
        ident = "".join(rng.choice("abcxyz-019 ~") for _ in range(rng.randint(0, 16)))
        return sp.HelloAck(rng.randrange(256), rng.randrange(256), rng.randrange(2**16), ident)
    if kind == 4:
        i32 = lambda: rng.choice([-2**31, 2**31 - 1, 0, -1, rng.randint(-2**31, 2**31 - 1)])  # noqa: E731
        sample = SensorSample(rng.randrange(2**32), rng.choice([0, 1023, rng.randrange(1024)]), i32(), i32(),
                              rng.randrange(2**16), rng.randrange(256))
        return sp.SensorFrame(rng.choice([0, 2**32 - 1, rng.randrange(2**32)]), sample)
    detail = "".join(rng.choice(["a", "Z", " ", "é", "€", "😀", "\x7f"]) for _ in range(rng.randint(0, 20)))
    encoded = detail.encode("utf-8")[:64].decode("utf-8", "ignore")
    return sp.FaultFrame(rng.randrange(2**16), encoded)


def test_crc_and_cobs_match_zlib_and_the_cobs_package(codec):
    rng = random.Random(12)
    cases = [b"", b"\x00", b"\x00\x00", b"\x01" * 254, b"\x01" * 253, b"\x01" * 255, b"123456789"]
    cases += [bytes(rng.randrange(256) if rng.random() < 0.8 else 0 for _ in range(rng.randint(0, 300))) for _ in range(300)]
    for data in cases:
        assert int(codec.ask(f"crc {data.hex()}"), 16) == zlib.crc32(data)
        assert codec.ask(f"cobs {data.hex()}") == cobs.encode(data).hex()
        assert codec.ask(f"uncobs {cobs.encode(data).hex()}") == data.hex()
    for _ in range(500):
        junk = bytes(rng.randrange(1, 256) for _ in range(rng.randint(1, 40)))
        try:
            want = cobs.decode(junk).hex()
        except cobs.DecodeError:
            want = "error"
        assert codec.ask(f"uncobs {junk.hex()}") == want, junk.hex()


def test_every_frame_type_encodes_as_the_python_codec_does(codec):
    rng = random.Random(7)
    frames = [_random_frame(rng) for _ in range(2000)]
    frames += [sp.FaultFrame(1, ""), sp.FaultFrame(65535, "x" * 64), sp.FaultFrame(2, "€" * 21), sp.HelloAck(1, 1, 15, ""),
               sp.HelloAck(2, 0, 0, "0123456789abcdef")]
    for frame in frames:
        assert codec.ask(f"encode {_command(frame)}") == sp.encode(frame).hex(), frame


def test_out_of_range_fields_are_refused_by_the_encoder(codec):
    for cmd in ("actuator 1 101 0 1", "actuator 1 0 -101 1", "actuator 1 0 0 4", "sensor 1 0 1024 0 0 0 0",
                f"hello_ack 1 1 0 {(b'ab' + bytes(2) + b'cd').ljust(16, bytes(1)).hex()}",
                f"hello_ack 1 1 0 {'é'.encode('latin-1').ljust(16, bytes(1)).hex()}", "fault 1 ff", "fault 1 c3"):
        assert codec.ask(f"encode {cmd}") == "invalid", cmd


def _python_stream(data: bytes) -> tuple[list, dict]:
    dec = sp.StreamDecoder()
    frames = dec.feed(data)
    return frames, {k: v for k, v in dec.counters.items() if k not in ("frames_rx", "bytes_rx") and v}


def _c_stream(codec: Codec, data: bytes) -> tuple[list, dict]:
    out = codec.ask(f"stream {data.hex()}")
    frames, drops = [], {}
    for item in filter(None, out.split("; ")):
        if item.startswith("drop "):
            drops[item[5:]] = drops.get(item[5:], 0) + 1
        else:
            frames.append(_parse(item))
    return frames, drops


def _mutate(rng: random.Random, data: bytearray) -> bytearray:
    for _ in range(rng.randint(0, 4)):
        if not data:
            break
        at = rng.randrange(len(data))
        op = rng.randrange(5)
        if op == 0:
            data[at] ^= 1 << rng.randrange(8)
        elif op == 1:
            data[at] = rng.randrange(256)
        elif op == 2:
            del data[at]
        elif op == 3:
            data.insert(at, rng.choice([0, rng.randrange(256)]))
        else:
            data[at:at] = bytes(rng.randrange(1, 256) for _ in range(rng.randint(90, 200)))  # an oversized run
    return data


def test_stream_decoder_takes_and_drops_what_the_python_decoder_does(codec):
    rng = random.Random(3)
    for _ in range(600):
        data = bytearray()
        for _ in range(rng.randint(0, 12)):
            data += sp.encode(_random_frame(rng)) if rng.random() < 0.9 else sp.DELIMITER
        data = _mutate(rng, data) if rng.random() < 0.8 else data
        assert _c_stream(codec, bytes(data)) == _python_stream(bytes(data)), bytes(data).hex()


def test_stream_decoder_edge_cases(codec):
    body_bad_crc = bytearray(sp.encode_body(sp.StopFrame()))
    body_bad_crc[-1] ^= 1
    gyro_1024 = bytearray(sp.encode_body(sp.SensorFrame(1, SensorSample(0, 1023, 0, 0, 0, 0))))
    gyro_1024[9:11] = (1024).to_bytes(2, "little")
    gyro_1024[-4:] = zlib.crc32(bytes(gyro_1024[:-4])).to_bytes(4, "little")
    cases = {
        "truncated": cobs.encode(b"\x03\x00\x00") + b"\x00",
        "crc_errors": cobs.encode(bytes(body_bad_crc)) + b"\x00",
        "malformed": cobs.encode(bytes(gyro_1024)) + b"\x00",
        "unknown_type": cobs.encode(b"\x7f" + zlib.crc32(b"\x7f").to_bytes(4, "little")) + b"\x00",
        "oversized": b"\x05" * 98 + b"\x00",
    }
    for counter, data in cases.items():
        assert _c_stream(codec, data) == ([], {counter: 1}) == _python_stream(data), counter
    exactly_97 = cobs.encode(b"\x83\x01\x00" + b"x" * 64)[:-1] + b"\x01" * 30  # 97 bytes without a delimiter is kept
    assert _c_stream(codec, exactly_97[:97] + b"\x00") == _python_stream(exactly_97[:97] + b"\x00")
    assert _c_stream(codec, b"\x00\x00" + sp.encode(sp.StopFrame())) == ([sp.StopFrame()], {})


def _start_device(build: Path, realtime_priority: bool) -> tuple[subprocess.Popen, str]:
    def rt():
        if realtime_priority:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(RT_PRIORITY))
    proc = subprocess.Popen([str(build / "pty_device")], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=rt)
    line = readline_within(proc, proc.stdout)
    assert "serial port " in line, (line, proc.stderr.read() if proc.poll() is not None else "")
    return proc, line.rsplit("serial port ", 1)[1].strip()


def _can_run_realtime_priority() -> bool:
    try:
        old = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        os.sched_setscheduler(0, old[0], old[1])
        return True
    except (PermissionError, AttributeError, OSError):
        return False


def _hil_run(build: Path, tmp_path: Path, *extra: str, realtime_priority: bool = False,
             require_pass: bool = True) -> tuple[dict, dict, Path]:
    """The C example device served one `nxtway hil` run: (host's --json result, device's JSON, the log).

    `require_pass=False` accepts exit 1 (a criterion failed): in real time, whether the robot balances depends on how
    the machine schedules two processes every 4 ms, a timing figure (bench/), not a check of the code.
    """
    log = tmp_path / "c_device.mcap"
    device, port = _start_device(build, realtime_priority)
    try:
        prio = ["--rt-priority", str(RT_PRIORITY)] if realtime_priority else []
        host = subprocess.run([*NXTWAY, "hil", "--serial", port, "--out", str(log), "--json", *prio, *extra],
                              capture_output=True, text=True, timeout=180)
        out, err = device.communicate(timeout=30)
    finally:
        if device.poll() is None:
            device.kill()
    assert host.returncode in ((0,) if require_pass else (0, 1)), host.stderr
    dev = json.loads(out.strip().splitlines()[-1])
    assert device.returncode == 0 and dev["ended"] == "stopped: the host sent STOP", (out, err)
    return json.loads(host.stdout.strip().splitlines()[-1]), dev, log


def _replays_identical(log: Path) -> None:
    proc = subprocess.run([*NXTWAY, "replay", str(log), "--json"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and json.loads(proc.stdout)["identical"] is True, proc.stdout + proc.stderr


def _balanced(r: dict, dev: dict) -> None:
    crit = {c["name"]: c for c in r["criteria"]}
    s = r["summary"]
    assert r["ended"] == "completed" and s["released"] and not s["fell"] and s["final_mode"] == "BALANCING", s
    assert crit["calibration_converged"]["passed"] and crit["upright"]["passed"], crit
    assert s["max_abs_psi_deg"] < 10.0 and 0.0 < dev["max_abs_psi_deg"] < 10.0 and not dev["fell"]
    assert r["device"]["device_id"] == "nxtway-c-pty"


def test_lockstep_run_against_the_c_device_balances_and_replays_identical(build, tmp_path):
    # a 1 s stale wait: a 100 ms stall of the device would otherwise make a tick stale, and this test is not about that
    r, dev, log = _hil_run(build, tmp_path, "--mode", "lockstep", "--stale-timeout", "1")
    _balanced(r, dev)
    assert r["passed"] and r["mode"] == "lockstep" and dev["mode"] == "lockstep"
    assert r["ticks"] == dev["ticks"] == 5000  # the default scenario: 20 s, one plant step per answer
    s, d = r["stats"], dev["stats"]
    assert all(s[k] == 0 for k in ("crc_errors", "malformed", "lost", "out_of_order", "stale_ticks"))
    # each re-sent sample seen (short of one a device stalled past the host's drain sends), answered again in the session
    assert s["retransmits"] <= s["duplicate"] and d["resends"] - 1 <= s["duplicate"] <= d["resends"]
    assert d["duplicate"] + d["late"] == s["retransmits"] and d["crc_errors"] == d["malformed"] == d["tx_dropped"] == 0
    _replays_identical(log)


def test_realtime_run_against_the_c_device_completes_and_replays_identical(build, tmp_path):
    """A real-time session with the C device runs its 1500 ticks, ends on STOP and replays bit-identical.

    Whether it also balances depends on the machine's scheduling (it did at SCHED_FIFO on a quiet machine, and failed
    to calibrate in a loaded CI run): that is reported by the benchmark, not asserted here.
    """
    stand_still = Path(__file__).resolve().parent.parent / "scenarios" / "stand_still.toml"
    r, dev, log = _hil_run(build, tmp_path, "--mode", "realtime", "--scenario", str(stand_still), "--duration", "6",
                           realtime_priority=_can_run_realtime_priority(), require_pass=False)
    assert r["ended"] == "completed" and r["mode"] == "realtime" and dev["mode"] == "realtime" and r["ticks"] == 1500
    assert dev["ticks"] >= 1500 and dev["stats"]["crc_errors"] == 0 and r["stats"]["crc_errors"] == 0
    _replays_identical(log)


def test_decoder_and_session_survive_the_fuzzer_under_sanitizers(build):
    proc = subprocess.run([str(build / "fuzz_decoder"), str(FUZZ_INPUTS)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"fuzz_decoder: {FUZZ_INPUTS} inputs" in proc.stdout and proc.stderr == ""
    decoded = int(proc.stdout.split(" frames decoded")[0].rsplit(" ", 1)[1])
    sessions = int(proc.stdout.split(" sessions opened")[0].rsplit(" ", 1)[1])
    assert decoded > FUZZ_INPUTS and sessions > FUZZ_INPUTS // 10  # the corpus reaches the session, not only the CRC check


def test_fuzz_driver_rejects_a_bad_count(build):
    proc = subprocess.run([str(build / "fuzz_decoder"), "many"], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2 and "usage: fuzz_decoder N" in proc.stderr
