"""The nonlinear equations of motion 3.13-3.15 with the generalized forces 3.16-3.21, in plain floats.

State order (8 values): theta, psi, theta_dot, psi_dot, phi, phi_dot, x_m, y_m
(x1 then x2 of eq. 3.31, then the floor position of eq. 3.2). Motor inductance
is neglected (eq. 3.21). Disturbances: a pitch torque on the body, a force
along the path at the body's centre of mass, and a floor slope along the path.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from plant.params import RobotParams
from plant.trig import sin_cos

Accel = Callable[[float, float, float, float, float, float, float, float, float, float], tuple[float, float, float]]
Inputs = Callable[[float, float, float, float, float], tuple[float, float, float, float]]


ACCEL_CONSTANTS = ("e11", "e22", "mlr", "c2", "mgl", "ml2", "two_ml2", "i0", "two_beta", "two_fw", "yaw_damp")


def model_constants(params: RobotParams) -> dict[str, float]:
    """The constants of the equations of motion that make_model's closures use (ACCEL_CONSTANTS, then the inputs')."""
    p = params
    n2jm = p.n**2 * p.Jm
    hw = p.W / (2 * p.R)
    return {
        "e11": (2 * p.m + p.M) * p.R**2 + 2 * p.Jw + 2 * n2jm,
        "e22": p.M * p.L**2 + p.Jpsi + 2 * n2jm,
        "mlr": p.M * p.L * p.R,
        "c2": 2 * n2jm,
        "mgl": p.M * p.g * p.L,
        "ml2": p.M * p.L**2,
        "two_ml2": 2.0 * (p.M * p.L**2),
        "i0": 0.5 * p.m * p.W**2 + p.Jphi + p.W**2 / (2 * p.R**2) * (p.Jw + n2jm),
        "two_beta": 2.0 * p.beta,
        "two_fw": 2.0 * p.fw,
        "yaw_damp": 2.0 * hw * hw * (p.beta + p.fw),
        "alpha": p.alpha,
        "hw": hw,
        "mgr_total": (2 * p.m + p.M) * p.g * p.R,
        "radius": p.R,
        "length": p.L,
    }


def make_model(params: RobotParams) -> tuple[Accel, Inputs]:
    """Two fast closures on plain floats for the per-tick path.

    inputs(v_l, v_r, torque_nm, force_n, sin_slope) -> (u_theta, u_psi, u_phi, force_l): the parts of
    the generalized forces that stay constant over a tick. accel(psi, theta_dot, psi_dot, phi_dot,
    u_theta, u_psi, u_phi, force_l, sin_slope, cos_slope) -> (theta_ddot, psi_ddot, phi_ddot) solves
    the 2x2 theta/psi system of 3.13-3.14 and the phi equation 3.15 with the forces 3.16-3.21."""
    k = model_constants(params)
    e11, e22, mlr, c2, mgl, ml2, two_ml2, i0 = (k[name] for name in ("e11", "e22", "mlr", "c2", "mgl", "ml2", "two_ml2", "i0"))
    two_beta, two_fw, yaw_damp, alpha, hw = k["two_beta"], k["two_fw"], k["yaw_damp"], k["alpha"], k["hw"]
    mgr_total, radius, length = k["mgr_total"], k["radius"], k["length"]

    def inputs(vl, vr, tau, force, sg):
        av = alpha * (vl + vr)
        return av + force * radius - mgr_total * sg, tau - av, hw * alpha * (vr - vl), force * length

    def accel(psi, thd, psd, phd, u_th, u_ps, u_ph, force_l, sg, cg):
        s, c = sin_cos(psi)
        cs = c * cg - s * sg
        damp = two_beta * (psd - thd)
        b = mlr * cs - c2
        r1 = u_th + damp - two_fw * thd + mlr * psd * psd * (s * cg + c * sg)
        r2 = u_ps - damp + force_l * cs + mgl * s + ml2 * phd * phd * s * c
        det = e11 * e22 - b * b
        return (
            (e22 * r1 - b * r2) / det,
            (e11 * r2 - b * r1) / det,
            (u_ph - yaw_damp * phd - two_ml2 * psd * phd * s * c) / (i0 + ml2 * s * s),
        )

    return accel, inputs


def motor_currents(params: RobotParams, psi_dot: float, theta_dot: float, phi_dot: float, v_l: float, v_r: float) -> tuple[float, float]:
    """Left and right motor currents [A] of eq. 3.21 (inductance neglected)."""
    hw = params.W / (2 * params.R)
    i_l = (v_l + params.Kb * (psi_dot - (theta_dot - hw * phi_dot))) / params.Rm
    i_r = (v_r + params.Kb * (psi_dot - (theta_dot + hw * phi_dot))) / params.Rm
    return i_l, i_r


def derivatives(
    state: Sequence[float],
    v_l: float,
    v_r: float,
    params: RobotParams | None = None,
    pitch_torque_nm: float = 0.0,
    force_n: float = 0.0,
    slope_rad: float = 0.0,
) -> tuple[float, ...]:
    """d/dt of the 8-value state (see the module doc) under motor voltages v_l, v_r [V]."""
    p = params or RobotParams()
    theta, psi, thd, psd, phi, phd, x, y = state
    sg = math.sin(slope_rad) * math.cos(phi)
    cg = math.sqrt(1.0 - sg * sg)
    accel, inputs = make_model(p)
    thdd, psdd, phdd = accel(psi, thd, psd, phd, *inputs(v_l, v_r, pitch_torque_nm, force_n, sg), sg, cg)
    return (thd, psd, thdd, psdd, phd, phdd, p.R * thd * math.cos(phi), p.R * thd * math.sin(phi))


def energy(state: Sequence[float], params: RobotParams | None = None) -> float:
    """Total mechanical energy T1 + T2 + U [J] of eqs. 3.6-3.8 on a flat floor (z = 0 at the floor)."""
    p = params or RobotParams()
    theta, psi, thd, psd, phi, phd, x, y = state
    hw = p.W / (2 * p.R)
    thl, thr = thd - hw * phd, thd + hw * phd
    xm_d, ym_d = p.R * thd * math.cos(phi), p.R * thd * math.sin(phi)
    half_w = p.W / 2
    xl_d, yl_d = xm_d - half_w * math.cos(phi) * phd, ym_d - half_w * math.sin(phi) * phd
    xr_d, yr_d = xm_d + half_w * math.cos(phi) * phd, ym_d + half_w * math.sin(phi) * phd
    s, c, sp, cp = math.sin(psi), math.cos(psi), math.sin(phi), math.cos(phi)
    xb_d = xm_d + p.L * (c * cp * psd - s * sp * phd)
    yb_d = ym_d + p.L * (c * sp * psd + s * cp * phd)
    zb_d = -p.L * s * psd
    t1 = 0.5 * p.m * (xl_d**2 + yl_d**2) + 0.5 * p.m * (xr_d**2 + yr_d**2) + 0.5 * p.M * (xb_d**2 + yb_d**2 + zb_d**2)
    n2jm = p.n**2 * p.Jm
    t2 = 0.5 * p.Jw * (thl**2 + thr**2) + 0.5 * p.Jpsi * psd**2 + 0.5 * p.Jphi * phd**2
    t2 += 0.5 * n2jm * ((thl - psd) ** 2 + (thr - psd) ** 2)
    u = 2 * p.m * p.g * p.R + p.M * p.g * (p.R + p.L * c)
    return t1 + t2 + u
