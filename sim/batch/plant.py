"""The robot body of N members as float64 arrays, stepped by the C engine (vk_body_step over plant/csrc/nx_rk4.h).

The arrays are plant.body.Body's attributes, one element per member; the
per-member constants are taken from the reference model's own closures
(plant.dynamics.make_model), so the C step computes for each member exactly
what Body computes (tests/test_sweep_ckernel.py ties the two at tolerance zero).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from core.errors import ConfigError
from core.timebase import TICK_S
from plant import body as scalar_body
from plant.dynamics import make_model
from plant.params import RobotParams
from sim.batch import ckernel

_ACCEL_NAMES = ("e11", "e22", "mlr", "c2", "mgl", "ml2", "two_ml2", "i0", "two_beta", "two_fw", "yaw_damp")
_INPUT_NAMES = ("alpha", "radius", "mgr_total", "hw", "length")
STATE = ("theta_rad", "psi_rad", "theta_dot_rad_s", "psi_dot_rad_s", "phi_rad", "phi_dot_rad_s", "x_m", "y_m",
         "v_l_v", "v_r_v", "i_l_a", "i_r_a", "pitch_torque_nm", "force_n", "slope_rad")
_VMAX_GAIN = scalar_body.BATTERY_GAIN * 1000.0
_STOP_DECAY = math.exp(-TICK_S / scalar_body.WHEEL_STOP_TAU_S)
_STOP_GAIN = scalar_body.WHEEL_STOP_TAU_S * (1.0 - _STOP_DECAY)
_LIE_DECAY = math.exp(-scalar_body.LIE_DOWN_OMEGA_RAD_S * TICK_S)


def _closure(fn) -> dict[str, float]:
    """The free variables of a closure by name: the scalar model's constants, exactly as it computed them."""
    return dict(zip(fn.__code__.co_freevars, (c.cell_contents for c in fn.__closure__)))


class ModelConstants:
    """The per-member constants of the equations of motion (one float64 element per member)."""

    NAMES = _ACCEL_NAMES + _INPUT_NAMES + ("hwa", "e11e22", "kb", "rm", "fall_angle_rad")

    def __init__(self, params: Sequence[RobotParams], fall_angle_rad: Sequence[float]) -> None:
        columns: dict[str, list[float]] = {name: [] for name in self.NAMES}
        cache: dict[RobotParams, tuple[float, ...]] = {}
        for p, fall in zip(params, fall_angle_rad):
            if not fall > 0.0:
                raise ConfigError(f"fall_angle_rad: expected a value > 0, got {fall!r}")
            row = cache.get(p)
            if row is None:
                accel, inputs = make_model(p)
                a, i = _closure(accel), _closure(inputs)
                missing = [n for n in _ACCEL_NAMES if n not in a] + [n for n in _INPUT_NAMES if n not in i]
                if missing:
                    raise ConfigError(f"vector plant: plant.dynamics.make_model no longer has {', '.join(missing)}")
                row = cache[p] = (*(a[n] for n in _ACCEL_NAMES), *(i[n] for n in _INPUT_NAMES),
                                  i["hw"] * i["alpha"], a["e11"] * a["e22"], p.Kb, p.Rm)
            for name, value in zip(self.NAMES, (*row, float(fall))):
                columns[name].append(value)
        for name, values in columns.items():
            setattr(self, name, np.array(values, dtype=np.float64))

    def keep(self, keep: np.ndarray) -> None:
        """Only the members where keep is True remain."""
        for name in self.NAMES:
            setattr(self, name, getattr(self, name)[keep])



# the vk_body fields (sim/batch/csrc/vk_kernels.h) and the arrays behind them
_C_STATE = ("theta_rad", "psi_rad", "theta_dot_rad_s", "psi_dot_rad_s", "phi_rad", "phi_dot_rad_s", "x_m", "y_m",
            "v_l_v", "v_r_v", "i_l_a", "i_r_a", "pitch_torque_nm", "force_n", "slope_rad", "fallen")
_C_CONSTANTS = _ACCEL_NAMES + ("alpha", "radius", "mgr_total", "hw", "length", "hwa", "kb", "rm", "fall_angle_rad")
_C_FIELDS = ("theta", "psi", "theta_dot", "psi_dot", "phi", "phi_dot", "x", "y", "v_l", "v_r", "i_l", "i_r", "torque", "force", "slope",
             "fallen", *_ACCEL_NAMES, "alpha", "radius", "mgr_total", "hw", "length", "hwa", "kb", "rm", "fall_angle")
_c_consts_made: dict = {}


