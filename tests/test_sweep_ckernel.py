"""The C engine's kernels (sim/batch/ckernel.py) against the reference code, bit for bit.

The body kernel steps random states (flat and sloped floors, still and
turning, slow and fast, held, fallen, NaN and huge values) next to one
reference plant.body.Body per member; every state array, the fall flags and
the motor power must have the same bit patterns. The sensor, battery and
metrics kernels are checked against plant.sensors, plant.battery and
sim.criteria member by member; the noise against numpy's own streams.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from core.errors import NxtwayError
from plant.body import Body
from plant.params import RobotParams
from sim.batch import ckernel
from sim.batch import plant as vector_plant
from sim.batch.noise import CNoise, kernel_states, pcg64_states, spawned

pytestmark = pytest.mark.twins

kernel = pytest.importorskip("cffi") and ckernel.load()  # fails (not skips) when cffi is there but the build is not

BODY_STATE = vector_plant.STATE
ROOT = Path(__file__).resolve().parent.parent


def _bits(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float64).view(np.int64)


def _diverged(b, power) -> np.ndarray:
    """VectorWorld.apply's divergence test (Plant.step's PlantDiverged)."""
    from sim.batch.world import _MAX_SQUARES

    with np.errstate(all="ignore"):
        psd, thd, phd = b.psi_dot_rad_s, b.theta_dot_rad_s, b.phi_dot_rad_s
        return ~(psd * psd + thd * thd + phd * phd + power * power < _MAX_SQUARES)


def _params(rng: np.random.Generator, n: int) -> list[RobotParams]:
    base = RobotParams()
    kinds = [base, dataclasses.replace(base, M=0.9), dataclasses.replace(base, R=0.03, W=0.2), dataclasses.replace(base, L=0.12, Jpsi=2e-3)]
    return [kinds[k] for k in rng.integers(0, len(kinds), n)]


def _random_states(rng: np.random.Generator, n: int, free: bool = False) -> dict[str, np.ndarray]:
    """Body states over the cases the step branches on (still/general, slow/fast, sloped, pushed), some extreme; `free`:
    mostly slow on flat ground, so that most aligned blocks of NX_LANES members take the kernel's block path."""
    if free:
        s = _random_states(rng, n)
        extreme = ~(np.abs(s["psi_dot_rad_s"]) < 100.0)  # kept
        s["psi_dot_rad_s"] = np.where(~extreme & (rng.random(n) < 0.98), rng.uniform(-7.9, 7.9, n), s["psi_dot_rad_s"])
        s["phi_dot_rad_s"] = np.where(rng.random(n) < 0.98, rng.uniform(-7.9, 7.9, n), 9.0)
        s["slope_rad"] = np.where(rng.random(n) < 0.99, 0.0, s["slope_rad"])
        # headings mostly inside 0.7 rad, so that many blocks take the series for the heading too, some just outside it
        s["phi_rad"] = np.where(rng.random(n) < 0.99, rng.uniform(-0.72, 0.72, n), s["phi_rad"])
        return s
    s = {name: np.zeros(n) for name in BODY_STATE}
    s["psi_rad"] = rng.uniform(-0.8, 0.8, n)
    s["psi_dot_rad_s"] = rng.choice([0.0, -0.0, 1.0, -3.0, 7.99, 8.0, -8.0, 12.0], n) * rng.uniform(0.5, 1.0, n)
    s["theta_rad"] = rng.uniform(-50, 50, n)
    s["theta_dot_rad_s"] = rng.normal(0, 5, n)
    s["phi_rad"] = np.where(rng.random(n) < 0.5, 0.0, rng.uniform(-10, 10, n))
    s["phi_dot_rad_s"] = np.where(rng.random(n) < 0.5, rng.choice([0.0, -0.0], n), rng.normal(0, 6, n))
    s["x_m"] = rng.uniform(-3, 3, n)
    s["y_m"] = np.where(rng.random(n) < 0.5, 0.0, rng.uniform(-3, 3, n))
    s["slope_rad"] = np.where(rng.random(n) < 0.6, 0.0, rng.uniform(-0.2, 0.2, n))
    s["force_n"] = np.where(rng.random(n) < 0.7, 0.0, rng.uniform(-8, 8, n))
    s["pitch_torque_nm"] = np.where(rng.random(n) < 0.8, 0.0, rng.uniform(-0.5, 0.5, n))
    extreme = rng.random(n) < 0.02
    s["psi_dot_rad_s"][extreme] = rng.choice([np.nan, np.inf, 1e300], int(extreme.sum()))
    return s


