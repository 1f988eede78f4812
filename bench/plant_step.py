"""The plant integrator's error against an independent high-order integration, its cost per tick, and a SIL run.

Run: python3 bench/plant_step.py [TICKS]

1. The reference: scipy's solve_ivp DOP853 (8th order, adaptive) on the full
   8-value state of plant.dynamics (theta, psi, their rates, phi, phi_dot,
   x_m, y_m) at rtol 1e-12, atol 1e-14; its own convergence is shown against
   rtol 1e-10 and against 4096 RK4 sub-steps.
2. One-tick errors of Body.integrate at 1, 2, 4, 8 RK4 sub-steps, from states
   of a balancing, driving and turning run, for voltage steps that excite
   every mode: none (the previous tick's voltages held), the run's own next
   voltages, full steps of the same sign on both wheels, of opposite signs,
   on one wheel only.
3. A 10 s closed loop (float LQR on the true state, kicks, a turn) at each
   sub-step count against 256: the trajectory error integration alone makes.
4. The default SIL scenario (the real firmware, quantised noisy sensors)
   at each sub-step count against 64: how far the true trajectory moves and
   when a sensor reading or a PWM first differs.
5. Cost per tick (one read_sensors() + one step()) of each sub-step count
   while balancing, and fallen and swinging freely as configured.
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np
from scipy.integrate import solve_ivp

import plant.body as body
from core.timebase import TICK_S
from plant.dynamics import make_model
from plant.gains import design_servo_gains
from plant.params import RobotParams
from plant.sim import Plant

NAMES = ("theta", "psi", "theta_dot", "psi_dot", "phi", "phi_dot", "x", "y")
UNITS = ("rad", "rad", "rad/s", "rad/s", "rad", "rad/s", "m", "m")
STEP_V = 8.0
SUBSTEP_COUNTS = (1, 2, 4, 8)
GYRO_COUNT_RAD_S = math.radians(1.0)  # GyroConfig.counts_per_dps = 1.0
ENCODER_DEG_RAD = math.radians(1.0)


def _with_substeps(n: int | None, fn):
    """Run fn with n sub-steps per tick always (None: the body's own SUBSTEPS/SUBSTEPS_FAST rule)."""
    old = body.SUBSTEPS, body.SUBSTEPS_FAST
    if n is not None:
        body.SUBSTEPS = body.SUBSTEPS_FAST = n
    try:
        return fn()
    finally:
        body.SUBSTEPS, body.SUBSTEPS_FAST = old


# --- the balancing run the states and the cost come from ------------------------------------------


def _balancing_run(ticks: int, seed: int = 1) -> tuple[list[tuple[int, int]], list[tuple[tuple[float, ...], float, float]]]:
    """A float LQR on the true state balancing, pushed each 2 s, driving from 4 s and turning from 6 s.

    Returns the PWM duties of each tick and (state at the tick's start, v_l, v_r of the tick before)."""
    g = design_servo_gains()
    p = Plant(seed=seed)
    p.release(0.02)
    b = p.body
    e = 0.0
    pwms: list[tuple[int, int]] = []
    states: list[tuple[tuple[float, ...], float, float]] = []
    for k in range(ticks):
        p.read_sensors()
        if k % 500 == 100:
            p.set_external(force_n=1.5)
        elif k % 500 == 101:
            p.set_external()
        states.append(((b.theta_rad, b.psi_rad, b.theta_dot_rad_s, b.psi_dot_rad_s, b.phi_rad, b.phi_dot_rad_s,
                        b.x_m, b.y_m), b.v_l_v, b.v_r_v))
        drive = k > 1000
        ref = 0.01 * max(0, k - 1000)
        x = (b.theta_rad - ref, b.psi_rad, b.theta_dot_rad_s - (2.5 if drive else 0.0), b.psi_dot_rad_s)
        u = -sum(kf * xi for kf, xi in zip(g.k_f, x)) + g.k_i * e
        e -= TICK_S * x[0]
        pwm = int(max(-100.0, min(100.0, u / (body.BATTERY_GAIN * 1000 * p.battery_v() - body.BATTERY_OFFSET_V) * 100)))
        turn = 15 if k > 1500 else 0
        pwms.append((pwm + turn, pwm - turn))
        p.step(pwm + turn, pwm - turn)
    assert not p.fallen, "the bench's balancer lost the robot"
    return pwms, states


def cost_us(pwms: list[tuple[int, int]], fall_angle_rad: float = 0.9, tilt: float = 0.02) -> tuple[float, bool]:
    """Mean wall time of one read_sensors() + one step() per tick replaying recorded PWM duties (and the
    bench's pushes, so a balancing run replays exactly), and whether the robot ended fallen."""
    p = Plant(seed=1, fall_angle_rad=fall_angle_rad)
    p.release(tilt)
    t0 = time.perf_counter()
    for k, (pwm_l, pwm_r) in enumerate(pwms):
        p.read_sensors()
        if k % 500 == 100:
            p.set_external(force_n=1.5)
        elif k % 500 == 101:
            p.set_external()
        p.step(pwm_l, pwm_r)
    return (time.perf_counter() - t0) / len(pwms) * 1e6, p.fallen


# --- one tick against the reference ---------------------------------------------------------------


def _reference_rhs(params: RobotParams, v_l: float, v_r: float):
    """d/dt of the 8-value state on a flat floor under constant voltages: the plant's equations, for solve_ivp."""
    accel, inputs = make_model(params)
    u = inputs(v_l, v_r, 0.0, 0.0, 0.0)
    radius = params.R

    def rhs(_t: float, y: np.ndarray) -> list[float]:
        _, ps, td, pd, ph, fd, _, _ = y.tolist()
        a_t, a_p, a_f = accel(ps, td, pd, fd, *u, 0.0, 1.0)
        return [td, pd, a_t, a_p, fd, a_f, radius * td * math.cos(ph), radius * td * math.sin(ph)]

    return rhs


def reference_tick(state: tuple[float, ...], v_l: float, v_r: float, rtol: float = 1e-12, atol: float = 1e-14,
                   params: RobotParams | None = None) -> tuple[float, ...]:
    """The state one tick on, by DOP853 at the given tolerances (the independent reference)."""
    sol = solve_ivp(_reference_rhs(params or RobotParams(), v_l, v_r), (0.0, TICK_S), list(state),
                    method="DOP853", rtol=rtol, atol=atol)
    assert sol.success, sol.message
    return tuple(float(v) for v in sol.y[:, -1])


def body_tick(state: tuple[float, ...], v_l: float, v_r: float, substeps: int) -> tuple[float, ...]:
    """The state one tick on by Body.integrate at `substeps` RK4 sub-steps."""
    q = body.Body(fall_angle_rad=math.inf)
    th, ps, td, pd, ph, fd, x, y = state
    q.set_state(psi_rad=ps, psi_dot_rad_s=pd, theta_rad=th, theta_dot_rad_s=td, phi_rad=ph, phi_dot_rad_s=fd)
    q.x_m, q.y_m = x, y
    _with_substeps(substeps, lambda: q.integrate(v_l, v_r))
    return (q.theta_rad, q.psi_rad, q.theta_dot_rad_s, q.psi_dot_rad_s, q.phi_rad, q.phi_dot_rad_s, q.x_m, q.y_m)


def _step_cases(v_l0: float, v_r0: float, v_l1: float, v_r1: float) -> dict[str, list[tuple[float, float]]]:
    """The voltages of the next tick from the run's previous (v_l0, v_r0) and next (v_l1, v_r1) ones: the
    previous held, the run's own step, and steps of each kind to +-STEP_V."""
    s = STEP_V
    return {
        "held": [(v_l0, v_r0)],
        "the run's": [(v_l1, v_r1)],
        "same sign": [(s, s), (-s, -s)],
        "opposite": [(s, -s), (-s, s)],
        "one wheel": [(s, v_r0), (-s, v_r0), (v_l0, s), (v_l0, -s)],
    }


def step_cases(ticks: int = 3000, every: int = 10) -> list[tuple[str, tuple[float, ...], float, float]]:
    """(kind, start state, v_l, v_r) for every `every`-th state of the balancing run, x, y moved to 0."""
    _, states = _balancing_run(ticks)
    out = []
    for k in range(every, len(states) - 1, every):
        state, v_l0, v_r0 = states[k]
        start = state[:6] + (0.0, 0.0)
        for kind, volts in _step_cases(v_l0, v_r0, *states[k + 1][1:]).items():
            out.extend((kind, start, v_l, v_r) for v_l, v_r in volts)
    return out


def _worst(a: list[tuple[float, ...]], b: list[tuple[float, ...]]) -> list[float]:
    return [max(abs(u[i] - v[i]) for u, v in zip(a, b)) for i in range(len(NAMES))]


def one_tick_table(cases, substep_counts=SUBSTEP_COUNTS) -> tuple[dict, dict]:
    """Max abs one-tick error per component, per sub-step count and step kind, against DOP853; and the
    reference's own convergence (DOP853 at rtol 1e-10 and 4096 RK4 sub-steps, against DOP853 at 1e-12)."""
    refs = [reference_tick(s, vl, vr) for _, s, vl, vr in cases]
    conv = {
        "DOP853 rtol 1e-10": _worst([reference_tick(s, vl, vr, 1e-10, 1e-12) for _, s, vl, vr in cases], refs),
        "RK4 4096 sub-steps": _worst([body_tick(s, vl, vr, 4096) for _, s, vl, vr in cases[::7]], refs[::7]),
    }
    kinds = list(dict.fromkeys(k for k, *_ in cases))
    table = {}
    for n in substep_counts:
        ends = [body_tick(s, vl, vr, n) for _, s, vl, vr in cases]
        for kind in kinds:
            idx = [i for i, c in enumerate(cases) if c[0] == kind]
            table[n, kind] = _worst([ends[i] for i in idx], [refs[i] for i in idx])
        table[n, "all"] = _worst(ends, refs)
    return table, conv


# --- a 10 s closed loop, float control on the true state -----------------------------------------


def _closed_loop(substeps: int, seconds: float) -> list[tuple[float, ...]]:
    """Float LQR on the true state (no quantisation), a full-voltage kick each second, turning from 4 s:
    the 8-value state each tick."""
    g = design_servo_gains()
    b = body.Body(fall_angle_rad=math.inf)
    b.set_state(psi_rad=0.05)
    e = 0.0
    out = []

    def go():
        nonlocal e
        for k in range(int(seconds / TICK_S)):
            x = (b.theta_rad, b.psi_rad, b.theta_dot_rad_s, b.psi_dot_rad_s)
            v = max(-8.0, min(8.0, -sum(kf * xi for kf, xi in zip(g.k_f, x)) + g.k_i * e))
            e -= TICK_S * x[0]
            if k % 250 == 100:
                v = 8.0
            turn = 1.5 if k >= 1000 else 0.0
            b.integrate(v + turn, v - turn)
            out.append((b.theta_rad, b.psi_rad, b.theta_dot_rad_s, b.psi_dot_rad_s, b.phi_rad, b.phi_dot_rad_s, b.x_m, b.y_m))

    _with_substeps(substeps, go)
    return out


def closed_loop_errors(substeps: int, reference: list[tuple[float, ...]], seconds: float = 10.0) -> list[float]:
    """Max abs error per component over the closed loop at `substeps` against the reference run."""
    return _worst(_closed_loop(substeps, seconds), reference)


# --- a SIL run ----------------------------------------------------------------------------------


def sil_trajectory(substeps: int, duration_s: float = 20.0) -> tuple[list[tuple[float, ...]], list[tuple], list[tuple[int, int]]]:
    """The default scenario in SIL (firmware_py) at `substeps`: true (theta, psi, psi_dot, phi, x, y),
    sensor samples and PWM duties per tick."""
    from sim.run import make_firmware
    from sim.scenario import default_scenario
    from sim.sil import SilHal
    from sim.world import CommandSchedule, World

    scenario = default_scenario().with_run_overrides(duration_s)
    world = World(scenario)
    hal = SilHal(world, CommandSchedule(scenario))
    fw = make_firmware(scenario.firmware)
    truth, samples, pwms = [], [], []

    def go():
        for _ in range(scenario.ticks):
            rec = fw.tick(hal)
            t = hal.truth
            truth.append((t.theta_rad, t.psi_rad, t.psi_dot_rad_s, t.phi_rad, t.x_m, t.y_m))
            s = rec.sensor
            samples.append((s.gyro_adc, s.enc_l_deg, s.enc_r_deg))
            pwms.append((rec.actuator.pwm_l, rec.actuator.pwm_r))

    _with_substeps(substeps, go)
    return truth, samples, pwms


def sil_divergence(substeps: int, reference: tuple) -> dict[str, float | int | None]:
    """How a SIL run at `substeps` differs from the reference run: worst true-state gaps, first tick with a
    different sensor sample or PWM, and how many ticks have a different PWM."""
    truth, samples, pwms = sil_trajectory(substeps)
    rt, rs, rp = reference
    gaps = [max(abs(a[i] - b[i]) for a, b in zip(truth, rt)) for i in range(4)]
    pos = max(math.hypot(a[4] - b[4], a[5] - b[5]) for a, b in zip(truth, rt))
    first_sample = next((k for k, (a, b) in enumerate(zip(samples, rs)) if a != b), None)
    first_pwm = next((k for k, (a, b) in enumerate(zip(pwms, rp)) if a != b), None)
    return {"theta": gaps[0], "psi": gaps[1], "psi_dot": gaps[2], "phi": gaps[3], "xy": pos,
            "first_sample_tick": first_sample, "first_pwm_tick": first_pwm,
            "pwm_ticks": sum(a != b for a, b in zip(pwms, rp))}


# --- report ----------------------------------------------------------------------------------------


def _row(label: str, errs: list[float]) -> str:
    return f"| {label} | " + " | ".join(f"{e:.1e}" for e in errs) + " |"


def main(ticks: int) -> None:
    cases = step_cases()
    print(f"one tick from {len(cases)} (state, voltage) cases of a balancing/driving/turning run, steps to +-{STEP_V:g} V;")
    print("max abs error against DOP853 (rtol 1e-12, atol 1e-14) per component:")
    print("| sub-steps, steps | " + " | ".join(f"{n} [{u}]" for n, u in zip(NAMES, UNITS)) + " |")
    print("|---" * (len(NAMES) + 1) + "|")
    table, conv = one_tick_table(cases)
    for key, errs in table.items():
        print(_row(f"{key[0]}, {key[1]}", errs))
    for label, errs in conv.items():
        print(_row(f"reference check: {label}", errs))
    print(f"(gyro count = {GYRO_COUNT_RAD_S:.2e} rad/s, encoder degree = {ENCODER_DEG_RAD:.2e} rad = "
          f"{RobotParams().R * ENCODER_DEG_RAD:.1e} m of floor)")

    ref_loop = _closed_loop(256, 10.0)
    print("10 s closed loop (float LQR on the true state, 8 V kick each second, turning from 4 s), max abs error")
    print("against the same run at 256 sub-steps:")
    print("| sub-steps | " + " | ".join(f"{n} [{u}]" for n, u in zip(NAMES, UNITS)) + " |")
    print("|---" * (len(NAMES) + 1) + "|")
    for n in SUBSTEP_COUNTS:
        print(_row(str(n), closed_loop_errors(n, ref_loop)))

    reference = sil_trajectory(64)
    steps = sorted(max(abs(a[0] - b[0]), abs(a[1] - b[1])) for a, b in zip(reference[2], reference[2][1:]))
    print(f"default SIL scenario (20 s, firmware_py, seed 1): PWM change per tick median {steps[len(steps) // 2]}, "
          f"99th percentile {steps[len(steps) * 99 // 100]}, max {steps[-1]};")
    print("true state and firmware I/O against the same run at 64 sub-steps:")
    print("| sub-steps | theta [rad] | psi [rad] | psi_dot [rad/s] | phi [rad] | x, y [m] | first sample differs | first PWM differs | "
          "ticks with another PWM |")
    print("|---|---|---|---|---|---|---|---|---|")
    for n in SUBSTEP_COUNTS + (128,):
        d = sil_divergence(n, reference)
        print(f"| {n} | {d['theta']:.1e} | {d['psi']:.1e} | {d['psi_dot']:.1e} | {d['phi']:.1e} | {d['xy']:.1e} | "
              f"{d['first_sample_tick']} | {d['first_pwm_tick']} | {d['pwm_ticks']} of {len(reference[2])} |")

    print(f"cost per tick (read_sensors + step) balancing, {ticks} ticks, best of 3:")
    for n in SUBSTEP_COUNTS:
        pwms = _with_substeps(n, lambda: _balancing_run(ticks)[0])
        runs = [_with_substeps(n, lambda pwms=pwms: cost_us(pwms)) for _ in range(3)]
        assert not any(fell for _, fell in runs), "the replayed balancing run fell: the replay is not exact"
        print(f"  {n} sub-steps: {min(us for us, _ in runs):.2f} us")
    swing = [(((k // 25) % 9 - 4) * 20,) * 2 for k in range(ticks)]
    print(f"  as configured: fallen {cost_us(swing, tilt=1.0)[0]:.2f} us, swinging freely (fall disabled, "
          f"{body.SUBSTEPS_FAST} sub-steps) {cost_us(swing, math.inf, 0.5)[0]:.2f} us")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 20000)
