"""The C engine's world (sim.batch.world.VectorWorld) against the reference sim.world.World, tolerance zero.

Each member's scalar World is driven by a PWM and mode sequence (the one its
SIL run produced, or a random one); the VectorWorld, with every member side by
side, gets the same sequences. Every tick, every member: the SensorSample
fields and every PlantTruth field must be equal (==, floats included), and each
member leaves the batch when its run ends.
"""

from __future__ import annotations

import dataclasses
import glob
import struct
from pathlib import Path

import numpy as np
import pytest

from core.records import ActuatorCommand, Mode
from firmware_py.firmware import Firmware
from plant.sim import PlantDiverged
from sim.batch.noise import LazyNoise
from sim.batch.world import TRUTH_FIELDS, VectorWorld
from sim.scenario import Scenario, load_scenario, parse_scenario
from sim.sil import SilHal
from sim.world import CommandSchedule, World

pytestmark = pytest.mark.twins

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = sorted(glob.glob(str(ROOT / "scenarios" / "*.toml")) + glob.glob(str(ROOT / "scenarios" / "expected_fail" / "*.toml")))
MAX_TICKS = 6000  # the first 24 s of each scenario: longer ones' later ticks repeat what these exercise
SAMPLE_FIELDS = ("time_us", "gyro_adc", "enc_l_deg", "enc_r_deg", "battery_mv", "status")


@dataclasses.dataclass
class Run:
    """One member's scenario, the PWM and mode it was driven with, and what the scalar World gave on every tick."""

    scenario: Scenario
    actuators: np.ndarray  # T x 3: pwm_l, pwm_r, mode
    samples: np.ndarray  # T x 6 (SAMPLE_FIELDS)
    truths: list  # T PlantTruth value tuples, at each tick's start (before its events)
    commands: np.ndarray  # T x 2: forward, turn
    diverged_tick: int | None = None  # the scalar Plant raised PlantDiverged in this tick's step (its last)


def _limited(scenario: Scenario, max_ticks: int) -> int:
    return min(scenario.ticks, max_ticks)


def record_sil(scenario: Scenario, max_ticks: int = MAX_TICKS) -> Run:
    """The scenario under the scalar SIL (World + SilHal + firmware_py): its actuators, samples, truths and commands."""
    world = World(scenario)
    hal = SilHal(world, CommandSchedule(scenario))
    fw = Firmware(scenario.firmware)
    ticks = _limited(scenario, max_ticks)
    act, samples, cmds, truths = np.empty((ticks, 3), np.int64), np.empty((ticks, 6), np.int64), np.empty((ticks, 2), np.int64), []
    for t in range(ticks):
        rec = fw.tick(hal)
        truths.append(hal.truth.values())
        samples[t] = rec.sensor.values()
        cmds[t] = (rec.command.forward, rec.command.turn)
        a = rec.actuator
        act[t] = (a.pwm_l, a.pwm_r, a.mode)
    return Run(scenario, act, samples, truths, cmds)


def record_driven(scenario: Scenario, actuators: np.ndarray) -> Run:
    """The scalar World driven by a given actuator sequence (T x 3) instead of the firmware (up to its tick that diverges)."""
    world = World(scenario)
    schedule = CommandSchedule(scenario)
    ticks = len(actuators)
    samples, cmds, truths = np.empty((ticks, 6), np.int64), np.empty((ticks, 2), np.int64), []
    for t in range(ticks):
        truths.append(world.truth().values())
        samples[t] = world.read_sensors().values()
        c = schedule.at(world.tick)
        cmds[t] = (c.forward, c.turn)
        try:
            world.apply(ActuatorCommand(*map(int, actuators[t])))
        except PlantDiverged:
            return Run(scenario, actuators[:t + 1], samples[:t + 1], truths, cmds[:t + 1], diverged_tick=t)
    return Run(scenario, actuators, samples, truths, cmds)


