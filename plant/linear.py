"""The linear model at the upright equilibrium: E..K of eqs. 3.29-3.30 and A1, B1, A2, B2 of 3.32-3.35."""

from __future__ import annotations

import numpy as np

from plant.params import RobotParams


def matrices(params: RobotParams | None = None) -> dict[str, np.ndarray | float]:
    """E, F, G, H (2x2 arrays, eq. 3.29) and I, J, K (floats, eq. 3.30) for the given parameters."""
    p = params or RobotParams()
    a, b = p.alpha, p.beta
    n2jm = p.n**2 * p.Jm
    e11 = (2 * p.m + p.M) * p.R**2 + 2 * p.Jw + 2 * n2jm
    e12 = p.M * p.L * p.R - 2 * n2jm
    e22 = p.M * p.L**2 + p.Jpsi + 2 * n2jm
    return {
        "E": np.array([[e11, e12], [e12, e22]]),
        "F": 2.0 * np.array([[b + p.fw, -b], [-b, b]]),
        "G": np.array([[0.0, 0.0], [0.0, -p.M * p.g * p.L]]),
        "H": np.array([[a, a], [-a, -a]]),
        "I": 0.5 * p.m * p.W**2 + p.Jphi + p.W**2 / (2 * p.R**2) * (p.Jw + n2jm),
        "J": p.W**2 / (2 * p.R**2) * (b + p.fw),
        "K": p.W / (2 * p.R) * a,
    }


def state_space(params: RobotParams | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(A1, B1, A2, B2): x1 = (theta, psi, theta_dot, psi_dot), x2 = (phi, phi_dot), u = (v_l, v_r)."""
    p = params or RobotParams()
    mats = matrices(p)
    E = mats["E"]
    a, b, fw = p.alpha, p.beta, p.fw
    det = E[0, 0] * E[1, 1] - E[0, 1] ** 2
    gml = p.g * p.M * p.L
    A1 = np.zeros((4, 4))
    A1[0, 2] = A1[1, 3] = 1.0
    A1[2, 1] = -gml * E[0, 1] / det
    A1[3, 1] = gml * E[0, 0] / det
    A1[2, 2] = -2 * ((b + fw) * E[1, 1] + b * E[0, 1]) / det
    A1[3, 2] = 2 * ((b + fw) * E[0, 1] + b * E[0, 0]) / det
    A1[2, 3] = 2 * b * (E[1, 1] + E[0, 1]) / det
    A1[3, 3] = -2 * b * (E[0, 0] + E[0, 1]) / det
    B1 = np.zeros((4, 2))
    B1[2, :] = a * (E[1, 1] + E[0, 1]) / det
    B1[3, :] = -a * (E[0, 0] + E[0, 1]) / det
    I, J, K = mats["I"], mats["J"], mats["K"]  # noqa: E741 (the seed document's names, eqs. 3.29-3.35)
    A2 = np.array([[0.0, 1.0], [0.0, -J / I]])
    B2 = np.array([[0.0, 0.0], [-K / I, K / I]])
    return A1, B1, A2, B2
