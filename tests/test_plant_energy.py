"""Energy (T1 + T2 + U of eqs. 3.6-3.8) through the Plant's own integrator: conserved without losses, else falling."""

from __future__ import annotations

import math

import pytest

from plant.dynamics import energy
from plant.params import RobotParams
from plant.sim import Plant

TICKS_10_S = 2500
# Kb = 0 (no back-EMF) is below the range a parameters file may set (docs/robot-parameters.md), so the
# loss-free models are built directly, not through the validating with_changes().
LOSS_FREE = RobotParams(Kb=0.0, fm=0.0, fw=0.0)


def _swing(params: RobotParams) -> list[float]:
    """Energy each tick over 10 s of free swinging (no floor, no voltage) from a tilted, turning start."""
    plant = Plant(params, fall_angle_rad=math.inf)
    plant.set_state(psi_rad=0.3, theta_dot_rad_s=1.0, phi_dot_rad_s=2.0)
    energies = []
    for _ in range(TICKS_10_S + 1):
        t = plant.truth()
        energies.append(energy((t.theta_rad, t.psi_rad, t.theta_dot_rad_s, t.psi_dot_rad_s, t.phi_rad, t.phi_dot_rad_s, t.x_m, t.y_m), params))
        plant.step(0, 0)
    return energies


def test_energy_is_conserved_without_friction_and_back_emf():
    params = LOSS_FREE
    energies = _swing(params)
    e0 = energies[0]
    assert max(abs(e - e0) for e in energies) <= 1e-6 * abs(e0)


def test_swing_goes_through_large_angles():
    params = LOSS_FREE
    plant = Plant(params, fall_angle_rad=math.inf)
    plant.set_state(psi_rad=0.3, theta_dot_rad_s=1.0, phi_dot_rad_s=2.0)
    psis = []
    for _ in range(TICKS_10_S):
        plant.step(0, 0)
        psis.append(plant.truth().psi_rad)
    assert max(abs(p) for p in psis) > math.pi / 2


@pytest.mark.parametrize(
    "changes",
    [{}, {"Kb": 0.0, "fm": 0.0, "fw": 0.01}, {"Kb": 0.0, "fm": 0.0022}, {"fm": 0.0, "fw": 0.0}],
    ids=["seed", "wheel friction only", "motor friction only", "back-EMF only"],
)
def test_energy_only_decreases_with_losses(changes):
    params = RobotParams(**changes)
    energies = _swing(params)
    rounding = 1e-12 * abs(energies[0])
    assert all(b <= a + rounding for a, b in zip(energies, energies[1:]))
    assert energies[-1] < energies[0] - 0.1 * abs(energies[0])
    # strictly falling while it still moves: over every 0.1 s of the first second
    assert all(energies[k + 25] < energies[k] for k in range(0, 250, 25))
