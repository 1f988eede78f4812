"""The NXTway-GS LQR servo design (facts section 2) on the linear model of eq. 3.32."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from core.errors import ConfigError
from plant.linear import state_space
from plant.params import RobotParams

Q_DIAG = (1.0, 6e5, 1.0, 1.0, 4e2)
R_WEIGHT = 1e3


@dataclass(frozen=True)
class GainDesign:
    """Servo gains for u = K_F . (ref - x) + K_I . e (the balancer's convention) and the poles.

    k_f, k_i are the first row of the LQR gain K of u = -K x_bar, x_bar = (theta, psi,
    theta_dot, psi_dot, integral of theta); the balancer's K_F, K_I have the same signs."""

    k_f: tuple[float, float, float, float]
    k_i: float
    poles_closed: list[complex]
    poles_open: list[complex]

    def to_json(self) -> dict:
        """The design as plain JSON values, complex poles as [re, im] pairs."""
        pair = lambda z: [float(z.real), float(z.imag)]  # noqa: E731
        return {
            "k_f": [float(k) for k in self.k_f],
            "k_i": float(self.k_i),
            "poles_closed": [pair(z) for z in self.poles_closed],
            "poles_open": [pair(z) for z in self.poles_open],
        }


def augmented(params: RobotParams | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(A_bar, B_bar): the x1 model of eq. 3.32 with the integral of theta as a fifth state."""
    A1, B1, _, _ = state_space(params)
    A_bar = np.zeros((5, 5))
    A_bar[:4, :4] = A1
    A_bar[4, 0] = 1.0
    B_bar = np.zeros((5, 2))
    B_bar[:4, :] = B1
    return A_bar, B_bar


def _sorted(poles: np.ndarray) -> list[complex]:
    return sorted((complex(z) for z in poles), key=lambda z: (z.real, z.imag))


def design_servo_gains(params: RobotParams | None = None) -> GainDesign:
    """Continuous LQR with Q = diag(1, 6e5, 1, 1, 4e2), R = 1e3 I via scipy's Riccati solver."""
    A_bar, B_bar = augmented(params)
    Q = np.diag(Q_DIAG)
    R = R_WEIGHT * np.eye(2)
    try:
        P = scipy.linalg.solve_continuous_are(A_bar, B_bar, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ConfigError(f"robot parameters: no stabilizing LQR design exists for this model ({exc})") from None
    K = np.linalg.solve(R, B_bar.T @ P)
    if not np.all(np.isfinite(K)):
        raise ConfigError("robot parameters: the LQR design gave non-finite gains (the model is numerically ill-conditioned)")
    poles_closed = np.linalg.eigvals(A_bar - B_bar @ K)
    unstable = [z for z in _sorted(poles_closed) if not z.real < 0.0]
    if unstable:
        listed = ", ".join(f"{z.real:.6g}" if z.imag == 0 else f"{z.real:.6g}{z.imag:+.6g}j" for z in unstable)
        raise ConfigError(f"robot parameters: the LQR design is not stable: closed-loop pole(s) {listed} not in the left half-plane "
                          "(the model is numerically ill-conditioned for these parameters)")
    A1 = A_bar[:4, :4]
    return GainDesign(
        k_f=tuple(float(k) for k in K[0, :4]),
        k_i=float(K[0, 4]),
        poles_closed=_sorted(poles_closed),
        poles_open=_sorted(np.linalg.eigvals(A1)),
    )
