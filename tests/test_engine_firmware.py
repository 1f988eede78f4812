"""The engine's batched C firmware (sim.batch.cfirmware.CVectorFirmware: N nxf_firmware states, one C tick) against
firmware_py, tolerance zero.

Every member's every tick: PWM, mode, each ControllerState field and the
mode events (reasons included); at each member's end: its range report,
calibration report and link report. Members run side by side with their own
configs and lengths (each leaves the batch when its stream ends).
"""

from __future__ import annotations

import dataclasses
import glob
from pathlib import Path

import numpy as np
import pytest
from firmware_streams import FAST_CONFIG, calm, configs, expand, segment
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.records import ControllerState, DriveCommand, Mode, SensorSample
from firmware_py.config import FirmwareConfig
from firmware_py.firmware import Firmware
from sim.batch import ckernel
from sim.batch.batch import CommandBatch, SensorBatch
from sim.batch.cfirmware import CVectorFirmware
from sim.run import saturations_of
from sim.scenario import load_scenario
from sim.sil import SilHal
from sim.world import CommandSchedule, World

pytestmark = pytest.mark.twins

kernel = pytest.importorskip("cffi") and ckernel.load()  # fails (not skips) when cffi is there but the build is not
ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = sorted(glob.glob(str(ROOT / "scenarios" / "*.toml")) + glob.glob(str(ROOT / "scenarios" / "expected_fail" / "*.toml")))
LONG_SCENARIO_TICKS = 25_000  # gyro_drift runs 75,000 ticks: its first 100 s are the part compared (a prefix of a run is that run's prefix)
STATE_FIELDS = ControllerState._NAMES
OUT_COLUMNS = 3 + len(STATE_FIELDS)  # pwm_l, pwm_r, mode, then ControllerState


@dataclasses.dataclass
class Stream:
    """One member: its config, its per-tick inputs (T x 6 SensorSample, T x 3 DriveCommand) and firmware_py's outputs on them."""

    name: str
    config: FirmwareConfig
    sensors: np.ndarray
    commands: np.ndarray
    outputs: np.ndarray | None = None  # T x OUT_COLUMNS
    events: list | None = None  # (tick, from, to, reason)
    reports: dict | None = None


class _ListHal:
    """A HAL serving recorded samples and commands, one pair per tick."""

    def __init__(self, sensors: np.ndarray, commands: np.ndarray):
        self.sensors = [SensorSample(*map(int, row)) for row in sensors]
        self.commands = [DriveCommand(*map(int, row)) for row in commands]
        self.i = 0

    def read_sensors(self) -> SensorSample:
        return self.sensors[self.i]

    def read_command(self) -> DriveCommand:
        return self.commands[self.i]

    def write_actuators(self, command) -> None:
        self.i += 1

    def now_us(self) -> int:
        return 0


def _collect(fw: Firmware, tick_once, ticks: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, list]:
    """Run `ticks` firmware ticks; (sensors, commands, outputs, events) as firmware_py saw and produced them."""
    sensors = np.empty((ticks, 6), dtype=np.int64)
    commands = np.empty((ticks, 3), dtype=np.int64)
    outputs = np.empty((ticks, OUT_COLUMNS), dtype=np.int64)
    events = []
    for t in range(ticks):
        rec = tick_once()
        sensors[t] = rec.sensor.values()
        commands[t] = rec.command.values()
        a = rec.actuator
        outputs[t, :3] = (a.pwm_l, a.pwm_r, a.mode)
        outputs[t, 3:] = rec.state.values()
        events.extend(tuple(e.values()) for e in rec.events)
    return sensors, commands, outputs, events


def _reports(fw: Firmware) -> dict:
    ranges = fw.range_report()
    return {"saturations": saturations_of(ranges), "range": ranges, "calibration": fw.calibration_report(), "link": fw.link_report(),
            "mode": int(fw.mode)}


