"""The C firmware (firmware_c/) against firmware_py, tolerance zero.

- Every scenario (scenarios/ and scenarios/expected_fail/) through `sim.sil.run_scenario` with each implementation:
  byte-identical /firmware/output and /firmware/mode payloads, the same range report; each log replays identical
  with the other implementation. `nxtway sil --firmware c` says what `--firmware py` says; `nxtway hil --firmware c`
  against the device emulator logs the SIL run's mode events and its log replays identical with either firmware.
- Generated sensor/command streams (hypothesis) and hand-made corners, with a jittery clock and other configs: the same
  TickRecord on every tick (timing, actuator, state, events with their reasons) and the same reports at the end; the
  corners do reach every event the C code can report, saturations and int64's end of the accumulators.
- The C sources: warning-free under -std=c99 -Wall -Wextra -Wconversion -Wshadow -pedantic -Werror (gcc, and clang if
  installed), integers only, nothing from libc beyond stdint/stdbool/string, clang's static analyzer silent; a host
  driver built under -fsanitize=undefined,address (with clang also -fsanitize=implicit-conversion), with gcc and with
  clang, runs the corner and generated streams with the same outputs as firmware_py.

The extension is built on first use into the cache (firmware_c/build.py: a checkout has no module built at install;
tests/test_firmware_c_install.py checks that build); the sanitizer drivers into a temporary directory.
"""

from __future__ import annotations

import dataclasses
import glob
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.errors import NxtwayError
from core.records import DriveCommand, Mode, SensorSample
from firmware_py.config import FirmwareConfig
from firmware_py.firmware import Firmware
from firmware_py.gains import FixedGains
from logs.reader import LogReader
from sim.replay import replay_log
from sim.run import FIRMWARES, make_firmware
from sim.scenario import load_scenario
from sim.sil import run_scenario

pytest.importorskip("cffi", reason="the C firmware needs cffi (pip install '.[test]')")

from firmware_streams import FAST_CONFIG, calm, configs, segment  # noqa: E402
from firmware_streams import expand as expand_segments  # noqa: E402

from firmware_c import build as c_build  # noqa: E402
from firmware_c.firmware import EVENT_REASONS, CFirmware  # noqa: E402

pytestmark = [pytest.mark.e2e, pytest.mark.twins]

ROOT = Path(__file__).resolve().parent.parent
FIRMWARE_C = ROOT / "firmware_c"
C_SOURCES = [FIRMWARE_C / "src" / "nxf_firmware.c"]
SCENARIOS = sorted(glob.glob(str(ROOT / "scenarios" / "*.toml")) + glob.glob(str(ROOT / "scenarios" / "expected_fail" / "*.toml")))
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Wconversion", "-Wshadow", "-pedantic", "-Werror"]
SANITIZE = ["-fsanitize=undefined,address", "-fno-sanitize-recover=all", "-g", "-O1"]
# clang's further check: an implicit integer conversion that changes the value (truncation, sign change) stops the driver too
CLANG_SANITIZE = ["-fsanitize=implicit-conversion"]
# the host compilers the sources are held to: gcc (required: the cffi build needs a compiler), clang where installed
COMPILERS = ["gcc", pytest.param("clang", marks=pytest.mark.skipif(not shutil.which("clang"), reason="clang not installed (Debian: clang)"))]
COMPARED_TOPICS = ["/firmware/output", "/firmware/mode"]
I64_MAX = 2**63 - 1


# ---------------------------------------------------------------------------------------------- scenarios, logged and replayed


@pytest.fixture(scope="module")
def scenario_logs(tmp_path_factory) -> dict[str, dict[str, Path]]:
    """{scenario stem: {"py": log, "c": log}}, each scenario run once per implementation by the SIL runner."""
    out = tmp_path_factory.mktemp("sil")
    logs: dict[str, dict[str, Path]] = {}
    for path in SCENARIOS:
        stem = Path(path).parent.name + "." + Path(path).stem if "expected_fail" in path else Path(path).stem
        scenario = load_scenario(path)
        logs[stem] = {}
        for impl in ("py", "c"):
            log = out / f"{stem}.{impl}.mcap"
            run_scenario(scenario, log, implementation=impl)
            logs[stem][impl] = log
    return logs


def _payloads(log: Path) -> tuple[list, dict, dict]:
    with LogReader(log) as r:
        msgs = [(topic, log_ns, pub_ns, bytes(payload)) for topic, log_ns, pub_ns, payload in r.raw_messages(COMPARED_TOPICS)]
        meta = r.metadata()
    return msgs, meta["nxtway.range_report"], meta["nxtway.run"]


