"""The robot's body physics: its state, the motors, RK4 integration, the floor slope, pushes and the fall.

This is the part of the plant a sweep batches: its state is plain floats
(theta, psi, their rates, yaw, floor position, motor voltages and currents),
and `Body.step()` knows nothing of sensors or of the operator. The body, its
floor position x, y (eq. 3.2) included, is integrated with classic RK4 at
SUBSTEPS sub-steps per 4 ms tick, or
SUBSTEPS_FAST while it pitches or yaws faster than FAST_RATE_RAD_S
(docs/plant.md gives the error and the cost). Once |psi| passes the fall
angle it lies on the floor until an outside hand (plant.operator) places it.
The RK4 runs in C (plant.cbody, plant/csrc/nx_rk4.h, shared with the sweep's
vector kernels) where that is built, else in Python: the same operations, the
same bits. Sines and cosines are plant.trig's, the same bits in Python, numpy and C.
"""

from __future__ import annotations

import math

from core.errors import ConfigError
from core.timebase import TICK_S
from plant import cbody
from plant.dynamics import ACCEL_CONSTANTS, make_model, model_constants
from plant.params import RobotParams
from plant.trig import sin_cos

SUBSTEPS = 2
SUBSTEPS_FAST = 8
FAST_RATE_RAD_S = 8.0
BATTERY_GAIN = 0.001089
BATTERY_OFFSET_V = 0.625
LYING_ANGLE_RAD = 1.35
LIE_DOWN_OMEGA_RAD_S = 20.0
WHEEL_STOP_TAU_S = 0.05