def reference(stream: Stream) -> Stream:
    """firmware_py run on the stream's inputs with its config: the expected outputs."""
    fw = Firmware(stream.config)
    hal = _ListHal(stream.sensors, stream.commands)
    _, _, stream.outputs, stream.events = _collect(fw, lambda: fw.tick(hal), len(stream.sensors))
    stream.reports = _reports(fw)
    return stream


def record_sil(path: str, max_ticks: int = LONG_SCENARIO_TICKS) -> Stream:
    """A scenario run by the single-run SIL (World + SilHal + firmware_py): its inputs and firmware_py's outputs."""
    scenario = load_scenario(path)
    config = scenario.firmware
    world = World(scenario)
    hal = SilHal(world, CommandSchedule(scenario))
    fw = Firmware(config)
    sensors, commands, outputs, events = _collect(fw, lambda: fw.tick(hal), min(scenario.ticks, max_ticks))
    return Stream(Path(path).stem, config, sensors, commands, outputs, events, _reports(fw))


def run_vector(streams: list[Stream]) -> tuple[list[np.ndarray], list[list], dict[int, dict]]:
    """All streams side by side in one CVectorFirmware; each member leaves when its stream ends. (outputs, events, reports) per member."""
    vf = CVectorFirmware([s.config for s in streams], kernel)
    lengths = np.array([len(s.sensors) for s in streams])
    outputs = [np.empty((n, OUT_COLUMNS), dtype=np.int64) for n in lengths]
    events: list[list] = [[] for _ in streams]
    reports: dict[int, dict] = {}
    for t in range(int(lengths.max())):
        ids = vf.members
        sens = np.stack([streams[i].sensors[t] for i in ids.tolist()])
        cmd = np.stack([streams[i].commands[t] for i in ids.tolist()])
        out = vf.tick(SensorBatch(sens[:, 1], sens[:, 2], sens[:, 3], sens[:, 4], sens[:, 5]), CommandBatch(cmd[:, 0], cmd[:, 1], cmd[:, 2]))
        assert out.tick == t
        block = np.stack([out.pwm_l, out.pwm_r, out.mode] + [out.state[f] for f in STATE_FIELDS], axis=1)
        for k, i in enumerate(ids.tolist()):
            outputs[i][t] = block[k]
        for member, tick, a, b, reason in out.events:
            events[member].append((tick, a, b, reason))
        done = lengths[ids] == t + 1
        if done.any():
            reports.update(vf.finish(done))
    assert len(vf) == 0
    empty = np.zeros(0, dtype=np.int64)
    assert vf.tick(SensorBatch(*[empty] * 5), CommandBatch(*[empty] * 3)).events == []  # an empty batch still ticks
    return outputs, events, reports


def assert_identical(streams: list[Stream]) -> dict[int, dict]:
    """The engine's run of `streams` equals each stream's firmware_py outputs exactly; returns the engine's reports."""
    outputs, events, reports = run_vector(streams)
    for i, s in enumerate(streams):
        diff = np.argwhere(outputs[i] != s.outputs)
        if diff.size:
            t, col = diff[0]
            name = ("pwm_l", "pwm_r", "mode") + STATE_FIELDS
            pytest.fail(f"{s.name}: tick {t}: {name[col]} = {outputs[i][t, col]}, firmware_py {s.outputs[t, col]}")
        assert events[i] == s.events, s.name
        assert reports[i] == s.reports, s.name
    return reports


# ---------------------------------------------------------------------------------------------- scenarios


@pytest.fixture(scope="module")
def sil_streams() -> list[Stream]:
    return [record_sil(p) for p in SCENARIOS]


def _variant(stream: Stream, name: str, **changes) -> Stream:
    return reference(Stream(f"{stream.name}+{name}", dataclasses.replace(stream.config, **changes), stream.sensors, stream.commands))