def test_every_scenario_logs_identical_outputs_and_ranges_with_either_firmware(scenario_logs) -> None:
    assert len(scenario_logs) == len(SCENARIOS) >= 14
    for stem, logs in scenario_logs.items():
        py_msgs, py_ranges, py_run = _payloads(logs["py"])
        c_msgs, c_ranges, c_run = _payloads(logs["c"])
        assert py_run["firmware_implementation"] == "py" and c_run["firmware_implementation"] == "c", stem
        assert c_run["firmware_version"] == py_run["firmware_version"], stem
        assert len(c_msgs) == len(py_msgs) > 0, stem
        for a, b in zip(py_msgs, c_msgs):
            assert a == b, f"{stem}: first differing message: py {a!r}, c {b!r}"
        assert c_ranges == py_ranges, stem
    # the scenarios reach the mode machine's corners (with both, as the payloads are identical)
    topics = {t for logs in scenario_logs.values() for t, *_ in _payloads(logs["c"])[0]}
    assert topics == set(COMPARED_TOPICS)


def test_a_log_of_either_firmware_replays_identical_with_the_other(scenario_logs, tmp_path) -> None:
    for stem, logs in scenario_logs.items():
        for recorded, other in (("py", "c"), ("c", "py")):
            out = tmp_path / f"{stem}.{recorded}-by-{other}.mcap"
            report = replay_log(logs[recorded], out=out, implementation=other)
            assert report.identical and report.diverged_ticks == 0, (stem, recorded, other, report.first_divergence)
            with LogReader(out) as r:
                assert r.metadata()["nxtway.run"]["firmware_implementation"] == other
            assert _payloads(out)[0] == _payloads(logs[recorded])[0], (stem, recorded, other)


def test_the_run_layer_names_the_c_firmware_and_says_why_it_cannot_be_had(monkeypatch) -> None:
    assert isinstance(make_firmware(FirmwareConfig(), "c"), CFirmware)
    assert "c" in FIRMWARES

    def no_compiler(directory=None):
        raise c_build.BuildError("compiling nxf_firmware.c failed: gcc not found")

    monkeypatch.setattr(c_build, "load", no_compiler)
    monkeypatch.setattr("firmware_c.firmware.load", no_compiler)
    with pytest.raises(NxtwayError, match=r"^the C firmware was not built: compiling nxf_firmware.c failed: gcc not found$"):
        make_firmware(FirmwareConfig(), "c")


def test_the_nxtway_command_runs_the_c_firmware(tmp_path) -> None:
    """`nxtway sil --firmware c` (a 2 s run of the demo: its criteria fail, exit 1) says what `--firmware py` says."""
    said = {}
    for impl in ("py", "c"):
        log = tmp_path / f"sil_{impl}.mcap"
        res = subprocess.run([sys.executable, "-m", "nxtway.cli", "sil", "--firmware", impl, "--duration", "2", "--out", str(log)],
                             capture_output=True, text=True, timeout=300, cwd=ROOT)
        assert res.returncode in (0, 1) and res.stderr == "", res.stderr
        said[impl] = (res.returncode, re.sub(r"simulated in .*? real time\)", "", res.stdout.replace(str(log), "LOG")))
        with LogReader(log) as r:
            assert r.metadata()["nxtway.run"]["firmware_implementation"] == impl
    assert said["c"] == said["py"]


def test_over_hil_the_c_firmware_reacts_as_in_sil_and_its_log_replays_identical_with_firmware_py(scenario_logs, tmp_path) -> None:
    """`nxtway hil --firmware c` against `nxtway device --scenario` behind a pty (the device faults scenario): the mode
    payloads of the SIL runs, and the log replays identical with either firmware."""
    from hil_testing.harness import bridge_result, start_bridge, start_device

    scenario = ROOT / "scenarios" / "device_faults.toml"
    out = tmp_path / "hil_c.mcap"
    device = start_device("--scenario", str(scenario))
    rc, result, err = bridge_result(start_bridge(device.port, "--scenario", str(scenario), "--out", str(out), "--stale-timeout", "1",
                                                 "--firmware", "c"), timeout_s=300)
    drc, _ = device.result(timeout_s=60)
    assert rc == 0 and result["ended"] == "completed" and drc == 0, err
    with LogReader(out) as r:
        assert r.metadata()["nxtway.run"]["firmware_implementation"] == "c"
        hil_modes = [bytes(p) for topic, _, _, p in r.raw_messages(["/firmware/mode"])]
    with LogReader(scenario_logs["device_faults"]["py"]) as r:
        sil_modes = [bytes(p) for topic, _, _, p in r.raw_messages(["/firmware/mode"])]
    assert hil_modes == sil_modes and len(hil_modes) > 10
    for impl in ("py", "c"):
        report = replay_log(out, implementation=impl)
        assert report.identical and report.ticks > 7000, (impl, report.first_divergence)


