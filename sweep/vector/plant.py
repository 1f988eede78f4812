"""The robot body of N members as float64 arrays: plant.body.Body's step, RK4 integration, fall and lie-down, bit for bit.

Every expression keeps the scalar code's operation order (floating point is
not associative), and the per-member constants are taken from the scalar
model's own closures (plant.dynamics.make_model), so each element is exactly
what Body computes for that member. sin/cos are plant.trig's (+ - * only, the
scalar plant's too), sqrt is IEEE's; check_trig_agreement() checks numpy on both.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from firmware_py.errors import ConfigError, NxtwayError
from firmware_py.timebase import TICK_S
from plant import body as scalar_body
from plant.dynamics import make_model
from plant.params import RobotParams
from plant.trig import sin_cos, sin_cos_array
from sweep.vector import ckernel

_ACCEL_NAMES = ("e11", "e22", "mlr", "c2", "mgl", "ml2", "two_ml2", "i0", "two_beta", "two_fw", "yaw_damp")
_INPUT_NAMES = ("alpha", "radius", "mgr_total", "hw", "length")
STATE = ("theta_rad", "psi_rad", "theta_dot_rad_s", "psi_dot_rad_s", "phi_rad", "phi_dot_rad_s", "x_m", "y_m",
         "v_l_v", "v_r_v", "i_l_a", "i_r_a", "pitch_torque_nm", "force_n", "slope_rad")
_VMAX_GAIN = scalar_body.BATTERY_GAIN * 1000.0
_STOP_DECAY = math.exp(-TICK_S / scalar_body.WHEEL_STOP_TAU_S)
_STOP_GAIN = scalar_body.WHEEL_STOP_TAU_S * (1.0 - _STOP_DECAY)
_LIE_DECAY = math.exp(-scalar_body.LIE_DOWN_OMEGA_RAD_S * TICK_S)


def check_trig_agreement(samples: int = 2_000, seed: int = 13) -> None:
    """NxtwayError unless numpy's plant.trig.sin_cos_array and sqrt give the scalar plant's results to the bit on the plant's
    range (pitch, heading, slope): the vector plant's bit-identity rests on numpy computing each operation in IEEE doubles."""
    rng = np.random.default_rng(seed)
    x = np.concatenate([rng.uniform(-1.6, 1.6, samples), rng.uniform(-200.0, 200.0, samples)])
    s, c = sin_cos_array(x)
    pairs = list(map(sin_cos, x.tolist()))
    for name, got, want in (("sin", s.tolist(), [p[0] for p in pairs]), ("cos", c.tolist(), [p[1] for p in pairs]),
                            ("sqrt", np.sqrt(np.abs(x)).tolist(), list(map(math.sqrt, np.abs(x).tolist())))):
        if got != want:
            bad = next(v for v, g, w in zip(x.tolist(), got, want) if g != w)
            raise NxtwayError(f"vector plant: numpy's {name}({bad!r}) differs from the scalar plant's in the last bit "
                              f"(numpy {np.__version__}): this numpy cannot reproduce the single-run plant; use --engine process")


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
        self.h6r = {n: (TICK_S / n / 6.0) * self.radius for n in (scalar_body.SUBSTEPS, scalar_body.SUBSTEPS_FAST)}

    def keep(self, keep: np.ndarray) -> None:
        """Only the members where keep is True remain."""
        for name in self.NAMES:
            setattr(self, name, getattr(self, name)[keep])
        self.h6r = {n: v[keep] for n, v in self.h6r.items()}

    def take(self, idx: np.ndarray | slice) -> "ModelConstants":
        """The constants of the members at positions idx (a copy; views for a slice)."""
        sub = object.__new__(ModelConstants)
        for name in self.NAMES:
            setattr(sub, name, getattr(self, name)[idx])
        sub.h6r = {n: v[idx] for n, v in self.h6r.items()}
        return sub


def _accel(k: ModelConstants, psi, thd, psd, phd, u_th, u_ps, u_ph, force_l, sg, cg):
    """plant.dynamics' accel(), elementwise, in its operation order."""
    s, c = sin_cos_array(psi)
    cs = c * cg - s * sg
    damp = k.two_beta * (psd - thd)
    b = k.mlr * cs - k.c2
    r1 = u_th + damp - k.two_fw * thd + k.mlr * psd * psd * (s * cg + c * sg)
    r2 = u_ps - damp + force_l * cs + k.mgl * s + k.ml2 * phd * phd * s * c
    det = k.e11e22 - b * b
    return (
        (k.e22 * r1 - b * r2) / det,
        (k.e11 * r2 - b * r1) / det,
        (u_ph - k.yaw_damp * phd - k.two_ml2 * psd * phd * s * c) / (k.i0 + k.ml2 * s * s),
    )


