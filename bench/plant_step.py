"""Per-tick cost of the plant (one read_sensors() + one step()) and the integrator's error.

Run: python3 bench/plant_step.py [TICKS]   (prints the error against 128 sub-steps per tick and us per tick)
"""

from __future__ import annotations

import math
import sys
import time

import plant.body as body
from firmware_py.timebase import TICK_S
from plant.gains import design_servo_gains
from plant.sim import Plant


def _balanced_pwm(ticks: int) -> list[tuple[int, int]]:
    """PWM duties of a balancing run (float LQR from the true state, a push each 2 s, driving after 10 s)."""
    g = design_servo_gains()
    p = Plant(seed=1)
    p.release(0.02)
    e = 0.0
    out = []
    for k in range(ticks):
        p.read_sensors()
        if k % 500 == 100:
            p.set_external(force_n=1.5)
        elif k % 500 == 101:
            p.set_external()
        ref = 0.01 * max(0, k - 2500)
        b = p.body
        x = (b.theta_rad - ref, b.psi_rad, b.theta_dot_rad_s - (2.5 if k > 2500 else 0.0), b.psi_dot_rad_s)
        u = -sum(kf * xi for kf, xi in zip(g.k_f, x)) + g.k_i * e
        e -= TICK_S * x[0]
        pwm = int(max(-100.0, min(100.0, u / (body.BATTERY_GAIN * 1000 * p.battery_v() - body.BATTERY_OFFSET_V) * 100)))
        out.append((pwm, pwm - 3))
        p.step(pwm, pwm - 3)
    assert not p.fallen, "the bench's balancer lost the robot"
    return out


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


def _float_control(k_f, k_i):
    """A float balancer like facts section 1 without PWM quantization: motor volts from the true state."""
    e = [0.0]

    def control(p: Plant) -> float:
        b = p.body
        x = (b.theta_rad, b.psi_rad, b.theta_dot_rad_s, b.psi_dot_rad_s)
        u = -sum(k * xi for k, xi in zip(k_f, x)) + k_i * e[0]
        e[0] -= TICK_S * b.theta_rad
        return max(-8.0, min(8.0, u))

    return control


def _with_substeps(n: int | None, fn):
    """Run fn with n sub-steps per tick always (None: the body's own SUBSTEPS/SUBSTEPS_FAST rule)."""
    old = body.SUBSTEPS, body.SUBSTEPS_FAST
    if n is not None:
        body.SUBSTEPS = body.SUBSTEPS_FAST = n
    try:
        return fn()
    finally:
        body.SUBSTEPS, body.SUBSTEPS_FAST = old


def _closed_loop(substeps: int | None, seconds: float) -> list[tuple[float, float, float, float]]:
    g = design_servo_gains()
    ctl = _float_control(g.k_f, g.k_i)
    p = Plant(fall_angle_rad=math.inf)
    p.release(0.05)
    out = []

    def go():
        b = p.body
        for k in range(int(seconds / TICK_S)):
            v = ctl(p)
            if k % 250 == 100:
                v = 8.0
            b.integrate(v, v)
            out.append((b.theta_rad, b.psi_rad, b.theta_dot_rad_s, b.psi_dot_rad_s))

    _with_substeps(substeps, go)
    return out


def closed_loop_errors(substeps: int | None, reference: int = 128, seconds: float = 5.0) -> tuple[float, ...]:
    """Max abs error of (theta, psi, theta_dot, psi_dot) over a closed-loop run (float LQR control,
    a full-voltage kick each second) against the same run with `reference` sub-steps per tick."""
    ref = _closed_loop(reference, seconds)
    test = _closed_loop(substeps, seconds)
    return tuple(max(abs(a[i] - b[i]) for a, b in zip(ref, test)) for i in range(4))


def one_tick_errors(substeps: int | None, reference: int = 128) -> tuple[float, ...]:
    """Max abs error of one 4 ms tick from states along a swinging run with full-voltage steps."""
    states = []
    p = body.Body(fall_angle_rad=math.inf)
    p.set_state(psi_rad=0.3)
    for k in range(500):
        v = 8.0 if (k // 20) % 2 else -8.0
        states.append((p.theta_rad, p.psi_rad, p.theta_dot_rad_s, p.psi_dot_rad_s, p.phi_rad, p.phi_dot_rad_s, v))
        p.integrate(v, -v)
    worst = [0.0] * 4
    for th, ps, td, pd, ph, fd, v in states:
        ends = []
        for n in (substeps, reference):
            q = body.Body(fall_angle_rad=math.inf)
            q.set_state(psi_rad=ps, psi_dot_rad_s=pd, theta_rad=th, theta_dot_rad_s=td, phi_rad=ph, phi_dot_rad_s=fd)
            _with_substeps(n, lambda: q.integrate(v, -v))
            ends.append((q.theta_rad, q.psi_rad, q.theta_dot_rad_s, q.psi_dot_rad_s))
        for i in range(4):
            worst[i] = max(worst[i], abs(ends[0][i] - ends[1][i]))
    return tuple(worst)


if __name__ == "__main__":
    ticks = int(sys.argv[1]) if len(sys.argv) > 1 else 50000
    names = ("theta", "psi", "theta_dot", "psi_dot")
    for n in (1, 2, 4, None):
        scheme = f"substeps={n} (h={4 / n:g} ms)" if n else f"as configured ({body.SUBSTEPS}, {body.SUBSTEPS_FAST} above {body.FAST_RATE_RAD_S:g} rad/s)"
        for label, errs in (("one tick", one_tick_errors(n)), ("5 s closed loop", closed_loop_errors(n))):
            text = ", ".join(f"{name} {err:.1e}" for name, err in zip(names, errs))
            print(f"{scheme} {label}: max abs error vs 128 sub-steps: {text}")
    pwms = _balanced_pwm(ticks)
    swing = [(((k // 25) % 9 - 4) * 20,) * 2 for k in range(ticks)]
    balancing, fell = cost_us(pwms)
    assert not fell, "the replayed balancing run fell: the replay is not exact"
    print(f"cost per tick (read_sensors + step), {ticks} ticks: balancing {balancing:.2f} us, "
          f"fallen {cost_us(swing, tilt=1.0)[0]:.2f} us, "
          f"swinging freely (fall disabled, {body.SUBSTEPS_FAST} sub-steps) {cost_us(swing, math.inf, 0.5)[0]:.2f} us")