# ---------------------------------------------------------------------------------------------- lockstep streams


class StreamHal:
    """Recorded-style samples and commands one pair per tick, and a jittery clock (some task times beyond their deadline)."""

    def __init__(self, sensors: np.ndarray, commands: np.ndarray, clock_seed: int = 0):
        self.sensors = [SensorSample(*map(int, row)) for row in sensors]
        self.commands = [DriveCommand(*map(int, row)) for row in commands]
        self.i = 0
        self._t = 1_000_000
        self._calls = 0
        self._seed = clock_seed
        self.written = []

    def read_sensors(self) -> SensorSample:
        return self.sensors[self.i]

    def read_command(self) -> DriveCommand:
        return self.commands[self.i]

    def write_actuators(self, command) -> None:
        self.written.append(command)
        self.i += 1

    def now_us(self) -> int:
        self._calls += 1
        if self._seed:
            self._t += (self._calls * 7919 + self._seed) % 4500 + (4000 if self._calls % 97 == 0 else 0)
        return self._t


def _reports(fw) -> dict:
    return {"range": fw.range_report(), "calibration": fw.calibration_report(), "link": fw.link_report(), "mode": fw.mode,
            "offset": fw.offset_q20, "drift": fw.drift_q50}


def lockstep(config: FirmwareConfig, sensors: np.ndarray, commands: np.ndarray, clock_seed: int = 0, pokes: dict | None = None,
             codes: set | None = None) -> tuple[list, Firmware]:
    """Both firmwares on the same stream, tick by tick: every TickRecord and the final reports identical; (records, firmware_py's firmware).

    `pokes` {tick: {"e_q32": v, "theta_ref_q32": v, "psi_q24": v}} overwrites state in both before that tick;
    `codes` collects the C event codes seen.
    """
    py, c = Firmware(config), CFirmware(config)
    hal_py, hal_c = StreamHal(sensors, commands, clock_seed), StreamHal(sensors, commands, clock_seed)
    records = []
    for t in range(len(sensors)):
        for name, value in (pokes or {}).get(t, {}).items():
            setattr(py.core, name, value)
            setattr(c._fw, name, value)
        rp, rc = py.tick(hal_py), c.tick(hal_c)
        assert rc == rp, f"tick {t}:\n py {rp}\n  c {rc}"
        if codes is not None and c._fw.n_events:
            codes.update(e.code for e in c._fw.events[0:c._fw.n_events])
        records.append(rp)
    assert hal_c.written == hal_py.written
    assert _reports(c) == _reports(py)
    return records, py


def expand(segments, seed: int, start_enc: tuple[int, int] = (0, 0)) -> tuple[np.ndarray, np.ndarray]:
    """The segments' streams, the sample clock stepping 4 ms a tick."""
    return expand_segments(segments, seed, start_enc, period_us=4000)


member = st.tuples(configs, st.lists(segment, min_size=1, max_size=12), st.integers(0, 2**32 - 1), st.integers(0, 60),
                   st.sampled_from([(0, 0), (2**31 - 5, -(2**31) + 5)]), st.sampled_from([0, 1, 12345]))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(member)
def test_generated_streams_give_identical_records_on_every_tick(case) -> None:
    config, segments, seed, calm_ticks, enc0, clock_seed = case
    sensors, commands = expand(calm(calm_ticks) + segments, seed, enc0)
    lockstep(config, sensors, commands, clock_seed)


# ---------------------------------------------------------------------------------------------- corners, made sure of