def _bodies(params, states, fallen):
    b = vector_plant.VectorBody(params, [0.9] * len(params))
    for name, values in states.items():
        setattr(b, name, values.copy())
    b.fallen = fallen.copy()
    return b


SMALL_PITCH_RAD = 0.78  # nx_trig.h's NX_TRIG_SMALL_X


def _blocks(b, held) -> tuple[int, int, int]:
    """How many aligned blocks of 8 members the kernel integrates as one (vk_plant.c's block_ok), how many of them have a
    pitch beyond the small angles from the start (so are integrated again, reduced), and how many take the series for the
    heading too (nx_rk4.h's nx_integrate_small) and keep it."""
    lim = 8.0
    ok = (~held & ~b.fallen & (b.slope_rad == 0.0) & (np.abs(b.psi_dot_rad_s) < lim) & (np.abs(b.phi_dot_rad_s) < lim))
    whole = len(ok) // 8 * 8
    block = ok[:whole].reshape(-1, 8).all(axis=1)
    large = (np.abs(b.psi_rad[:whole]) >= SMALL_PITCH_RAD).reshape(-1, 8).any(axis=1)
    heading = (np.abs(b.phi_rad[:whole]) < 0.7).reshape(-1, 8).all(axis=1)
    return int(block.sum()), int((block & large).sum()), int((block & heading & ~large).sum())


@pytest.mark.parametrize("seed, free", [(seed, False) for seed in range(6)] + [(seed, True) for seed in range(3)])
def test_the_body_kernel_steps_as_the_scalar_body(seed, free):
    rng = np.random.default_rng(seed)
    n = 600 + seed  # a last block short of NX_LANES members too
    params = _params(rng, n)
    states = _random_states(rng, n, free)
    fallen = rng.random(n) < (0.01 if free else 0.15)
    blocks = large = heading = 0
    c = _bodies(params, states, fallen)
    scalar = _scalar_bodies(params, states, fallen)
    pwm_choice = np.array([-150, -100, -37, 0, 0, 5, 5, 64, 100, 120])
    for tick in range(8):
        pwm_l = rng.choice(pwm_choice, n)
        pwm_r = np.where(rng.random(n) < 0.5, pwm_l, rng.choice(pwm_choice, n))
        battery_v = rng.choice([8.1, 7.3, 0.3, 6.9], n)
        held = rng.random(n) < (0.01 if free else 0.1)
        counts = _blocks(c, held)
        blocks, large, heading = blocks + counts[0], large + counts[1], heading + counts[2]
        with np.errstate(all="ignore"):
            pc = c.step(pwm_l, pwm_r, battery_v, held)
        # the scalar plant never raises: plant.trig's sin of inf is NaN, and SIL's rate check calls such a state diverged
        ps = np.array([body.step(int(pwm_l[i]), int(pwm_r[i]), float(battery_v[i]), bool(held[i])) for i, body in enumerate(scalar)])
        finite = np.isfinite(np.array([[getattr(b, name) for name in BODY_STATE] for b in scalar])).all(axis=1) & np.isfinite(ps)
        assert (_bits(pc) == _bits(ps)).all(), f"tick {tick}: power"
        assert (c.fallen == np.array([b.fallen for b in scalar])).all(), f"tick {tick}: fallen"
        _same_state(c, scalar, f"tick {tick}")
        assert _diverged(c, pc)[~finite].all(), f"tick {tick}: diverged"
    assert c.fallen.any() and not c.fallen.all() and 0 < (~finite).sum() and finite.sum() > 0.9 * n
    assert (blocks > 8 * 30 and large > 8 and heading > 8 * 10) if free else True  # the block path, its redo, its heading series


