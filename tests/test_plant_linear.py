"""The linear model: E..K and A1..B2 agree with each other and with the nonlinear model's Jacobian."""

from __future__ import annotations

import numpy as np
import pytest

from plant.dynamics import derivatives
from plant.linear import matrices, state_space
from plant.params import RobotParams

PARAM_SETS = [
    RobotParams(),
    RobotParams.from_mapping({"fw": 0.01, "M": 0.8, "L": 0.1, "n": 1.5, "Jm": 3e-5}),
]


@pytest.mark.parametrize("params", PARAM_SETS)
def test_state_space_solves_eq_3_29_and_3_30(params):
    """A1, B1 from the closed forms of 3.34 equal E^-1 (-G, -F; H), A2, B2 equal I^-1 (-J; K)."""
    mats = matrices(params)
    A1, B1, A2, B2 = state_space(params)
    E_inv = np.linalg.inv(mats["E"])
    np.testing.assert_allclose(A1[2:, :2], -E_inv @ mats["G"], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(A1[2:, 2:], -E_inv @ mats["F"], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(B1[2:, :], E_inv @ mats["H"], rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(A1[:2], [[0, 0, 1, 0], [0, 0, 0, 1]])
    np.testing.assert_array_equal(B1[:2], 0.0)
    assert A2[1, 1] == pytest.approx(-mats["J"] / mats["I"], rel=1e-14)
    assert B2[1, 1] == pytest.approx(mats["K"] / mats["I"], rel=1e-14)
    assert B2[1, 0] == -B2[1, 1]


def test_default_model_has_the_published_structure():
    A1, B1, _, _ = state_space()
    assert A1[2, 1] < 0 < A1[3, 1]
    assert A1[2, 2] == pytest.approx(-A1[2, 3])
    assert A1[3, 2] == pytest.approx(-A1[3, 3])
    assert B1[2, 0] > 0 > B1[3, 0]


def _jacobian(params: RobotParams, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Central finite differences of the nonlinear derivatives at the upright rest state."""
    zero = np.zeros(8)
    jx = np.zeros((8, 8))
    for j in range(8):
        dx = np.zeros(8)
        dx[j] = eps
        jx[:, j] = (np.array(derivatives(zero + dx, 0.0, 0.0, params)) - np.array(derivatives(zero - dx, 0.0, 0.0, params))) / (2 * eps)
    ju = np.zeros((8, 2))
    for j in range(2):
        du = [0.0, 0.0]
        du[j] = eps
        plus = np.array(derivatives(zero, du[0], du[1], params))
        minus = np.array(derivatives(zero, -du[0], -du[1], params))
        ju[:, j] = (plus - minus) / (2 * eps)
    return jx, ju


@pytest.mark.parametrize("params", PARAM_SETS)
def test_nonlinear_jacobian_at_upright_equals_the_linear_model(params):
    A1, B1, A2, B2 = state_space(params)
    jx, ju = _jacobian(params)
    x1, x2 = [0, 1, 2, 3], [4, 5]
    np.testing.assert_allclose(jx[np.ix_(x1, x1)], A1, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(jx[np.ix_(x2, x2)], A2, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(ju[x1], B1, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(ju[x2], B2, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(jx[np.ix_(x1, x2)], 0.0, atol=1e-9)
    np.testing.assert_allclose(jx[np.ix_(x2, x1)], 0.0, atol=1e-9)


def test_nonlinear_model_departs_from_linear_at_large_tilt():
    """At 0.5 rad the gravity term is MgL sin(psi), not MgL psi: the models must differ there."""
    A1, _, _, _ = state_space()
    state = [0.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    nonlinear = np.array(derivatives(state, 0.0, 0.0))[[2, 3]]
    linear = A1[2:, 1] * 0.5
    assert abs(nonlinear[1] - linear[1]) > 0.02 * abs(linear[1])


def test_floor_position_follows_heading():
    state = [0.0, 0.0, 2.0, 0.0, np.pi / 2, 0.0, 0.0, 0.0]
    d = derivatives(state, 0.0, 0.0)
    assert d[6] == pytest.approx(0.0, abs=1e-15)
    assert d[7] == pytest.approx(0.04 * 2.0)