FAST = FirmwareConfig(**FAST_CONFIG)
STILL = calm(40)
CORNERS: dict[str, tuple[FirmwareConfig, list, dict]] = {
    # balancing, then the encoders jump by 2^31 - 1 each tick: motor angles, theta, theta_dot, lpf and the demand saturate; the
    # saturated demand is a fall
    "encoder jumps": (FAST, STILL + [(200, 600, 0, 2**31 - 1, 2**31 - 1, 7500, 0, 0, 0, 0)], {}),
    # the gyro pinned at 1023 then 0 with full commands: the pitch runs away, a fall; the watch sees no stillness
    "gyro rails": (dataclasses.replace(FAST, fall_saturation_s=1.0),
                   STILL + [(60, 1023, 0, 0, 0, 7500, 0, 100, 100, 0), (200, 0, 0, 0, 0, 7500, 0, -100, -100, 0)], {}),
    # a stuck gyro after a fall: still, a rest pitch; a rotation and stillness again: stood up, calibrating, balancing
    "stand up": (FAST, STILL + [(60, 1023, 0, 0, 0, 7500, 0, 0, 0, 0), (20, 600, 0, 0, 0, 7500, 0, 0, 0, 0),
                                (60, 900, 0, 0, 0, 7500, 0, 0, 0, 0), (100, 600, 0, 0, 0, 7500, 0, 0, 0, 0)], {}),
    # the battery at and beyond its clamps, then below the cutoff until STOPPED
    "battery cutoff": (dataclasses.replace(FAST, battery_filter_tau_s=0.1),
                       STILL + [(30, 600, 0, 1, 1, 0, 0, 50, 0, 0), (30, 600, 0, 1, 1, 65535, 0, 50, 0, 0), (700, 600, 1, 1, 1, 5000, 0, 50, 0, 0)],
                       {}),
    # a gyro fault, then an encoder fault, each lasting past SENSOR_FAULT_MAX_TICKS while balancing: motors off, the watch later
    "fault stops": (FAST, STILL + [(8, 600, 1, 1, 1, 7500, 1, 30, 0, 0), (520, 600, 0, 0, 0, 7500, 0, 0, 0, 0), (40, 900, 0, 0, 0, 7500, 0, 0, 0, 0),
                                   (60, 600, 0, 0, 0, 7500, 0, 0, 0, 0), (8, 600, 1, 1, 1, 7500, 2, 30, 0, 0)], {}),
    # BATTERY_LOW: reported, a short episode clears; a long one: standstill, then STOPPED
    "battery low": (FAST, STILL + [(100, 600, 1, 1, 1, 7500, 4, 50, 0, 0), (300, 600, 1, 1, 1, 7500, 0, 50, 0, 0),
                                   (1400, 600, 1, 1, 1, 7500, 4, 50, 0, 0)], {}),
    # link-stale runs short and long, status bits of every kind, a fault stop and the stand-up watch, a stop request
    "status": (FAST, STILL + [(3, 600, 1, 1, 1, 7500, 16, 0, 0, 0), (10, 600, 1, 1, 1, 7500, 0, 0, 0, 0), (40, 600, 1, 1, 1, 7500, 16, 0, 0, 0),
                              (30, 600, 0, 0, 0, 7500, 0, 0, 0, 0), (10, 600, 1, 5, 5, 7500, 8, 100, 0, 0), (10, 600, 1, 5, 5, 7500, 0, 0, 0, 0),
                              (3, 600, 1, 5, 5, 7500, 2, 0, 0, 0), (8, 600, 1, 5, 5, 7500, 1, 0, 0, 0), (600, 600, 1, 0, 0, 7500, 0, 0, 0, 0),
                              (5, 600, 1, 0, 0, 7500, 16, 0, 0, 0), (5, 600, 1, 0, 0, 7500, 0, 0, 0, 0),
                              (5, 600, 1, 0, 0, 7500, 0, 0, 0, 1)], {}),
    # a short stale episode while balancing, the pitch estimate beyond fall_psi set during it (no input can do that: the
    # pitch is checked every balancing tick and a stale tick integrates nothing): the fall after a stale link
    "stale, pitch beyond": (FAST, STILL + [(20, 600, 0, 0, 0, 7500, 0, 0, 0, 0), (2, 600, 0, 0, 0, 7500, 16, 0, 0, 0),
                                           (20, 600, 0, 0, 0, 7500, 0, 0, 0, 0)], {62: {"psi_q24": 2**31 - 1}}),
    # the two int64 accumulators put at int64's ends while balancing: e and theta_ref saturate exactly as unbounded ints do
    "int64 top": (FAST, STILL + [(60, 600, 0, 1, 1, 7500, 0, 100, 0, 0)], {45: {"e_q32": I64_MAX - 5, "theta_ref_q32": I64_MAX - 5}}),
    "int64 bottom": (FAST, STILL + [(60, 600, 0, -1, -1, 7500, 0, -100, 0, 0)], {45: {"e_q32": -I64_MAX, "theta_ref_q32": -I64_MAX}}),
}