def _accel_flat_still(k: ModelConstants, psi, thd, psd, u_th, u_ps, force_l):
    """_accel() on a flat floor (sin_slope 0.0, cos_slope 1.0) with no yaw rate or input, to the bit: x * 1.0 is x,
    c - s * 0.0 is c (a cosine is never zero), (ml2 phd) phd is +0 whatever the zero's sign, and phi_ddot is +0."""
    s, c = sin_cos_array(psi)
    damp = k.two_beta * (psd - thd)
    b = k.mlr * c - k.c2
    r1 = u_th + damp - k.two_fw * thd + k.mlr * psd * psd * (s + c * 0.0)
    r2 = u_ps - damp + force_l * c + k.mgl * s + s * 0.0 * c
    det = k.e11e22 - b * b
    return (k.e22 * r1 - b * r2) / det, (k.e11 * r2 - b * r1) / det


def _rk4_flat_still(k: ModelConstants, n: int, ut, up, fl, th, ps, td, pd, phi, x, y):
    """rk4() when every member is on a flat floor and neither turns nor is driven to: the yaw rate is +0 from the first
    stage on and phi, hence every stage's heading, does not change (phi, x and y are never -0: they start at +0 and only add)."""
    h = TICK_S / n
    h2 = 0.5 * h
    h6 = h / 6.0
    h6r = k.h6r[n]
    heading_zero = not phi.any()  # phi +0: cos 1.0 and sin +0, so x's sum is theta's and y does not move
    if not heading_zero:
        sp, cp = sin_cos_array(phi)
    for _ in range(n):
        a1t, a1p = _accel_flat_still(k, ps, td, pd, ut, up, fl)
        td2, pd2 = td + h2 * a1t, pd + h2 * a1p
        a2t, a2p = _accel_flat_still(k, ps + h2 * pd, td2, pd2, ut, up, fl)
        td3, pd3 = td + h2 * a2t, pd + h2 * a2p
        a3t, a3p = _accel_flat_still(k, ps + h2 * pd2, td3, pd3, ut, up, fl)
        td4, pd4 = td + h * a3t, pd + h * a3p
        a4t, a4p = _accel_flat_still(k, ps + h * pd3, td4, pd4, ut, up, fl)
        wheel_sum = td + 2.0 * (td2 + td3) + td4
        if heading_zero:
            x = x + h6r * wheel_sum
        else:
            x = x + h6r * (td * cp + 2.0 * (td2 * cp + td3 * cp) + td4 * cp)
            y = y + h6r * (td * sp + 2.0 * (td2 * sp + td3 * sp) + td4 * sp)
        th = th + h6 * wheel_sum
        ps = ps + h6 * (pd + 2.0 * (pd2 + pd3) + pd4)
        td = td + h6 * (a1t + 2.0 * (a2t + a3t) + a4t)
        pd = pd + h6 * (a1p + 2.0 * (a2p + a3p) + a4p)
    return th, ps, td, pd, phi, np.zeros_like(phi), x, y