class Body:
    """The NXTway-GS body, wheels and motors on a floor, advanced 4 ms per step(); state in plain floats."""

    __slots__ = (
        "params", "fall_angle_rad", "fallen",
        "theta_rad", "psi_rad", "theta_dot_rad_s", "psi_dot_rad_s", "phi_rad", "phi_dot_rad_s", "x_m", "y_m",
        "v_l_v", "v_r_v", "i_l_a", "i_r_a", "pitch_torque_nm", "force_n", "slope_rad",
        "_accel", "_inputs", "_hw", "_kb", "_rm", "_radius", "_c_model", "_c_io", "_c_integrate", "_c_unpack",
    )

    def __init__(self, params: RobotParams | None = None, fall_angle_rad: float = 0.9) -> None:
        if not fall_angle_rad > 0.0:
            raise ConfigError(f"fall_angle_rad: expected a value > 0, got {fall_angle_rad!r}")
        self.params = p = params or RobotParams()
        self.fall_angle_rad = float(fall_angle_rad)
        self.fallen = False
        self._accel, self._inputs = make_model(p)
        self._hw = p.W / (2 * p.R)
        self._kb = p.Kb
        self._rm = p.Rm
        self._radius = p.R
        self._c_integrate = None
        if (module := cbody.selected()) is not None:
            k = model_constants(p)
            self._c_model = module.ffi.new("double[]", [k[name] for name in ACCEL_CONSTANTS] + [p.R, TICK_S])
            self._c_io = module.ffi.new("double[]", module.lib.NX_IO_N)
            self._c_integrate, self._c_unpack = module.lib.nx_body_integrate, module.ffi.unpack
        self.theta_rad = self.psi_rad = self.theta_dot_rad_s = self.psi_dot_rad_s = 0.0
        self.phi_rad = self.phi_dot_rad_s = self.x_m = self.y_m = 0.0
        self.v_l_v = self.v_r_v = self.i_l_a = self.i_r_a = 0.0
        self.pitch_torque_nm = 0.0
        self.force_n = 0.0
        self.slope_rad = 0.0

    # --- state and disturbances ----------------------------------------------------------------

    def set_state(
        self,
        psi_rad: float | None = None,
        psi_dot_rad_s: float | None = None,
        theta_rad: float | None = None,
        theta_dot_rad_s: float | None = None,
        phi_rad: float | None = None,
        phi_dot_rad_s: float | None = None,
    ) -> None:
        """Put the body free (not fallen) in a given state; values not given are kept."""
        self.fallen = False
        for name, value in (("psi_rad", psi_rad), ("psi_dot_rad_s", psi_dot_rad_s), ("theta_rad", theta_rad),
                            ("theta_dot_rad_s", theta_dot_rad_s), ("phi_rad", phi_rad), ("phi_dot_rad_s", phi_dot_rad_s)):
            if value is not None:
                setattr(self, name, float(value))

    def place(self, psi_rad: float, psi_dot_rad_s: float) -> None:
        """A hand sets the body's pitch and pitch rate, wheels and yaw still, off the floor (not fallen)."""
        self.fallen = False
        self.psi_rad = psi_rad
        self.psi_dot_rad_s = psi_dot_rad_s
        self.theta_dot_rad_s = self.phi_dot_rad_s = 0.0

    def set_external(self, pitch_torque_nm: float = 0.0, force_n: float = 0.0) -> None:
        """Apply a pitch torque on the body and a force along the path at its centre of mass until changed."""
        self.pitch_torque_nm = float(pitch_torque_nm)
        self.force_n = float(force_n)

    def set_slope(self, slope_rad: float) -> None:
        """Tilt the floor: it rises by slope_rad along +x from now on (0: flat)."""
        self.slope_rad = float(slope_rad)

    # --- the tick ------------------------------------------------------------------------------

    def step(self, pwm_l: int, pwm_r: int, battery_v: float, held: bool) -> float:
        """One 4 ms tick under PWM duties (saturated to -100..100) at the battery's terminal voltage; a held
        body does not move. Returns the motors' electrical power v_l i_l + v_r i_r [W] for the battery."""
        pwm_l = -100 if pwm_l < -100 else (100 if pwm_l > 100 else pwm_l)
        pwm_r = -100 if pwm_r < -100 else (100 if pwm_r > 100 else pwm_r)
        vmax = BATTERY_GAIN * 1000.0 * battery_v - BATTERY_OFFSET_V
        if vmax < 0.0:
            vmax = 0.0
        v_l = pwm_l * 0.01 * vmax
        v_r = pwm_r * 0.01 * vmax
        if not held:
            if self.fallen:
                self._lie_down()
            else:
                self.integrate(v_l, v_r)
                if abs(self.psi_rad) > self.fall_angle_rad:
                    self.fallen = True
        self.v_l_v, self.v_r_v = v_l, v_r
        kb, rm = self._kb, self._rm
        psd_thd = self.psi_dot_rad_s - self.theta_dot_rad_s
        hwp = self._hw * self.phi_dot_rad_s
        i_l = (v_l + kb * (psd_thd + hwp)) / rm
        i_r = (v_r + kb * (psd_thd - hwp)) / rm
        self.i_l_a, self.i_r_a = i_l, i_r
        return v_l * i_l + v_r * i_r

    def integrate(self, v_l: float, v_r: float) -> None:
        """The free equations of motion over one tick under motor voltages held constant [V] (no fall check):
        RK4 in C (plant.cbody) where it is built, else the same operations in Python."""
        phi = self.phi_rad
        slope = self.slope_rad
        if slope:
            sg = sin_cos(slope)[0] * sin_cos(phi)[1]
            cg = math.sqrt(1.0 - sg * sg)
        else:
            sg, cg = 0.0, 1.0
        ut, up, uf, fl = self._inputs(v_l, v_r, self.pitch_torque_nm, self.force_n, sg)
        th, ps, td, pd, fd = self.theta_rad, self.psi_rad, self.theta_dot_rad_s, self.psi_dot_rad_s, self.phi_dot_rad_s
        n = SUBSTEPS if -FAST_RATE_RAD_S < pd < FAST_RATE_RAD_S and -FAST_RATE_RAD_S < fd < FAST_RATE_RAD_S else SUBSTEPS_FAST
        if self._c_integrate is not None:
            io = self._c_io
            io[0:14] = (ut, up, uf, fl, sg, cg, th, ps, td, pd, phi, fd, self.x_m, self.y_m)
            self._c_integrate(self._c_model, io, n)
            (self.theta_rad, self.psi_rad, self.theta_dot_rad_s, self.psi_dot_rad_s, self.phi_rad, self.phi_dot_rad_s,
             self.x_m, self.y_m) = self._c_unpack(io + 6, 8)
            return
        self._integrate_python(n, ut, up, uf, fl, sg, cg)

    def _integrate_python(self, n: int, ut: float, up: float, uf: float, fl: float, sg: float, cg: float) -> None:
        """integrate()'s n RK4 sub-steps in Python: what plant/csrc/nx_rk4.h computes, operation for operation."""
        acc = self._accel
        th, ps, td, pd, fd = self.theta_rad, self.psi_rad, self.theta_dot_rad_s, self.psi_dot_rad_s, self.phi_dot_rad_s
        phi, x, y = self.phi_rad, self.x_m, self.y_m
        h = TICK_S / n
        h2 = 0.5 * h
        h6 = h / 6.0
        h6r = h6 * self._radius
        for _ in range(n):
            a1t, a1p, a1f = acc(ps, td, pd, fd, ut, up, uf, fl, sg, cg)
            td2, pd2, fd2 = td + h2 * a1t, pd + h2 * a1p, fd + h2 * a1f
            a2t, a2p, a2f = acc(ps + h2 * pd, td2, pd2, fd2, ut, up, uf, fl, sg, cg)
            td3, pd3, fd3 = td + h2 * a2t, pd + h2 * a2p, fd + h2 * a2f
            a3t, a3p, a3f = acc(ps + h2 * pd2, td3, pd3, fd3, ut, up, uf, fl, sg, cg)
            td4, pd4, fd4 = td + h * a3t, pd + h * a3p, fd + h * a3f
            a4t, a4p, a4f = acc(ps + h * pd3, td4, pd4, fd4, ut, up, uf, fl, sg, cg)
            s1, c1 = sin_cos(phi)
            s2, c2 = sin_cos(phi + h2 * fd)
            s3, c3 = sin_cos(phi + h2 * fd2)
            s4, c4 = sin_cos(phi + h * fd3)
            x += h6r * (td * c1 + 2.0 * (td2 * c2 + td3 * c3) + td4 * c4)
            y += h6r * (td * s1 + 2.0 * (td2 * s2 + td3 * s3) + td4 * s4)
            th += h6 * (td + 2.0 * (td2 + td3) + td4)
            ps += h6 * (pd + 2.0 * (pd2 + pd3) + pd4)
            phi += h6 * (fd + 2.0 * (fd2 + fd3) + fd4)
            td += h6 * (a1t + 2.0 * (a2t + a3t) + a4t)
            pd += h6 * (a1p + 2.0 * (a2p + a3p) + a4p)
            fd += h6 * (a1f + 2.0 * (a2f + a3f) + a4f)
        self.theta_rad, self.psi_rad, self.theta_dot_rad_s, self.psi_dot_rad_s = th, ps, td, pd
        self.phi_rad, self.phi_dot_rad_s = phi, fd
        self.x_m, self.y_m = x, y

    def _roll_arc(self, d_theta_rad: float, phi0_rad: float, phi1_rad: float) -> None:
        """Move the axle centre along the circular arc of eq. 3.2 when theta_dot / phi_dot is constant over the
        tick: the chord at the mean heading, of length R d_theta sin(d_phi/2) / (d_phi/2)."""
        half = 0.5 * (phi1_rad - phi0_rad)
        chord = self._radius * d_theta_rad * (sin_cos(half)[0] / half if half else 1.0)
        sin_mid, cos_mid = sin_cos(phi0_rad + half)
        self.x_m += chord * cos_mid
        self.y_m += chord * sin_mid

    def _stop_wheels(self) -> None:
        """Wheel and yaw rates decay with WHEEL_STOP_TAU_S (the lying body drags on the floor); theta and phi
        decay together, so the axle centre moves on a circular arc, rolled exactly by _roll_arc()."""
        decay = math.exp(-TICK_S / WHEEL_STOP_TAU_S)
        gain = WHEEL_STOP_TAU_S * (1.0 - decay)
        th0, ph0 = self.theta_rad, self.phi_rad
        self.theta_rad += self.theta_dot_rad_s * gain
        self.phi_rad += self.phi_dot_rad_s * gain
        self.theta_dot_rad_s *= decay
        self.phi_dot_rad_s *= decay
        self._roll_arc(self.theta_rad - th0, ph0, self.phi_rad)

    def _lie_down(self) -> None:
        """Critically damped settling of the body onto the floor at the lying angle; wheels stop."""
        w = LIE_DOWN_OMEGA_RAD_S
        target = math.copysign(LYING_ANGLE_RAD, self.psi_rad)
        e0, de0 = self.psi_rad - target, self.psi_dot_rad_s
        b = de0 + w * e0
        decay = math.exp(-w * TICK_S)
        self.psi_rad = target + (e0 + b * TICK_S) * decay
        self.psi_dot_rad_s = (de0 - w * b * TICK_S) * decay
        self._stop_wheels()