def _scalar_bodies(params, states, fallen) -> list[Body]:
    """One reference Body per member, in the given state."""
    out = []
    for i, p in enumerate(params):
        body = Body(p, 0.9)
        for name in BODY_STATE:
            setattr(body, name, float(states[name][i]))
        body.fallen = bool(fallen[i])
        out.append(body)
    return out


def _same_state(c, scalar: list[Body], where: str) -> None:
    for name in BODY_STATE:
        assert (_bits(getattr(c, name)) == _bits([getattr(b, name) for b in scalar])).all(), f"{where}: {name}: C != scalar Body"


def test_the_body_kernel_follows_arrays_that_leave_and_are_replaced():
    rng = np.random.default_rng(99)
    params = _params(rng, 50)
    states = _random_states(rng, 50)
    fallen = np.zeros(50, dtype=bool)
    c = _bodies(params, states, fallen)
    scalar = _scalar_bodies(params, states, fallen)
    keep = rng.random(50) < 0.6
    for t in range(4):
        if t == 2:
            c.keep(keep)
            scalar = [b for b, k in zip(scalar, keep.tolist()) if k]
            c.force_n = np.full(int(keep.sum()), 1.5)  # an attribute replaced, not written in place
            for b in scalar:
                b.force_n = 1.5
        n = len(c.psi_rad)
        with np.errstate(all="ignore"):
            a = c.step(np.full(n, 40), np.full(n, 30), np.full(n, 7.8), np.zeros(n, dtype=bool))
            want = [b.step(40, 30, 7.8, False) for b in scalar]
        assert (_bits(a) == _bits(want)).all(), t
        _same_state(c, scalar, f"tick {t}")


def test_the_kernels_trig_is_maths():
    ckernel.check_kernel_trig(kernel, samples=2000, seed=5)


def test_the_kernels_noise_is_numpys_stream_of_each_member_also_after_members_leave():
    """CNoise (PCG64 and the ziggurat in C) against numpy's Generator(PCG64).standard_normal: 300 streams x 2,000 draws
    (thousands of the ziggurat's rare cases, which go to numpy's own function), members leaving half way."""
    seeds = [0, 1, 99, 2**63 - 1, *range(1000, 1296)]
    for child in (0, 2):
        seqs = [spawned(s, child) for s in seeds]
        want = np.stack([np.random.Generator(np.random.PCG64(ss)).standard_normal(2000) for ss in seqs], axis=1)
        noise = CNoise(kernel, pcg64_states(seqs))
        first = np.stack([noise.next().copy() for _ in range(1000)])
        keep = np.arange(len(seeds)) % 3 != 1
        noise.keep(keep)
        then = np.stack([noise.next().copy() for _ in range(1000)])
        assert first.tobytes() == want[:1000].tobytes()
        assert then.tobytes() == np.ascontiguousarray(want[1000:, keep]).tobytes()


def test_the_kernels_seeding_is_numpys_seed_sequence_and_pcg64():
    """vk_pcg64_seeded against numpy's SeedSequence(seed, spawn_key=(child,)) and PCG64: every seed word length (one and two
    32-bit words, the ends of both), children 0 to 2 and one of 32 bits."""
    rng = np.random.default_rng(3)
    seeds = [0, 1, 2**31, 2**32 - 1, 2**32, 2**32 + 1, 2**62, 2**63 - 1, *rng.integers(0, 2**32, 100).tolist(),
             *rng.integers(2**32, 2**63, 100).tolist()]
    for child in (0, 1, 2, 2**32 - 1):
        want = pcg64_states([spawned(s, child) for s in seeds])
        assert kernel_states(kernel, seeds, child).tobytes() == want.tobytes(), child