def rk4(k: ModelConstants, n: int, still: bool, v_l, v_r, torque, force, slope, th, ps, td, pd, phi, fd, x, y):
    """Body.integrate() for members all using n sub-steps (still: all on a flat floor, yaw rate and yaw input zero, uf +0):
    the new (theta, psi, theta_dot, psi_dot, phi, phi_dot, x, y)."""
    if still:
        av = k.alpha * (v_l + v_r)
        return _rk4_flat_still(k, n, av + force * k.radius - k.mgr_total * 0.0, torque - av, force * k.length,
                               th, ps, td, pd, phi, x, y)
    sloped = slope != 0.0
    if sloped.any():
        sg = np.where(sloped, sin_cos_array(slope)[0] * sin_cos_array(phi)[1], 0.0)
        cg = np.where(sloped, np.sqrt(1.0 - sg * sg), 1.0)
    else:
        sg, cg = 0.0, 1.0
    av = k.alpha * (v_l + v_r)
    ut = av + force * k.radius - k.mgr_total * sg
    up = torque - av
    uf = k.hwa * (v_r - v_l)
    fl = force * k.length
    h = TICK_S / n
    h2 = 0.5 * h
    h6 = h / 6.0
    h6r = k.h6r[n]
    # no yaw rate and no yaw input: the yaw rate stays zero all tick, so every stage's heading is phi itself
    yaw_still = not (fd.any() or uf.any())
    if yaw_still:
        s1, c1 = sin_cos_array(phi)
        s2 = s3 = s4 = s1
        c2 = c3 = c4 = c1
    for _ in range(n):
        a1t, a1p, a1f = _accel(k, ps, td, pd, fd, ut, up, uf, fl, sg, cg)
        td2, pd2, fd2 = td + h2 * a1t, pd + h2 * a1p, fd + h2 * a1f
        a2t, a2p, a2f = _accel(k, ps + h2 * pd, td2, pd2, fd2, ut, up, uf, fl, sg, cg)
        td3, pd3, fd3 = td + h2 * a2t, pd + h2 * a2p, fd + h2 * a2f
        a3t, a3p, a3f = _accel(k, ps + h2 * pd2, td3, pd3, fd3, ut, up, uf, fl, sg, cg)
        td4, pd4, fd4 = td + h * a3t, pd + h * a3p, fd + h * a3f
        a4t, a4p, a4f = _accel(k, ps + h * pd3, td4, pd4, fd4, ut, up, uf, fl, sg, cg)
        if not yaw_still:
            f2, f3, f4 = phi + h2 * fd, phi + h2 * fd2, phi + h * fd3
            (s1, c1), (s2, c2), (s3, c3), (s4, c4) = (sin_cos_array(a) for a in (phi, f2, f3, f4))
        x = x + h6r * (td * c1 + 2.0 * (td2 * c2 + td3 * c3) + td4 * c4)
        y = y + h6r * (td * s1 + 2.0 * (td2 * s2 + td3 * s3) + td4 * s4)
        th = th + h6 * (td + 2.0 * (td2 + td3) + td4)
        ps = ps + h6 * (pd + 2.0 * (pd2 + pd3) + pd4)
        phi = phi + h6 * (fd + 2.0 * (fd2 + fd3) + fd4)
        td = td + h6 * (a1t + 2.0 * (a2t + a3t) + a4t)
        pd = pd + h6 * (a1p + 2.0 * (a2p + a3p) + a4p)
        fd = fd + h6 * (a1f + 2.0 * (a2f + a3f) + a4f)
    return th, ps, td, pd, phi, fd, x, y


TILE_MEMBERS = 8192  # rk4 runs on slices of this many members: its ~40 live arrays stay in cache (20% at 100,000 members)
_SUBSTEPS = (scalar_body.SUBSTEPS, scalar_body.SUBSTEPS, scalar_body.SUBSTEPS_FAST, scalar_body.SUBSTEPS_FAST)  # by group code
_FREE_STATE = ("theta_rad", "psi_rad", "theta_dot_rad_s", "psi_dot_rad_s", "phi_rad", "phi_dot_rad_s", "x_m", "y_m")


def _tiled(k: ModelConstants, n: int, still: bool, inputs: list, state: list) -> list:
    """rk4() of every member, TILE_MEMBERS at a time (slices are views: nothing is copied in)."""
    size = len(state[0])
    if size <= TILE_MEMBERS:
        return rk4(k, n, still, *inputs, *state)
    new = [np.empty_like(a) for a in state]
    for start in range(0, size, TILE_MEMBERS):
        tile = slice(start, start + TILE_MEMBERS)
        for dst, src in zip(new, rk4(k.take(tile), n, still, *(a[tile] for a in inputs), *(a[tile] for a in state))):
            dst[tile] = src
    return new