def test_corners_are_identical_and_reach_every_event_saturations_and_int64s_ends() -> None:
    codes: set[int] = set()
    reports = {}
    for name, (config, segments, pokes) in CORNERS.items():
        sensors, commands = expand(segments, 1)
        records, fw = lockstep(config, sensors, commands, clock_seed=7, pokes=pokes, codes=codes)
        reports[name] = (fw.range_report(), records)
    assert codes == set(EVENT_REASONS), f"event codes never reached: {sorted(set(EVENT_REASONS) - codes)}"
    saturated = {n for n, v in reports["encoder jumps"][0].items() if v["saturations"]}
    assert {"motor_l_deg", "theta_q16", "u_q16"} <= saturated
    for name, end in (("int64 top", I64_MAX), ("int64 bottom", -I64_MAX - 1)):
        for var in ("e_q32", "theta_ref_q32"):
            r = reports[name][0][var]
            assert r["saturations"] >= 1 and end in (r["min"], r["max"]), (name, var, r)
    assert any(r.timing.overruns for r in reports["status"][1])  # the jittery clock made overruns, counted alike
    assert reports["battery low"][1][-1].actuator.mode == int(Mode.STOPPED)
    assert reports["battery cutoff"][1][-1].actuator.mode == int(Mode.STOPPED)
    assert [e.reason.split(" reported for")[0] for r in reports["fault stops"][1] for e in r.events if "SENSOR_FAULT_MAX" in e.reason] == \
        ["GYRO_FAULT", "ENCODER_FAULT"]


# ---------------------------------------------------------------------------------------------- the C sources


@pytest.mark.parametrize("cc", COMPILERS)
def test_the_c_sources_build_warning_free_under_strict_flags(cc, tmp_path) -> None:
    assert shutil.which(cc), f"{cc} not found"
    for src in [*C_SOURCES, FIRMWARE_C / "test" / "stream_driver.c"]:
        for opt in ("-O0", "-O2", "-Os"):
            proc = subprocess.run([cc, *STRICT, opt, f"-I{FIRMWARE_C / 'include'}", "-c", str(src), "-o", str(tmp_path / "x.o")],
                                  capture_output=True, text=True, timeout=120)
            assert proc.returncode == 0 and proc.stderr == "", f"{cc} {opt} {src.name}:\n{proc.stderr}"


def test_the_c_firmware_implements_firmware_pys_version() -> None:
    """NXF_VERSION (what the C code implements) is FIRMWARE_VERSION, which the logs of both record and replay checks."""
    from firmware_py.config import FIRMWARE_VERSION

    header = (FIRMWARE_C / "include" / "nxf_firmware.h").read_text()
    assert re.search(r'#define NXF_VERSION "([^"]+)"', header).group(1) == FIRMWARE_VERSION


def _code_of(path: Path) -> tuple[str, set[str]]:
    """The source without comments and string literals, and the headers it includes."""
    text = re.sub(r"/\*.*?\*/", " ", path.read_text(), flags=re.S)
    includes = set(re.findall(r"#include\s+[<\"]([^>\"]+)[>\"]", text))
    return re.sub(r'"(\\.|[^"\\])*"', '""', text), includes


def test_the_firmware_source_is_integers_only_without_heap_or_libc() -> None:
    for path in [*C_SOURCES, FIRMWARE_C / "include" / "nxf_firmware.h", FIRMWARE_C / "src" / "nxf_arith.h"]:
        code, includes = _code_of(path)
        assert not re.search(r"\b(float|double|long\s+double)\b", code), path.name
        assert not re.search(r"\b(malloc|calloc|realloc|free|printf|abort|exit)\b", code), path.name
        assert not re.search(r"\b(int|long|short|unsigned)\b(?!\w)", re.sub(r"\b(u?int(8|16|32|64)_t)\b", "", code)), \
            f"{path.name}: plain C integer types (use the exact-width ones)"
        assert includes <= {"stdint.h", "stdbool.h", "string.h", "nxf_firmware.h", "nxf_arith.h"}, (path.name, includes)


ARM_GCC = "arm-none-eabi-gcc"
NXT_FLAGS = ["-mcpu=arm7tdmi", "-mthumb", "-Os", "-ffunction-sections", "-fdata-sections"]
# a floating-point helper of libgcc (soft float): __aeabi_f*/__aeabi_d*, conversions like __aeabi_i2d, __addsf3, __floatsidf ...
FLOAT_HELPER = re.compile(r"^__aeabi_(f|d|u?[il]2[fd]$)|^__\w*[sd]f[23]$|^__(float|fix|extend|trunc)\w*[sd]f")