def c_consts(ffi):
    """plant.body's constants as a vk_body_consts (made once per extension)."""
    made = _c_consts_made.get(id(ffi))
    if made is None:
        made = ffi.new("vk_body_consts *", {
            "tick_s": TICK_S, "vmax_gain": _VMAX_GAIN, "battery_offset_v": scalar_body.BATTERY_OFFSET_V,
            "fast_rate": scalar_body.FAST_RATE_RAD_S, "lying_angle": scalar_body.LYING_ANGLE_RAD,
            "lie_omega": scalar_body.LIE_DOWN_OMEGA_RAD_S, "lie_decay": _LIE_DECAY, "stop_decay": _STOP_DECAY,
            "stop_gain": _STOP_GAIN, "substeps": scalar_body.SUBSTEPS, "substeps_fast": scalar_body.SUBSTEPS_FAST})
        _c_consts_made[id(ffi)] = (ffi, made)
        return made
    return made[1]


class VectorBody:
    """The body state of N members (plant.body.Body's attributes as arrays) and its 4 ms step."""

    def __init__(self, params: Sequence[RobotParams], fall_angle_rad: Sequence[float]) -> None:
        self.k = ModelConstants(params, fall_angle_rad)
        n = len(params)
        for name in STATE:
            setattr(self, name, np.zeros(n, dtype=np.float64))
        self.fallen = np.zeros(n, dtype=bool)
        self.kernel = ckernel.load()  # the C engine (KernelError where it cannot be had)
        self._c_args: tuple | None = None

    def keep(self, keep: np.ndarray) -> None:
        """Only the members where keep is True remain."""
        self.k.keep(keep)
        for name in STATE + ("fallen",):
            setattr(self, name, getattr(self, name)[keep])

    def place(self, where: np.ndarray, psi_rad, psi_dot_rad_s) -> None:
        """Body.place() for the members where `where` is True (psi values broadcast or per member)."""
        self.fallen[where] = False
        np.copyto(self.psi_rad, psi_rad, where=where)
        np.copyto(self.psi_dot_rad_s, psi_dot_rad_s, where=where)
        self.theta_dot_rad_s[where] = 0.0
        self.phi_dot_rad_s[where] = 0.0

    def step(self, pwm_l: np.ndarray, pwm_r: np.ndarray, battery_v: np.ndarray, held: np.ndarray) -> np.ndarray:
        """Body.step() of every member by the C kernel (vk_body_step): PWM (any integers) at battery_v [V]; held members do
        not move. The arrays are written in place; returns the motor power [W]."""
        b = self.c_struct()
        ffi, lib = self.kernel.ffi, self.kernel.lib
        n = len(self.psi_rad)
        pwm_l = np.ascontiguousarray(np.broadcast_to(pwm_l, (n,)), dtype=np.int64)
        pwm_r = np.ascontiguousarray(np.broadcast_to(pwm_r, (n,)), dtype=np.int64)
        battery_v = np.ascontiguousarray(np.broadcast_to(battery_v, (n,)), dtype=np.float64)
        held = np.ascontiguousarray(np.broadcast_to(held, (n,)), dtype=np.bool_)
        power = np.empty(n, dtype=np.float64)
        fb = ffi.from_buffer
        lib.vk_body_step(b, c_consts(ffi), fb("int64_t[]", pwm_l), fb("int64_t[]", pwm_r), fb("double[]", battery_v),
                         fb("bool[]", held), fb("double[]", power))
        return power

    def c_struct(self):
        """The vk_body of the current arrays (rebuilt when an array was replaced: the cache holds them, so ids stay unique)."""
        arrays = [getattr(self, name) for name in _C_STATE] + [getattr(self.k, name) for name in _C_CONSTANTS]
        key = tuple(map(id, arrays))
        if self._c_args is not None and self._c_args[0] == key:
            return self._c_args[1]
        n = len(self.psi_rad)
        for name in _C_STATE:
            a = getattr(self, name)
            want = np.bool_ if name == "fallen" else np.float64
            if a.dtype != want or a.shape != (n,) or not a.flags.c_contiguous or not a.flags.writeable:
                setattr(self, name, np.ascontiguousarray(a, dtype=want).copy())
        for name in _C_CONSTANTS:
            setattr(self.k, name, np.ascontiguousarray(getattr(self.k, name), dtype=np.float64))
        arrays = [getattr(self, name) for name in _C_STATE] + [getattr(self.k, name) for name in _C_CONSTANTS]
        ffi = self.kernel.ffi
        b = ffi.new("vk_body *")
        b.n = n
        keep = []
        for field, a in zip(_C_FIELDS, arrays):
            buf = ffi.from_buffer("bool[]" if a.dtype == np.bool_ else "double[]", a, require_writable=False)
            keep.append(buf)
            setattr(b, field, buf)
        self._c_args = (tuple(map(id, arrays)), b, keep, arrays)
        return b