# the vk_body fields (sweep/vector/csrc/vk_kernels.h) and the arrays behind them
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
        self.kernel = ckernel.selected()  # the C kernels' module, or None: the numpy path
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
        """Body.step() of every member: PWM (any integers) at battery_v [V]; held members do not move. Returns the motor power [W]."""
        if self.kernel is not None:
            return self._c_step(pwm_l, pwm_r, battery_v, held)
        pwm_l = np.clip(pwm_l, -100, 100).astype(np.float64)
        pwm_r = np.clip(pwm_r, -100, 100).astype(np.float64)
        vmax = _VMAX_GAIN * battery_v - scalar_body.BATTERY_OFFSET_V
        np.maximum(vmax, 0.0, out=vmax)
        v_l = pwm_l * 0.01 * vmax
        v_r = pwm_r * 0.01 * vmax
        moving = ~held
        lying = moving & self.fallen
        free = moving & ~self.fallen
        if lying.any():
            self._lie_down(np.flatnonzero(lying))
        if free.size and free.all():
            self._integrate(None, v_l, v_r)
        elif free.any():
            self._integrate(np.flatnonzero(free), v_l, v_r)
        self.v_l_v, self.v_r_v = v_l, v_r
        k = self.k
        psd_thd = self.psi_dot_rad_s - self.theta_dot_rad_s
        hwp = k.hw * self.phi_dot_rad_s
        i_l = (v_l + k.kb * (psd_thd + hwp)) / k.rm
        i_r = (v_r + k.kb * (psd_thd - hwp)) / k.rm
        self.i_l_a, self.i_r_a = i_l, i_r
        return v_l * i_l + v_r * i_r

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

    def _c_step(self, pwm_l, pwm_r, battery_v, held) -> np.ndarray:
        """step() by the C kernel (vk_body_step): the same arrays, written in place, the same bits."""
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

    def _integrate(self, idx: np.ndarray | None, v_l: np.ndarray, v_r: np.ndarray) -> None:
        """Integrate the free members (idx: their positions, None: all) and mark those past the fall angle fallen."""
        k = self.k if idx is None else self.k.take(idx)
        pick = (lambda a: a) if idx is None else (lambda a: a[idx])
        state = [pick(getattr(self, name)) for name in _FREE_STATE]
        inputs = [pick(a) for a in (v_l, v_r, self.pitch_torque_nm, self.force_n, self.slope_rad)]
        pd, fd = state[3], state[5]
        lim = scalar_body.FAST_RATE_RAD_S
        fast = ~((-lim < pd) & (pd < lim) & (-lim < fd) & (fd < lim))
        uf = k.hwa * (inputs[1] - inputs[0])
        general = (inputs[4] != 0.0) | (fd != 0.0) | (uf != 0.0) | np.signbit(uf)
        code = fast.view(np.int8) * 2 + general.view(np.int8)
        first = int(code[0])
        if (code == first).all():
            new = _tiled(k, _SUBSTEPS[first], not first & 1, inputs, state)
        else:
            new = [np.empty_like(a) for a in state]
            for c in np.unique(code).tolist():
                sel = np.flatnonzero(code == c)
                out = rk4(k.take(sel), _SUBSTEPS[c], not c & 1, *(a[sel] for a in inputs), *(a[sel] for a in state))
                for dst, src in zip(new, out):
                    dst[sel] = src
        psi = new[1]
        falls = np.abs(psi) > k.fall_angle_rad
        if idx is None:
            for name, value in zip(_FREE_STATE, new):
                setattr(self, name, value)
            self.fallen |= falls
        else:
            for name, value in zip(_FREE_STATE, new):
                getattr(self, name)[idx] = value
            self.fallen[idx] |= falls

    def _lie_down(self, idx: np.ndarray) -> None:
        """Body._lie_down() (and _stop_wheels, _roll_arc) for the fallen free members at positions idx."""
        w = scalar_body.LIE_DOWN_OMEGA_RAD_S
        psi, psd = self.psi_rad[idx], self.psi_dot_rad_s[idx]
        target = np.copysign(scalar_body.LYING_ANGLE_RAD, psi)
        e0, de0 = psi - target, psd
        b = de0 + w * e0
        self.psi_rad[idx] = target + (e0 + b * TICK_S) * _LIE_DECAY
        self.psi_dot_rad_s[idx] = (de0 - w * b * TICK_S) * _LIE_DECAY
        th0, ph0 = self.theta_rad[idx], self.phi_rad[idx]
        td, fd = self.theta_dot_rad_s[idx], self.phi_dot_rad_s[idx]
        th1 = th0 + td * _STOP_GAIN
        ph1 = ph0 + fd * _STOP_GAIN
        self.theta_rad[idx] = th1
        self.phi_rad[idx] = ph1
        self.theta_dot_rad_s[idx] = td * _STOP_DECAY
        self.phi_dot_rad_s[idx] = fd * _STOP_DECAY
        half = 0.5 * (ph1 - ph0)
        turning = half != 0.0
        safe = np.where(turning, half, 1.0)
        chord = self.k.radius[idx] * (th1 - th0) * np.where(turning, sin_cos_array(safe)[0] / safe, 1.0)
        sin_mid, cos_mid = sin_cos_array(ph0 + half)
        self.x_m[idx] += chord * cos_mid
        self.y_m[idx] += chord * sin_mid