def test_every_scenario_side_by_side_with_other_configs(sil_streams: list[Stream]) -> None:
    """All scenarios' SIL streams (different lengths) plus the same streams under other configs, one batch, identical to firmware_py."""
    by = {s.name: s for s in sil_streams}
    assert {"push_recover", "fall_and_restand", "device_faults", "sensor_faults", "device_battery_low", "push_too_hard"} <= set(by)
    variants = [
        _variant(by["push_recover"], "gains", k_f=tuple(0.8 * k for k in by["push_recover"].config.k_f), k_i=-0.6, k_phidot=80.0),
        _variant(by["sensor_faults"], "supervisor", supervisor_period_ticks=7, stale_max_s=0.0, battery_filter_tau_s=0.3),
        _variant(by["fall_and_restand"], "calibration", calib_window_ticks=100, calib_max_spread_counts=2, standup_still_s=0.1),
        _variant(by["device_battery_low"], "cutoff", battery_cutoff_mv=7400, battery_cutoff_s=0.5),
        _variant(by["drive_1m"], "drift", drift_hold_rdot_rad_s=0.0, drift_tau_s=0.0, drift_ramp_tau_s=0.0, a_r=0.99),
        _variant(by["push_too_hard"], "saturation", fall_saturation_s=0.05, fall_psi_deg=20.0),
    ]
    streams = sil_streams + variants
    assert len({len(s.sensors) for s in streams}) > 4  # members leave at different ticks
    assert_identical(streams)
    modes_seen = {e[2] for s in streams for e in s.events}
    assert {int(Mode.BALANCING), int(Mode.FALLEN), int(Mode.STOPPED), int(Mode.CALIBRATING)} <= modes_seen


# ---------------------------------------------------------------------------------------------- generated streams

member = st.tuples(configs, st.lists(segment, min_size=1, max_size=12), st.integers(0, 2**32 - 1), st.integers(0, 60),
                   st.sampled_from([(0, 0), (2**31 - 5, -(2**31) + 5)]))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(st.lists(member, min_size=1, max_size=5))
def test_generated_streams_match_firmware_py(members) -> None:
    """Generated sensor/command streams reaching the corners, several members with their own configs, identical to firmware_py."""
    streams = []
    for k, (config, segments, seed, calm_ticks, enc0) in enumerate(members):
        sensors, commands = expand(calm(calm_ticks) + segments, seed, enc0)
        streams.append(reference(Stream(f"member {k}", config, sensors, commands)))
    assert_identical(streams)


# ---------------------------------------------------------------------------------------------- corners, made sure of


def _corner_streams() -> list[Stream]:
    fast = FirmwareConfig(**FAST_CONFIG)
    still = calm(40)
    cases = {
        # balancing, then the encoders jump by 2^31 - 1 each tick: motor angles, theta, theta_dot, lpf and the demand saturate
        "encoder jumps": still + [(200, 600, 0, 2**31 - 1, 2**31 - 1, 7500, 0, 0, 0, 0)],
        # the gyro pinned at 1023 then 0 while balancing: the pitch runs away, falls, the stand-up watch sees no stillness
        "gyro rails": still + [(60, 1023, 0, 0, 0, 7500, 0, 100, 100, 0), (200, 0, 0, 0, 0, 7500, 0, -100, -100, 0)],
        # a stuck gyro after a fall: still, so the watch takes a rest pitch; a rotation and stillness again mean stood up
        "stand up": still + [(60, 1023, 0, 0, 0, 7500, 0, 0, 0, 0), (20, 600, 0, 0, 0, 7500, 0, 0, 0, 0),
                             (60, 900, 0, 0, 0, 7500, 0, 0, 0, 0), (100, 600, 0, 0, 0, 7500, 0, 0, 0, 0)],
        # the battery at and beyond its clamps, BATTERY_LOW until STOPPED
        "battery": still + [(30, 600, 0, 1, 1, 0, 0, 50, 0, 0), (30, 600, 0, 1, 1, 65535, 0, 50, 0, 0),
                            (1400, 600, 1, 1, 1, 5000, 4, 50, 0, 0)],
        # link-stale runs short and long, status bits of every kind, a stop request
        "status": still + [(3, 600, 1, 1, 1, 7500, 16, 0, 0, 0), (10, 600, 1, 1, 1, 7500, 0, 0, 0, 0), (40, 600, 1, 1, 1, 7500, 16, 0, 0, 0),
                           (30, 600, 0, 0, 0, 7500, 0, 0, 0, 0), (10, 600, 1, 5, 5, 7500, 8, 100, 0, 0), (10, 600, 1, 5, 5, 7500, 0, 0, 0, 0),
                           (3, 600, 1, 5, 5, 7500, 2, 0, 0, 0), (8, 600, 1, 5, 5, 7500, 1, 0, 0, 0), (600, 600, 1, 0, 0, 7500, 0, 0, 0, 0),
                           (5, 600, 1, 0, 0, 7500, 0, 0, 0, 1)],
    }
    config = {"battery": dataclasses.replace(fast, battery_filter_tau_s=0.1)}  # the filter follows each reading: the clamps show in the range
    return [reference(Stream(name, config.get(name, fast), *expand(segs, 1, (0, 0)))) for name, segs in cases.items()]