def _arm_links() -> bool:
    if not shutil.which(ARM_GCC):
        return False
    probe = subprocess.run([ARM_GCC, "-print-file-name=libc_nano.a"], capture_output=True, text=True)
    return probe.returncode == 0 and Path(probe.stdout.strip()).is_file()


@pytest.mark.skipif(not _arm_links(), reason="no arm-none-eabi-gcc with newlib (Debian: gcc-arm-none-eabi libnewlib-arm-none-eabi)")
def test_for_the_nxts_processor_the_image_uses_no_floating_point_helper(tmp_path) -> None:
    """ARM7TDMI Thumb -Os, warning-free under the strict flags; the firmware object needs only integer helpers and
    memcpy/memset, and a linked image around it (test/arm_image.c, newlib nano) has no soft-float routine."""
    inc = f"-I{FIRMWARE_C / 'include'}"
    obj, elf = tmp_path / "nxf.o", tmp_path / "nxf.elf"
    for args in (["-c", str(C_SOURCES[0]), "-o", str(obj)],
                 ["--specs=nano.specs", "--specs=nosys.specs", "-Wl,--gc-sections", str(C_SOURCES[0]), str(FIRMWARE_C / "test" / "arm_image.c"),
                  "-o", str(elf)]):
        proc = subprocess.run([ARM_GCC, *STRICT, *NXT_FLAGS, inc, *args], capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    nm = ARM_GCC.replace("gcc", "nm")
    undefined = set(subprocess.run([nm, "-u", str(obj)], capture_output=True, text=True, check=True).stdout.split()) - {"U"}
    assert undefined <= {"__aeabi_ldivmod", "__aeabi_lmul", "__aeabi_uldivmod", "__aeabi_llsl", "__aeabi_llsr", "__aeabi_lasr",
                         "__aeabi_idiv", "__aeabi_idivmod", "__aeabi_uidiv", "__aeabi_uidivmod", "memcpy", "memset"}, undefined
    symbols = [line.split()[-1] for line in subprocess.run([nm, str(elf)], capture_output=True, text=True, check=True).stdout.splitlines()]
    assert "nxf_balance" in symbols
    floats = [name for name in symbols if FLOAT_HELPER.search(name)]
    assert not floats, f"floating-point helpers in the image: {floats}"
    size = ARM_GCC.replace("gcc", "size")
    text, data, bss = map(int, subprocess.run([size, str(obj)], capture_output=True, text=True, check=True).stdout.splitlines()[1].split()[:3])
    assert text < 16_384 and data == 0 and bss == 0, (text, data, bss)  # 7.8 kB of Thumb code, all state in the caller's struct


PIL = FIRMWARE_C / "test" / "pil"
QEMU = ["qemu-system-arm", "-M", "lm3s6965evb", "-nographic", "-monitor", "none", "-serial", "none",
        "-semihosting-config", "enable=on,target=native", "-icount", "shift=7"]
NXT_BUDGET_CYCLES = 192_000  # 4 ms at 48 MHz


def _sil_stream(path: Path, ticks: int) -> tuple[FirmwareConfig, np.ndarray, np.ndarray]:
    """A scenario's first `ticks` SIL inputs (plant and sensor models closed around firmware_py), as the driver takes them."""
    from sim.sil import SilHal
    from sim.world import CommandSchedule, World

    scenario = load_scenario(path)
    config = scenario.firmware
    fw, hal = Firmware(config), SilHal(World(scenario), CommandSchedule(scenario))
    recs = [fw.tick(hal) for _ in range(min(ticks, scenario.ticks))]
    return (config, np.array([r.sensor.values() for r in recs], dtype=np.int64), np.array([r.command.values() for r in recs], dtype=np.int64))


@pytest.mark.skipif(not (_arm_links() and shutil.which("qemu-system-arm")),
                    reason="needs arm-none-eabi-gcc with newlib and qemu-system-arm "
                           "(Debian: gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm)")
def test_processor_in_the_loop_on_an_emulated_cortex_m3_gives_firmware_pys_outputs(tmp_path) -> None:
    """The stream driver built for a Cortex-M3 (lm3s6965evb under QEMU, semihosting for its I/O, -icount so that SysTick
    counts instructions): the corners and a SIL-recorded drive give firmware_py's outputs line for line, and each tick's
    instructions stay far inside the NXT's budget."""
    elf = tmp_path / "pil.elf"
    proc = subprocess.run([ARM_GCC, *STRICT, "-mcpu=cortex-m3", "-mthumb", "-Os", "-DNXF_PIL_SYSTICK", f"-I{FIRMWARE_C / 'include'}",
                           "--specs=rdimon.specs", "-T", str(PIL / "cm3.ld"), str(PIL / "startup_cm3.c"), str(C_SOURCES[0]),
                           str(FIRMWARE_C / "test" / "stream_driver.c"), "-o", str(elf)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    cases = [(name, *case) for name, case in CORNERS.items()]
    cases.append(("drive_1m, SIL", *_sil_stream(ROOT / "scenarios" / "drive_1m.toml", 5000), {}))
    per_tick: dict[str, list[float]] = {}
    for name, config, *stream in cases:
        if len(stream) == 2:  # (segments, pokes): a corner
            segments, pokes = stream
            sensors, commands = expand(segments, 3)
        else:
            sensors, commands, pokes = stream
        script, expected = _driver_script(config, sensors, commands, pokes, clock_seed=11)
        run = subprocess.run([*QEMU, "-kernel", str(elf)], input=script, capture_output=True, text=True, timeout=600)
        assert run.returncode == 0, run.stderr
        lines = run.stdout.splitlines()
        k = lines[0].split()
        assert k[0] == "K"
        empty, nop1000 = int(k[1]), int(k[2])
        counts_per_instruction = (nop1000 - empty) / 1000
        assert 1.5 < counts_per_instruction < 1.7  # 128 ns per instruction (shift 7) on a 12.5 MHz SysTick
        per_tick[name] = [(int(line.split()[1]) - empty) / counts_per_instruction for line in lines if line.startswith("C ")]
        got = _driver_output_lines([line for line in lines[1:] if not line.startswith("C ")])
        assert got == expected, name
    everything = [x for v in per_tick.values() for x in v]
    drive = per_tick["drive_1m, SIL"]
    assert len(drive) == 5000 and max(everything) < NXT_BUDGET_CYCLES / 20, (sum(drive) / len(drive), max(everything))
    print(f"PIL instructions per tick (Cortex-M3 Thumb-2 -Os): drive_1m mean {sum(drive) / len(drive):.0f}, worst {max(drive):.0f}; "
          f"corners worst {max(everything):.0f}")


@pytest.mark.skipif(not shutil.which("cppcheck"), reason="cppcheck not installed (Debian: cppcheck)")
def test_cppcheck_finds_nothing() -> None:
    """cppcheck with every check on; unusedFunction off (the entry points are the library's API, called by its users)."""
    proc = subprocess.run(["cppcheck", "--enable=all", "--std=c99", "--error-exitcode=1", "--quiet", f"-I{FIRMWARE_C / 'include'}",
                           f"-I{FIRMWARE_C / 'src'}", "--suppress=missingIncludeSystem", "--suppress=unusedFunction",
                           *map(str, C_SOURCES), str(FIRMWARE_C / "test" / "stream_driver.c"), str(FIRMWARE_C / "test" / "arm_image.c")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and proc.stderr.strip() == "", proc.stderr


@pytest.mark.skipif(not shutil.which("clang"), reason="clang not installed (Debian: clang)")
def test_clangs_static_analyzer_finds_nothing(tmp_path) -> None:
    """clang --analyze (its default checkers: null dereferences, uninitialised reads, dead stores, ...) on the firmware and the driver."""
    for src in [*C_SOURCES, FIRMWARE_C / "test" / "stream_driver.c"]:
        proc = subprocess.run(["clang", "--analyze", "-std=c99", f"-I{FIRMWARE_C / 'include'}", str(src), "-o", str(tmp_path / "a.plist")],
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0 and proc.stderr == "", f"{src.name}:\n{proc.stderr}"


def _clang_has_sanitizer_runtime() -> bool:
    """Whether clang's AddressSanitizer runtime is installed (Debian ships it apart from clang, in libclang-rt-dev)."""
    runtime = Path(subprocess.run(["clang", "-print-runtime-dir"], capture_output=True, text=True, timeout=60).stdout.strip())
    return any(runtime.glob("libclang_rt.asan*.a"))


@pytest.fixture(scope="module", params=COMPILERS)
def sanitized_driver(request, tmp_path_factory) -> Path:
    """The stream driver under the sanitizers, built with each compiler (clang adds CLANG_SANITIZE)."""
    cc = request.param
    if cc == "clang" and not _clang_has_sanitizer_runtime():
        pytest.skip("clang's sanitizer runtime is not installed (Debian: libclang-rt-dev)")
    exe = tmp_path_factory.mktemp(f"asan_{cc}") / "stream_driver"
    extra = CLANG_SANITIZE if cc == "clang" else []
    proc = subprocess.run([cc, *STRICT, *SANITIZE, *extra, f"-I{FIRMWARE_C / 'include'}", *map(str, C_SOURCES),
                           str(FIRMWARE_C / "test" / "stream_driver.c"), "-o", str(exe)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    return exe


def _driver_script(config: FirmwareConfig, sensors: np.ndarray, commands: np.ndarray, pokes: dict, clock_seed: int) -> tuple[str, list[str]]:
    """The driver's input for a stream and the output lines firmware_py's run of it says the driver must print."""
    g = FixedGains.from_config(config)
    lines = ["G " + " ".join(str(getattr(g, n)) for n in g.__slots__)]
    expected = []
    fw = Firmware(config)
    hal = StreamHal(sensors, commands, clock_seed)
    for t in range(len(sensors)):
        p = pokes.get(t)
        if p:
            for k, v in p.items():
                setattr(fw.core, k, v)
            lines.append(f"A {fw.core.e_q32} {fw.core.theta_ref_q32} {fw.core.psi_q24}")
        rec = fw.tick(hal)
        s, c, tm = rec.sensor, rec.command, rec.timing
        lines.append(f"T {s.gyro_adc} {s.enc_l_deg} {s.enc_r_deg} {s.battery_mv} {s.status} {c.forward} {c.turn} {c.stop} "
                     f"{tm.balance_exec_us} {tm.supervisor_exec_us}")
        a = rec.actuator
        expected.append("O " + " ".join(map(str, (a.pwm_l, a.pwm_r, a.mode, tm.overruns, *rec.state.values()))))
        expected.extend(f"E {e.tick} {e.from_mode} {e.to_mode} {e.reason}" for e in rec.events)
    lines.append("R")
    expected.extend(f"S {v['min']} {v['max']} {v['saturations']}" for v in fw.range_report().values())
    return "\n".join(lines) + "\n", expected


def _driver_output(exe: Path, script: str) -> list[str]:
    proc = subprocess.run([str(exe)], input=script, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr[-3000:]
    return _driver_output_lines(proc.stdout.splitlines())


def _driver_output_lines(lines: list[str]) -> list[str]:
    """The driver's lines in firmware_py's terms: events with their reason texts, slots as the range report has them."""
    out = []
    for line in lines:
        f = line.split()
        if f[0] == "V":
            out.append(f"E {f[1]} {f[2]} {f[3]} {EVENT_REASONS[int(f[4])](int(f[5]), int(f[6]))}")
        elif f[0] == "S":
            seen = int(f[3]) <= int(f[4])
            out.append(f"S {f[3] if seen else None} {f[4] if seen else None} {f[5]}")
        else:
            out.append(line)
    return out


def test_under_the_sanitizers_the_c_firmware_runs_the_corners_as_firmware_py_does(sanitized_driver) -> None:
    rng = np.random.default_rng(5)
    cases = list(CORNERS.values())
    for k in range(6):  # and some generated streams of every kind of segment
        segs = [(int(rng.integers(1, 80)), int(rng.integers(0, 1024)), int(rng.choice([0, 1, 50])), int(rng.choice([0, 2**31 - 1, -7])),
                 int(rng.integers(-2000, 2000)), int(rng.choice([0, 5000, 7000, 65535])), int(rng.choice([0, 1, 2, 4, 8, 16, 31])),
                 int(rng.choice([-100, 0, 100])), int(rng.choice([-100, 0, 100])), int(rng.random() < 0.1)) for _ in range(12)]
        cases.append((dataclasses.replace(FAST, supervisor_period_ticks=[1, 3, 25][k % 3]), calm(30) + segs, {}))
    for config, segments, pokes in cases:
        sensors, commands = expand(segments, 3)
        script, expected = _driver_script(config, sensors, commands, pokes, clock_seed=11)
        got = _driver_output(sanitized_driver, script)
        assert len(got) == len(expected)
        for i, (a, b) in enumerate(zip(got, expected)):
            assert a == b, f"line {i}: C {a!r}, firmware_py {b!r}"


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                                                   HealthCheck.function_scoped_fixture])
@given(member)
def test_under_the_sanitizers_generated_streams_give_firmware_pys_outputs(sanitized_driver, case) -> None:
    config, segments, seed, calm_ticks, enc0, clock_seed = case
    sensors, commands = expand(calm(calm_ticks) + segments, seed, enc0)
    script, expected = _driver_script(config, sensors, commands, {}, clock_seed)
    assert _driver_output(sanitized_driver, script) == expected
