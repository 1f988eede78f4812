"""Per-tick cost of the plant (one read_sensors() + one step()) and the integrator's error.

Run: python3 bench/plant_step.py   (prints us per tick and the error against a 64x finer step)
"""

from __future__ import annotations

import math
import sys
import time

import plant.sim as sim
from plant.gains import design_servo_gains
from plant.sim import Plant


def cost_us(ticks: int = 50000) -> float:
    """Mean wall time of read_sensors() + step() per tick while swinging under a PWM pattern."""
    p = Plant(fall_angle_rad=math.inf)
    p.release(0.05)
    t0 = time.perf_counter()
    for k in range(ticks):
        p.read_sensors()
        p.step(((k // 25) % 9 - 4) * 20, ((k // 31) % 9 - 4) * 20)
    return (time.perf_counter() - t0) / ticks * 1e6


def _float_control(k_f, k_i):
    """A float balancer like facts section 1 without PWM quantization: motor volts from the true state."""
    e = [0.0]

    def control(p: Plant) -> float:
        x = (p._theta, p._psi, p._theta_dot, p._psi_dot)
        u = -sum(k * xi for k, xi in zip(k_f, x)) + k_i * e[0]
        e[0] -= sim.TICK_S * p._theta
        return max(-8.0, min(8.0, u))

    return control


def _with_substeps(n: int, fn):
    old = sim.SUBSTEPS
    sim.SUBSTEPS = n
    try:
        return fn()
    finally:
        sim.SUBSTEPS = old


def _closed_loop(substeps: int, seconds: float) -> list[tuple[float, float, float, float]]:
    g = design_servo_gains()
    ctl = _float_control(g.k_f, g.k_i)
    p = Plant(fall_angle_rad=math.inf)
    p.release(0.05)
    out = []

    def go():
        for k in range(int(seconds / sim.TICK_S)):
            v = ctl(p)
            if k % 250 == 100:
                v = 8.0
            p._integrate(v, v)
            out.append((p._theta, p._psi, p._theta_dot, p._psi_dot))

    _with_substeps(substeps, go)
    return out


def closed_loop_errors(substeps: int, reference: int = 128, seconds: float = 5.0) -> tuple[float, ...]:
    """Max abs error of (theta, psi, theta_dot, psi_dot) over a closed-loop run (float LQR control,
    a full-voltage kick each second) against the same run with `reference` sub-steps per tick."""
    ref = _closed_loop(reference, seconds)
    test = _closed_loop(substeps, seconds)
    return tuple(max(abs(a[i] - b[i]) for a, b in zip(ref, test)) for i in range(4))


def one_tick_errors(substeps: int, reference: int = 128) -> tuple[float, ...]:
    """Max abs error of one 4 ms tick from states along a swinging run with full-voltage steps."""
    states = []
    p = Plant(fall_angle_rad=math.inf)
    p.release(0.3)
    for k in range(500):
        v = 8.0 if (k // 20) % 2 else -8.0
        states.append((p._theta, p._psi, p._theta_dot, p._psi_dot, p._phi, p._phi_dot, v))
        p._integrate(v, -v)
    worst = [0.0] * 4
    for st in states:
        ends = []
        for n in (substeps, reference):
            q = Plant(fall_angle_rad=math.inf)
            q._theta, q._psi, q._theta_dot, q._psi_dot, q._phi, q._phi_dot, v = st
            _with_substeps(n, lambda: q._integrate(v, -v))
            ends.append((q._theta, q._psi, q._theta_dot, q._psi_dot))
        for i in range(4):
            worst[i] = max(worst[i], abs(ends[0][i] - ends[1][i]))
    return tuple(worst)


if __name__ == "__main__":
    ticks = int(sys.argv[1]) if len(sys.argv) > 1 else 50000
    names = ("theta", "psi", "theta_dot", "psi_dot")
    for n in (1, 2, 4):
        for label, errs in (("one tick", one_tick_errors(n)), ("5 s closed loop", closed_loop_errors(n))):
            text = ", ".join(f"{name} {err:.1e}" for name, err in zip(names, errs))
            print(f"substeps={n} (h={4 / n:g} ms) {label}: max abs error vs 128 sub-steps: {text}")
    print(f"SUBSTEPS={sim.SUBSTEPS}: {cost_us(ticks):.2f} us per tick (read_sensors + step), {ticks} ticks")