def test_a_kernel_whose_seeding_is_not_numpys_is_refused(monkeypatch):
    import sim.batch.noise as noise

    real = noise.kernel_states
    monkeypatch.setattr(noise, "kernel_states", lambda k, seeds, child: real(k, seeds, child) ^ np.uint64(child == 2))
    with pytest.raises(ckernel.KernelError, match=r"the kernel's PCG64 seeded from SeedSequence\(4294967295, spawn_key=\(2,\)\) differs"):
        ckernel.check_kernel_noise(kernel)


def test_a_kernel_whose_noise_is_not_numpys_is_refused(monkeypatch):
    real = CNoise.next
    monkeypatch.setattr(CNoise, "next", lambda self: np.nextafter(real(self), np.inf))
    with pytest.raises(ckernel.KernelError, match=r"the kernel's normal draw 0 of stream 0 differs from numpy's"):
        ckernel.check_kernel_noise(kernel)


def test_without_the_c_engine_a_sweep_runs_the_process_engine_and_says_so_in_one_line(monkeypatch, capsys):
    from sweep import engines

    monkeypatch.setattr(ckernel, "unavailable_reason", lambda: "compiling vk_plant.c failed: no compiler")
    engine = engines.make_engine("vector", engines.EngineOptions(1))
    assert engine.name == "process"
    assert capsys.readouterr().err == ("nxtway sweep: the C engine cannot be had here (compiling vk_plant.c failed: no compiler): "
                                       "running --engine process over the reference code\n")


def test_the_kernels_unavailable_reason_is_none_where_they_load():
    assert ckernel.unavailable_reason() is None


def test_a_failing_compiler_is_a_kernel_error_naming_the_sources_and_leaves_nothing(monkeypatch, tmp_path):
    monkeypatch.setenv("CC", "/bin/false")
    with pytest.raises(ckernel.KernelError, match=r"compiling vk_plant\.c, vk_world\.c, vk_noise\.c, vk_run\.c, vk_nxf\.c failed: "):
        ckernel.build(tmp_path / "kernels")
    assert list(tmp_path.iterdir()) == []  # no half-built module, no temporary directory


# ---------------------------------------------------------------------------------------------- the firmware kernel

def _configs(scenarios):

    return [s.firmware for s in scenarios]


def test_the_firmware_kernel_refuses_inputs_out_of_range():
    from sim.batch.batch import CommandBatch, SensorBatch
    from sim.batch.cfirmware import CVectorFirmware
    from sim.scenario import default_scenario

    c = CVectorFirmware(_configs([default_scenario()] * 3), kernel)
    ok = np.array([512, 512, 512])
    z = np.zeros(3, dtype=np.int64)
    with pytest.raises(NxtwayError, match=r"SensorSample.gyro_adc = 1024 at position 1 is outside 0..1023"):
        c.tick(SensorBatch(np.array([512, 1024, 512]), z, z, ok * 14, z), CommandBatch(z, z, z))
    with pytest.raises(NxtwayError, match=r"DriveCommand.stop = 2 at position 2 is outside 0..1"):
        c.tick(SensorBatch(ok, z, z, ok * 14, z), CommandBatch(z, z, np.array([0, 0, 2])))
    with pytest.raises(NxtwayError, match=r"SensorSample.status: \(2,\) values for 3 members"):
        c.tick(SensorBatch(ok, z, z, ok * 14, z[:2]), CommandBatch(z, z, z))
    assert c.tick_count == 0


# ---------------------------------------------------------------------------------------------- sensors and battery