def random_actuators(ticks: int, seed: int, release_tick: int, amplitude: int = 120) -> np.ndarray:
    """PWM in -amplitude..amplitude (beyond the saturation) in random-length runs; CALIBRATING then BALANCING from release_tick,
    with a CALIBRATING spell in the middle (the operator does not grab a released robot)."""
    rng = np.random.default_rng(seed)
    act = np.zeros((ticks, 3), np.int64)
    t = 0
    while t < ticks:
        run = int(rng.integers(1, 40))
        act[t:t + run, 0] = rng.integers(-amplitude, amplitude + 1)
        act[t:t + run, 1] = act[t:t + run, 0] if rng.random() < 0.5 else rng.integers(-amplitude, amplitude + 1)
        t += run
    act[:, 2] = int(Mode.CALIBRATING)
    act[release_tick:, 2] = int(Mode.BALANCING)
    act[(ticks * 2) // 3:(ticks * 2) // 3 + 25, 2] = int(Mode.FALLEN)
    return act


def _bits(values) -> tuple:
    """Values as compared: floats by their 64 bits (so -0.0 != 0.0 and a NaN equals itself), the rest as they are."""
    return tuple(struct.pack("<d", v) if isinstance(v, float) else v for v in values)


def run_vector(runs: list[Run]) -> int:
    """Drive a VectorWorld of every run side by side, members leaving at their own end; assert every tick equal. Returns ticks compared."""
    world = VectorWorld([r.scenario for r in runs])
    ends = np.array([len(r.actuators) for r in runs])
    compared = 0
    tick = 0
    while len(world):
        ids = world.members.tolist()
        truth = world.truth()
        sample = world.read_sensors()
        cmd = world.commands()
        for i, m in enumerate(ids):
            run = runs[m]
            got = tuple(truth[name][i].item() for name in TRUTH_FIELDS)
            if _bits(got) != _bits(run.truths[tick]):
                diff = {n: (g, e) for n, g, e in zip(TRUTH_FIELDS, got, run.truths[tick]) if g != e}
                raise AssertionError(f"member {m} ({run.scenario.name}) tick {tick}: truth differs: {diff}")
            got_s = (world.time_us & 0xFFFFFFFF, int(sample.gyro_adc[i]), int(sample.enc_l_deg[i]), int(sample.enc_r_deg[i]),
                     int(sample.battery_mv[i]), int(sample.status[i]))
            if got_s != tuple(run.samples[tick].tolist()):
                raise AssertionError(f"member {m} ({run.scenario.name}) tick {tick}: sample {got_s} != {tuple(run.samples[tick])}")
            assert (int(cmd.forward[i]), int(cmd.turn[i])) == tuple(run.commands[tick].tolist()), (m, tick)
            compared += 1
        act = np.array([runs[m].actuators[tick] for m in ids], dtype=np.int64).reshape(len(ids), 3)
        bad = world.apply(act[:, 0], act[:, 1], act[:, 2])
        expected = [m for m in ids if runs[m].diverged_tick == tick]
        assert world.members[bad].tolist() == expected, f"tick {tick}: diverged {world.members[bad].tolist()}, expected {expected}"
        tick += 1
        world.finish((ends[world.members] <= tick) | bad)
    return compared


def _variant(scenario: Scenario, name: str, **changes) -> Scenario:
    """The scenario with config tables changed (robot, gyro, battery: dicts of values) and fields replaced (seed, operator settings)."""
    tables = {table: changes.pop(table) for table in ("robot", "gyro", "battery") if table in changes}
    return dataclasses.replace(scenario.with_config_tables(tables, name), name=name, **changes)


@pytest.fixture(scope="module")
def sil_runs() -> list[Run]:
    return [record_sil(load_scenario(p)) for p in SCENARIOS]


def test_lazy_noise_is_each_members_scalar_stream():
    seeds = (0, 1, 99, 2**63 - 1)
    for child in range(3):
        seqs = [np.random.SeedSequence(s).spawn(3)[child] for s in seeds]
        expected = np.stack([np.random.Generator(np.random.PCG64(s)).standard_normal(100) for s in seqs], axis=1)
        lazy = [LazyNoise(s, child) for s in seeds]
        assert np.array([[z.next() for z in lazy] for _ in range(100)]).tobytes() == expected.tobytes()


def test_every_scenario_side_by_side_with_its_sil_run(sil_runs):
    """Each scenario's SIL PWM, all scenarios in one batch (different lengths, events, seeds, robots)."""
    assert run_vector(sil_runs) == sum(len(r.actuators) for r in sil_runs)


def test_varied_members_under_random_pwm():
    """Members differing in robot, gyro, battery, seed, operator and events, under random saturating PWM."""
    variants = [
        {"robot": {"M": 0.9, "L": 0.1}, "battery": {"initial_mv": 7100.0, "internal_resistance_ohm": 1.1}},
        {"gyro": {"drift_counts_per_s": -0.7, "noise_counts": 3.0, "offset_counts": 590.5}, "seed": 77},
        {"stand_up_after_s": 0.3, "release_tilt_deg": -5.0, "robot": {"R": 0.028, "fw": 0.01}},
        {"battery": {"initial_mv": 6300.0, "floor_mv": 6100.0, "low_mv": 6400.0, "reading_noise_mv": 40.0}, "seed": 2**63 - 1},
    ]
    runs = []
    for k, path in enumerate(SCENARIOS):
        scenario = _variant(load_scenario(path), f"{Path(path).stem}-v{k}", **variants[k % len(variants)])
        ticks = min(scenario.ticks, 1500 + 250 * k)
        runs.append(record_driven(scenario, random_actuators(ticks, seed=k, release_tick=100 + 37 * k)))
    assert run_vector(runs) == sum(len(r.actuators) for r in runs)


def test_falling_standing_up_and_sloped_members_with_faults_in_one_batch():
    """Falls (free and pushed), stand-ups, slopes, stuck/noisy gyros, glitches, dips and status faults overlapping in time."""
    base = "duration_s = 6.0\nseed = {seed}\n[operator]\nstand_up_after_s = 0.4\n"
    events = [
        "[[disturbances]]\nkind = 'push'\nt_s = 1.0\nduration_s = 0.3\nforce_n = 30.0\n"
        "[[disturbances]]\nkind = 'push'\nt_s = 1.1\nduration_s = 0.5\npitch_torque_nm = -0.4\n",
        ("[[disturbances]]\nkind = 'slope'\nt_s = 0.8\nangle_deg = 8.0\n"
         "[[disturbances]]\nkind = 'slope'\nt_s = 2.0\nduration_s = 1.0\nangle_deg = -12.0\n"),
        "[[faults]]\nkind = 'gyro_noise'\nt_s = 0.5\nduration_s = 2.0\nnoise_counts = 9.0\n"
        "[[faults]]\nkind = 'gyro_noise'\nt_s = 1.0\nduration_s = 0.5\nnoise_counts = 4.0\n"
        "[[faults]]\nkind = 'gyro_stuck'\nt_s = 1.2\nduration_s = 0.3\ncounts = 1000\n",
        "[[faults]]\nkind = 'encoder_glitch'\nt_s = 0.9\ncounts = -2147483648\n[[faults]]\nkind = 'encoder_glitch'\nt_s = 1.9\ncounts = 2147483647\n"
        "[[faults]]\nkind = 'battery_dip'\nt_s = 1.0\nduration_s = 2.0\ndip_mv = 3000\n"
        "[[faults]]\nkind = 'battery_dip'\nt_s = 1.5\nduration_s = 2.0\ndip_mv = 6000\n",
        "[[faults]]\nkind = 'motors_disabled'\nt_s = 1.0\nduration_s = 0.5\n[[faults]]\nkind = 'gyro_fault'\nt_s = 1.2\nduration_s = 0.5\n"
        "[[faults]]\nkind = 'battery_low'\nt_s = 1.3\nduration_s = 0.1\n[[faults]]\nkind = 'encoder_fault'\nt_s = 0.2\nduration_s = 3.0\n",
    ]
    runs = []
    for k in range(10):
        text = base.format(seed=k) + events[k % len(events)]
        scenario = parse_scenario(text, f"mixed{k}.toml")
        act = random_actuators(scenario.ticks - 50 * k, seed=100 + k, release_tick=60 + 10 * k, amplitude=100 + 10 * k)
        if k % 2:
            act[:, 1] = act[:, 0]  # straight: no yaw input at all (the plant's yaw-still path)
        runs.append(record_driven(scenario, act))
    assert any(t[TRUTH_FIELDS.index("fallen")] for r in runs for t in r.truths)
    assert run_vector(runs) == sum(len(r.actuators) for r in runs)


def test_a_diverging_member_is_flagged_on_the_scalar_plants_tick_and_leaves_alone():
    """A robot too stiff to integrate: flagged in the tick where Plant.step raises PlantDiverged; the others go on unchanged."""
    stiff = parse_scenario("duration_s = 2.0\n[robot]\nM = 0.001\nm = 0.001\nJpsi = 1e-11\nJw = 1e-10\nJphi = 1e-11\n"
                           "Kt = 10.0\nKb = 10.0\nRm = 0.01\nL = 0.0001\n", "stiff.toml")
    act = random_actuators(500, seed=5, release_tick=6)
    runs = [record_driven(stiff, act), record_driven(load_scenario(SCENARIOS[0]), act), record_driven(stiff, act[::-1].copy())]
    assert runs[0].diverged_tick is not None and runs[1].diverged_tick is None
    assert run_vector(runs) == sum(len(r.actuators) for r in runs)


def test_a_batch_every_member_has_left_still_ticks():
    world = VectorWorld([load_scenario(SCENARIOS[0])] * 3)
    for _ in range(3):
        world.read_sensors()
        world.apply(np.zeros(3, np.int64), np.zeros(3, np.int64), np.zeros(3, np.int64))
    assert world.finish(np.array([True, False, True])).tolist() == [0, 2]
    assert world.finish(np.array([True])).tolist() == [1]
    for _ in range(2):
        s = world.read_sensors()
        assert s.gyro_adc.shape == (0,) and world.commands().forward.shape == (0,)
        assert world.apply(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64)).shape == (0,)
    assert all(v.shape == (0,) for v in world.truth().values()) and world.tick == 5
