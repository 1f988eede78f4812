"""The operator's hands on N robots: plant.operator.Operator's hold, release and stand-up as masks over the members."""

from __future__ import annotations

import math

import numpy as np

from core.timebase import TICK_S
from plant.operator import STAND_UP_S
from plant.trig import sin_cos_array
from sim.batch.plant import VectorBody

_K = math.pi / STAND_UP_S
STATE = ("held", "standing_up", "stand_t_s", "stand_psi0_rad")


class VectorOperator:
    """Which members the operator holds or is standing up, and their stand-up trajectories."""

    def __init__(self, body: VectorBody) -> None:
        n = len(body.psi_rad)
        self._body = body
        self.held = np.zeros(n, dtype=bool)
        self.standing_up = np.zeros(n, dtype=bool)
        self.stand_t_s = np.zeros(n, dtype=np.float64)
        self.stand_psi0_rad = np.zeros(n, dtype=np.float64)

    def keep(self, keep: np.ndarray) -> None:
        """Only the members where keep is True remain."""
        for name in STATE:
            setattr(self, name, getattr(self, name)[keep])

    def hold(self, where: np.ndarray) -> None:
        """Operator.hold() for the members where `where` is True."""
        self.held[where] = True
        self.standing_up[where] = False
        self._body.place(where, 0.0, 0.0)

    def release(self, where: np.ndarray, psi_rad: np.ndarray) -> None:
        """Operator.release(psi_rad) for the members where `where` is True."""
        self.held[where] = False
        self.standing_up[where] = False
        self._body.place(where, psi_rad, 0.0)

    def stand_up(self, where: np.ndarray) -> None:
        """Operator.stand_up() for the members where `where` is True."""
        body = self._body
        self.held[where] = False
        self.standing_up[where] = True
        self.stand_t_s[where] = 0.0
        np.copyto(self.stand_psi0_rad, body.psi_rad, where=where)
        body.place(where, body.psi_rad.copy(), body.psi_dot_rad_s.copy())

    def tick(self) -> None:
        """Operator.tick() for every member standing up: the half-cosine to upright, then held."""
        idx = np.flatnonzero(self.standing_up)
        t = self.stand_t_s[idx] + TICK_S
        self.stand_t_s[idx] = t
        done = t >= STAND_UP_S - 1e-9
        if done.any():
            where = np.zeros_like(self.held)
            where[idx[done]] = True
            self.hold(where)
        moving, t = idx[~done], t[~done]
        if moving.size:
            psi0 = self.stand_psi0_rad[moving]
            where = np.zeros_like(self.held)
            where[moving] = True
            psi = np.zeros_like(self.stand_t_s)
            psi_dot = np.zeros_like(self.stand_t_s)
            sin_kt, cos_kt = sin_cos_array(_K * t)
            psi[moving] = psi0 * 0.5 * (1.0 + cos_kt)
            psi_dot[moving] = -psi0 * 0.5 * _K * sin_kt
            self._body.place(where, psi, psi_dot)