def test_the_sensor_and_battery_kernels_read_and_draw_as_the_reference_models():
    """A VectorWorld's sensors and batteries against one plant.sensors.NxtSensors and plant.battery.Battery per member: random
    bodies, stuck and noisy gyros, glitches, forced status bits, dips and random motor power; every reading and every battery
    value equal, tick after tick, members leaving."""
    from plant.battery import Battery, BatteryConfig
    from plant.sensors import GyroConfig, NxtSensors
    from sim.batch.world import VectorWorld
    from sim.scenario import default_scenario

    rng = np.random.default_rng(8)
    n = 300
    base = default_scenario()
    scenarios = [dataclasses.replace(base, seed=int(s), gyro=GyroConfig(noise_counts=float(g)),
                                     battery=BatteryConfig(initial_mv=float(mv), reading_noise_mv=float(rn)))
                 for s, g, mv, rn in zip(rng.integers(0, 10**6, n), rng.uniform(0.0, 3.0, n), rng.uniform(6000, 8600, n),
                                         rng.choice([0.0, 0.0, 5.0], n))]
    c = VectorWorld(scenarios)
    bodies = [Body(s.robot, 0.9) for s in scenarios]
    batteries = [Battery(s.battery) for s in scenarios]
    sensors = [NxtSensors(b, s.gyro, battery.config, s.seed)
               for b, battery, s in zip(bodies, batteries, scenarios)]
    names = ("gyro_adc", "enc_l_deg", "enc_r_deg", "battery_mv", "status")
    for t in range(60):
        m = len(c)
        r = np.random.default_rng(t)
        c.body.psi_dot_rad_s[:] = r.normal(0, 3, m)
        c.body.theta_rad[:] = r.uniform(-1e4, 1e4, m) * (r.random(m) < 0.9) + (r.random(m) < 0.01) * 4e7
        c.body.psi_rad[:] = r.uniform(-1.5, 1.5, m)
        c.body.phi_rad[:] = r.normal(0, 20, m) * (r.random(m) < 0.5)
        c.sensors.glitch_l[:] = np.where(r.random(m) < 0.05, r.integers(-2**31, 2**31, m), 0)
        c.sensors.forced_status[:] = np.where(r.random(m) < 0.05, r.integers(0, 32, m), 0)
        for i, (body, sensor) in enumerate(zip(bodies, sensors)):
            body.psi_dot_rad_s, body.theta_rad = float(c.body.psi_dot_rad_s[i]), float(c.body.theta_rad[i])
            body.psi_rad, body.phi_rad = float(c.body.psi_rad[i]), float(c.body.phi_rad[i])
            sensor._enc_glitch_l = int(c.sensors.glitch_l[i])
            sensor.forced_status = int(c.sensors.forced_status[i])  # LINK_STALE too: the setter refuses what scenarios may not ask
        for i in r.choice(m, 3, replace=False).tolist():
            stuck = int(r.integers(-50, 1100)) if r.random() < 0.7 else None
            extra = float(r.uniform(0, 40)) if r.random() < 0.7 else 0.0
            dip = float(r.uniform(0, 9000)) if r.random() < 0.5 else 0.0
            c.sensors.set_gyro_stuck(i, stuck)
            c.sensors.set_gyro_extra_noise(i, extra)
            c.battery.set_dip(i, dip)
            sensors[i].set_gyro_stuck(stuck)
            sensors[i].set_gyro_extra_noise(extra)
            batteries[i].set_dip(dip)
        bc = c.battery.terminal_v()
        want_v = [b.terminal_v() for b in batteries]
        assert (_bits(bc) == _bits(want_v)).all(), f"tick {t}: terminal_v"
        sc = c.sensors.read(t * 4000, bc)
        want = [sensor.read(t * 4000, v) for sensor, v in zip(sensors, want_v)]
        for name in names:
            assert getattr(sc, name).tolist() == [getattr(w, name) for w in want], f"tick {t}: {name}"
        halves = np.round(np.random.default_rng(t).uniform(6.0, 9.0, m) * 2000.0) / 2000.0  # x.5 mV: the rounding's edge
        assert c.sensors.read(t * 4000, halves).battery_mv.tolist() == [
            sensor.read(t * 4000, float(v)).battery_mv for sensor, v in zip(sensors, halves)]
        power = np.random.default_rng(1000 + t).normal(0, 4, m)
        c.battery.draw(power, bc)
        for battery, p, v in zip(batteries, power.tolist(), want_v):
            battery.draw(p, v)
        for name in ("charge_mah", "current_a"):
            assert (_bits(getattr(c.battery, name)) == _bits([getattr(b, name) for b in batteries])).all(), f"tick {t}: {name}"
        if t % 20 == 19:
            done = np.random.default_rng(t).random(m) < 0.3
            c.finish(done)
            kept = (~done).tolist()
            bodies, batteries, sensors = ([x for x, k in zip(xs, kept) if k] for xs in (bodies, batteries, sensors))
    assert sc.status.any() and (sc.gyro_adc == 1023).any() and (sc.gyro_adc == 0).any()


