"""The operator's hands on the robot: hold it upright and still, let go, stand it up after a fall.

Apart from the physics: the hands move the body only through `Body.place()`,
and while they hold it (or stand it up) the body's own dynamics do not run.
"""

from __future__ import annotations

import math

from core.timebase import TICK_S
from plant.body import Body
from plant.trig import sin_cos

STAND_UP_S = 0.5


class Operator:
    """Whether the operator holds the robot or is standing it up, and the stand-up trajectory."""

    __slots__ = ("_body", "held", "standing_up", "_stand_t_s", "_stand_psi0_rad")

    def __init__(self, body: Body) -> None:
        self._body = body
        self.held = False
        self.standing_up = False
        self._stand_t_s = 0.0
        self._stand_psi0_rad = 0.0

    @property
    def in_hands(self) -> bool:
        """The operator holds the robot or is standing it up: the body's dynamics do not run."""
        return self.held or self.standing_up

    def hold(self) -> None:
        """Hold the robot upright and still (psi = 0, no motion); sensors keep reading."""
        self.held, self.standing_up = True, False
        self._body.place(0.0, 0.0)

    def release(self, psi_rad: float = 0.0) -> None:
        """Let go of the robot, upright or with an initial tilt, at rest."""
        self.held = self.standing_up = False
        self._body.place(float(psi_rad), 0.0)

    def let_go(self) -> None:
        """Take the hands off without moving the body (set_state() puts it somewhere itself)."""
        self.held = self.standing_up = False

    def stand_up(self) -> None:
        """Pick the robot up: rotate it upright over STAND_UP_S (the gyro sees it), then hold it."""
        body = self._body
        self.held, self.standing_up = False, True
        self._stand_t_s = 0.0
        self._stand_psi0_rad = body.psi_rad
        body.place(body.psi_rad, body.psi_dot_rad_s)

    def tick(self) -> None:
        """One 4 ms tick of standing up: the body follows a half-cosine to upright, then is held."""
        t = self._stand_t_s + TICK_S
        self._stand_t_s = t
        if t >= STAND_UP_S - 1e-9:
            self.hold()
            return
        k = math.pi / STAND_UP_S
        psi0 = self._stand_psi0_rad
        sin_kt, cos_kt = sin_cos(k * t)
        self._body.place(psi0 * 0.5 * (1.0 + cos_kt), -psi0 * 0.5 * k * sin_kt)
