"""The floor position x, y of eq. 3.2 (x_dot = R theta_dot cos phi, y_dot = R theta_dot sin phi), integrated with the state."""

from __future__ import annotations

import math

import pytest
from scipy.integrate import solve_ivp

import plant.body as body
from core.timebase import TICK_S
from plant.body import Body
from plant.dynamics import derivatives
from plant.params import RobotParams

# without back-EMF and friction, upright (psi = 0 exactly) and unpowered, theta_dot and phi_dot stay exactly
# constant: the axle centre runs on a circle of radius R theta_dot / phi_dot
LOSS_FREE = RobotParams(Kb=0.0, fm=0.0, fw=0.0)
TICKS_10_S = 2500


def _reference_tick(state: tuple[float, ...], v_l: float, v_r: float) -> list[float]:
    """The 8-value state one tick on by DOP853 at tight tolerances (as bench/plant_step.py's reference)."""
    sol = solve_ivp(lambda _t, y: derivatives(y, v_l, v_r), (0.0, TICK_S), state, method="DOP853", rtol=1e-12, atol=1e-14)
    assert sol.success
    return list(sol.y[:, -1])


def _circle(theta_dot: float, phi_dot: float, t_s: float) -> tuple[float, float]:
    r = LOSS_FREE.R * theta_dot / phi_dot
    return r * math.sin(phi_dot * t_s), r * (1.0 - math.cos(phi_dot * t_s))


@pytest.mark.parametrize("phi_dot", [6.0, -3.0, 12.0], ids=["2 sub-steps", "turning right", "8 sub-steps (fast yaw)"])
def test_constant_turn_follows_the_exact_circle(phi_dot):
    b = Body(LOSS_FREE, fall_angle_rad=math.inf)
    b.set_state(theta_dot_rad_s=20.0, phi_dot_rad_s=phi_dot)
    worst_m = 0.0
    for k in range(1, TICKS_10_S + 1):
        b.step(0, 0, battery_v=8.0, held=False)
        x, y = _circle(20.0, phi_dot, k * TICK_S)
        worst_m = max(worst_m, math.hypot(b.x_m - x, b.y_m - y))
    assert (b.psi_rad, b.theta_dot_rad_s, b.phi_dot_rad_s) == (0.0, 20.0, phi_dot)
    # moving by the mean heading of each tick (the old update) is 6.4e-6 m off at 6 rad/s, 1.3e-5 m at 12 rad/s
    assert worst_m < 1e-9


def test_one_tick_drive_step_while_turning_matches_the_high_order_reference(monkeypatch):
    # opposite-sign full steps while turning and driving: theta and phi accelerate at once
    monkeypatch.setattr(body, "SUBSTEPS", 8)
    worst_m = 0.0
    for phi_dot in (-6.0, -2.0, 2.0, 6.0):
        for v_l, v_r in ((8.0, -8.0), (-8.0, 8.0), (8.0, 0.0)):
            start = (1.0, 0.02, 3.0, -0.1, 0.4, phi_dot, 0.0, 0.0)
            b = Body(fall_angle_rad=math.inf)
            b.set_state(theta_rad=1.0, psi_rad=0.02, theta_dot_rad_s=3.0, psi_dot_rad_s=-0.1, phi_rad=0.4, phi_dot_rad_s=phi_dot)
            b.integrate(v_l, v_r)
            ref = _reference_tick(start, v_l, v_r)
            worst_m = max(worst_m, abs(b.x_m - ref[6]), abs(b.y_m - ref[7]))
    # the mean-heading update is 1.1e-6 m off here whatever the sub-steps
    assert worst_m < 1e-8


def test_lying_body_rolls_out_on_its_arc():
    b = Body(fall_angle_rad=0.9)
    b.set_state(psi_rad=1.0, theta_dot_rad_s=20.0, phi_dot_rad_s=10.0)
    b.step(0, 0, battery_v=8.0, held=False)
    assert b.fallen
    x0, y0, phi0 = b.x_m, b.y_m, b.phi_rad
    r = LOSS_FREE.R * b.theta_dot_rad_s / b.phi_dot_rad_s
    for _ in range(250):
        b.step(0, 0, battery_v=8.0, held=False)
    assert b.phi_dot_rad_s < 1e-6 * 10.0
    # theta and phi decay together: every tick's roll is an arc of the same circle
    assert b.x_m - x0 == pytest.approx(r * (math.sin(b.phi_rad) - math.sin(phi0)), abs=1e-12)
    assert b.y_m - y0 == pytest.approx(r * (math.cos(phi0) - math.cos(b.phi_rad)), abs=1e-12)