def test_corners_saturate_and_visit_every_transition() -> None:
    """Hand-made corners run in one batch: identical, and they did reach what they aim at (saturations, every mode change)."""
    streams = _corner_streams()
    reports = assert_identical(streams)
    by = {s.name: (s, reports[i]) for i, s in enumerate(streams)}
    saturated = {name for name, v in by["encoder jumps"][1]["range"].items() if v["saturations"]}
    assert {"motor_l_deg", "theta_q16", "u_q16"} <= saturated
    assert by["gyro rails"][1]["range"]["psi_q24"]["max"] > 0 and by["gyro rails"][0].events[-1][2] == int(Mode.FALLEN)
    assert any(e[3] == "stood up: rotated from rest, then still" for e in by["stand up"][0].events)
    battery = by["battery"][1]["range"]["battery_mv_q16"]
    assert (battery["min"], battery["max"]) == (5000 << 16, 12000 << 16)
    assert by["battery"][1]["mode"] == int(Mode.STOPPED)
    reasons = " | ".join(e[3] for e in by["status"][0].events)
    for text in ("link stale", "balancing resumed", "pitch estimate not trusted", "MOTORS_DISABLED reported", "ENCODER_FAULT clear again",
                 "GYRO_FAULT reported", "stand-up watch on", "stop requested"):
        assert text in reasons, text


def test_members_leave_without_disturbing_the_others() -> None:
    """The same member alone and in a batch whose other members leave early (and in another order) gives the same outputs."""
    streams = _corner_streams()
    alone = run_vector([streams[-1]])
    together = run_vector(streams[::-1])
    np.testing.assert_array_equal(alone[0][0], together[0][0])
    assert alone[1][0] == together[1][0]


# ---------------------------------------------------------------------------------------------- inputs


def test_inputs_outside_their_declared_ranges_are_refused_clearly() -> None:
    """Inputs outside the record fields' ranges are one clear error naming field and position, and tick nothing."""
    from core.errors import NxtwayError

    vf = CVectorFirmware([FirmwareConfig()] * 3, kernel)
    ok = SensorBatch([600] * 3, [0] * 3, [0] * 3, [7500] * 3, [0] * 3)
    with pytest.raises(NxtwayError, match=r"SensorSample.gyro_adc = 1024 at position 2 is outside 0..1023"):
        vf.tick(SensorBatch([600, 600, 1024], [0] * 3, [0] * 3, [7500] * 3, [0] * 3), CommandBatch([0] * 3, [0] * 3, [0] * 3))
    with pytest.raises(NxtwayError, match=r"DriveCommand.forward = 101"):
        vf.tick(ok, CommandBatch([0, 101, 0], [0] * 3, [0] * 3))
    with pytest.raises(NxtwayError, match=r"DriveCommand.turn: \(2,\) values for 3 members"):
        vf.tick(ok, CommandBatch([0] * 3, [0] * 2, [0] * 3))
    assert vf.tick_count == 0
    vf.tick(ok, CommandBatch(np.zeros(3, dtype=np.int32), [0] * 3, [0] * 3))  # any integer dtype: made int64
    assert vf.tick_count == 1