def test_most_ticks_run_fused_in_c_and_give_the_single_runs_rows(monkeypatch):
    """The C kernels run whole ticks in one call (sim.batch.fused) wherever nothing needs Python; the rows are the single
    runs' (tests/test_sweep_vector.py checks every tick of its sample against single runs)."""
    pytest.importorskip("pyarrow")
    from pathlib import Path

    from sim.batch import fused
    from sweep.runner import ChunkTask, run_chunk
    from sweep.spec import load_sweep
    from sweep.vector_chunk import run_vector_chunk

    root = Path(__file__).resolve().parent.parent
    spec = load_sweep(root / "sweeps" / "push_monte_carlo.toml", members=40, settings=[("duration_s", 6.0)])
    task = ChunkTask(0, 40)
    counted = []
    real_run = fused.FusedTicks.run
    monkeypatch.setattr(fused.FusedTicks, "run", _counting(real_run, counted))
    rows = run_vector_chunk(spec, task).rows
    assert rows == run_chunk(spec, task).rows
    assert sum(counted) >= 0.9 * 1500, counted  # of the batch's 1500 ticks (6 s)


def _counting(real_run, counted):
    def run(self, *args, **kwargs):
        stop = real_run(self, *args, **kwargs)
        counted.append(stop.ticks)
        return stop
    return run


def _compiler() -> str:
    """The C compiler cffi builds with: $CC, else Python's own."""
    import sysconfig

    return os.environ.get("CC") or sysconfig.get_config_var("CC") or "cc"


def test_the_loops_over_members_run_four_doubles_wide_where_the_processor_has_avx2():
    """vk_wide.h's clones: on an x86-64 with AVX2, in a gcc build, the AVX2 clone runs, and the bit-for-bit tests here
    and in test_sweep_vector.py then test it against the scalar code; elsewhere the two-wide baseline does."""
    import platform

    flags = set()
    if platform.machine() == "x86_64":
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as cpuinfo:
            flags = {f for line in cpuinfo if line.startswith("flags") for f in line.split(":", 1)[1].split()}
    wide = "avx2" in flags and "clang" not in _compiler()
    assert kernel.lib.vk_lane_doubles() == (4 if wide else 2)


@pytest.mark.e2e  # a C toolchain build
@pytest.mark.skipif(shutil.which("clang") is None, reason="clang is not installed (.ci/run installs it)")
def test_the_kernels_build_and_load_with_clang(tmp_path):
    """CC=clang builds the kernels two wide, and they load (the load checks their sin/cos against plant.trig): clang
    14's target_clones left an exported function undefined, and the load failed."""
    code = ("from core.cbuild import exec_extension; from sim.batch import ckernel, kbuild\n"  # not an installed build's
            "module = exec_extension(kbuild.MODULE, ckernel.build(), ckernel.KernelError); ckernel.check_kernel_trig(module)\n"
            "print(module.lib.vk_lane_doubles())")
    env = {**os.environ, "CC": "clang", "NXTWAY_C_CACHE": str(tmp_path)}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, env=env, timeout=600)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["2"]
