"""The simulated robot that SIL and the HIL device emulator drive once per 4 ms tick.

`Plant.read_sensors()` gives what the NXT would read now (gyro ADC, motor
encoders, battery mV); `Plant.step(pwm_l, pwm_r)` applies the PWM duties for
exactly 4 ms. The body is integrated with classic RK4 on plain floats, at
SUBSTEPS sub-steps per tick, or SUBSTEPS_FAST while the body pitches or yaws
faster than FAST_RATE_RAD_S (docs/plant.md gives the error and the cost).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from firmware_py.errors import ConfigError
from firmware_py.records import SensorSample, StatusFlag
from firmware_py.timebase import TICK_S, TICK_US
from plant.dynamics import make_model
from plant.params import RobotParams, number_in_range
from plant.truth import PlantTruth

SUBSTEPS = 2
SUBSTEPS_FAST = 8
FAST_RATE_RAD_S = 8.0
BATTERY_GAIN = 0.001089
BATTERY_OFFSET_V = 0.625
LYING_ANGLE_RAD = 1.35
LIE_DOWN_OMEGA_RAD_S = 20.0
WHEEL_STOP_TAU_S = 0.05
STAND_UP_S = 0.5
_NOISE_BLOCK = 4096
_RAD2DEG = 180.0 / math.pi
_BATTERY_LOW = int(StatusFlag.BATTERY_LOW)


def _config_from_mapping(cls: type, table: Mapping[str, Any], source: str, limits: dict[str, tuple]):
    """cls(**table) with every value checked against limits: key -> (lo, lo inclusive, meaning[, hi])."""
    if not isinstance(table, Mapping):
        raise ConfigError(f"{source}: expected a table, got {type(table).__name__}")
    values = {}
    for key, value in table.items():
        if key not in limits:
            raise ConfigError(f"{source}: unknown key {key!r} (known: {', '.join(limits)})")
        lo, inclusive, meaning, *hi = limits[key]
        values[key] = number_in_range(value, f"{source}: {key}", meaning, lo, inclusive)
        if hi and values[key] > hi[0]:
            raise ConfigError(f"{source}: {key}: expected a value <= {hi[0]:g} ({meaning}), got {value!r}")
    return cls(**values)


_GYRO_LIMITS = {
    "offset_counts": (0.0, True, "gyro ADC value at rest, counts", 1023.0),
    "counts_per_dps": (0.0, False, "gyro sensitivity, counts per deg/s"),
    "drift_counts_per_s": (-math.inf, True, "offset drift, counts per second"),
    "noise_counts": (0.0, True, "white noise standard deviation, counts"),
}


@dataclass(frozen=True)
class GyroConfig:
    """HiTechnic gyro as a 10-bit ADC: offset + sensitivity x rate + drift x t + noise, clipped 0..1023."""

    offset_counts: float = 600.0
    counts_per_dps: float = 1.0
    drift_counts_per_s: float = 0.0
    noise_counts: float = 0.5

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any], source: str = "gyro") -> "GyroConfig":
        """Validated gyro settings from a table; unknown keys and bad values name the key."""
        return _config_from_mapping(cls, table, source, _GYRO_LIMITS)


_BATTERY_LIMITS = {
    "initial_mv": (0.0, False, "no-load voltage at start, mV"),
    "internal_resistance_ohm": (0.0, True, "internal resistance, ohm"),
    "drop_mv_per_mah": (0.0, True, "no-load voltage fall per mAh drawn"),
    "reading_noise_mv": (0.0, True, "reading noise standard deviation, mV"),
    "floor_mv": (0.0, True, "lowest no-load voltage, mV"),
    "idle_current_ma": (0.0, True, "current drawn by the brick itself, mA"),
    "low_mv": (0.0, True, "reading below which BATTERY_LOW is flagged, mV"),
}


@dataclass(frozen=True)
class BatteryConfig:
    """Battery: no-load voltage falling with charge drawn (down to a floor), minus R_int x current."""

    initial_mv: float = 8000.0
    internal_resistance_ohm: float = 0.5
    drop_mv_per_mah: float = 1.0
    reading_noise_mv: float = 5.0
    floor_mv: float = 6000.0
    idle_current_ma: float = 60.0
    low_mv: float = 6500.0

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any], source: str = "battery") -> "BatteryConfig":
        """Validated battery settings from a table; unknown keys and bad values name the key."""
        return _config_from_mapping(cls, table, source, _BATTERY_LIMITS)


class _Noise:
    """Standard normals from a seeded Generator, drawn in blocks to keep the per-tick cost low."""

    __slots__ = ("_gen", "_block", "_i")

    def __init__(self, seed_seq: np.random.SeedSequence) -> None:
        self._gen = np.random.Generator(np.random.PCG64(seed_seq))
        self._block: list[float] = self._gen.standard_normal(_NOISE_BLOCK).tolist()
        self._i = 0

    def next(self) -> float:
        """The next standard normal value."""
        i = self._i
        if i == _NOISE_BLOCK:
            self._block = self._gen.standard_normal(_NOISE_BLOCK).tolist()
            i = 0
        self._i = i + 1
        return self._block[i]


_FREE, _HELD, _FALLEN, _STANDING = range(4)


def _int32(value: int) -> int:
    return ((value + 0x80000000) & 0xFFFFFFFF) - 0x80000000


class Plant:
    """The NXTway-GS on a floor, with its motors, battery and sensors; advanced 4 ms per step()."""

    def __init__(
        self,
        params: RobotParams | None = None,
        gyro: GyroConfig | None = None,
        battery: BatteryConfig | None = None,
        seed: int = 0,
        fall_angle_rad: float = 0.9,
    ) -> None:
        if not fall_angle_rad > 0.0:
            raise ConfigError(f"fall_angle_rad: expected a value > 0, got {fall_angle_rad!r}")
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ConfigError(f"seed: expected an integer >= 0, got {seed!r}")
        self.params = params or RobotParams()
        self.gyro = gyro or GyroConfig()
        self.battery = battery or BatteryConfig()
        self.fall_angle_rad = float(fall_angle_rad)
        self._accel, self._inputs = make_model(self.params)
        p = self.params
        self._hw = p.W / (2 * p.R)
        self._kb = p.Kb
        self._rm = p.Rm
        gyro_ss, extra_ss, batt_ss = np.random.SeedSequence(seed).spawn(3)
        self._gyro_noise = _Noise(gyro_ss)
        self._extra_noise = _Noise(extra_ss)
        self._batt_noise = _Noise(batt_ss)
        self.time_us = 0
        self._mode = _FREE
        self._theta = self._psi = self._theta_dot = self._psi_dot = 0.0
        self._phi = self._phi_dot = self._x = self._y = 0.0
        self._v_l = self._v_r = self._i_l = self._i_r = 0.0
        self._i_batt_a = self.battery.idle_current_ma * 1e-3
        self._charge_mah = 0.0
        self._stand_t_s = 0.0
        self._stand_psi0 = 0.0
        self._enc_glitch_l = self._enc_glitch_r = 0
        self.pitch_torque_nm = 0.0
        self.force_n = 0.0
        self.slope_rad = 0.0
        self.gyro_stuck_counts: int | None = None
        self.gyro_extra_noise_counts = 0.0
        self.battery_dip_mv = 0.0

    # --- state queries -------------------------------------------------------------------------

    @property
    def fallen(self) -> bool:
        """The robot lies on the floor (until stand_up())."""
        return self._mode == _FALLEN

    @property
    def held(self) -> bool:
        """An operator holds the robot upright and still."""
        return self._mode == _HELD

    @property
    def standing_up(self) -> bool:
        """An operator is rotating the fallen robot upright (stand_up(), until it is held)."""
        return self._mode == _STANDING

    def battery_v(self) -> float:
        """The true battery terminal voltage now [V]."""
        b = self.battery
        v_oc_mv = b.initial_mv - b.drop_mv_per_mah * self._charge_mah
        if v_oc_mv < b.floor_mv:
            v_oc_mv = b.floor_mv
        mv = v_oc_mv - b.internal_resistance_ohm * self._i_batt_a * 1000.0 - self.battery_dip_mv
        return mv * 1e-3 if mv > 0.0 else 0.0

    def gyro_offset_counts(self) -> float:
        """The true gyro offset now, including drift [counts]."""
        return self.gyro.offset_counts + self.gyro.drift_counts_per_s * self.time_us * 1e-6

    def truth(self) -> PlantTruth:
        """The true physical state now."""
        return PlantTruth(
            self.time_us, self._psi, self._psi_dot, self._theta, self._theta_dot, self._phi, self._phi_dot,
            self._x, self._y, self._v_l, self._v_r, self._i_l, self._i_r, self.battery_v(),
            self.gyro_offset_counts(), self._mode == _FALLEN, self._mode == _HELD,
        )

    # --- operator and disturbances -------------------------------------------------------------

    def hold(self) -> None:
        """An operator holds the robot upright and still (psi = 0, no motion); sensors keep reading."""
        self._mode = _HELD
        self._psi = self._theta_dot = self._psi_dot = self._phi_dot = 0.0

    def release(self, psi_rad: float = 0.0) -> None:
        """Let go of the robot, upright or with an initial tilt, at rest."""
        self._mode = _FREE
        self._psi = float(psi_rad)
        self._theta_dot = self._psi_dot = self._phi_dot = 0.0

    def stand_up(self) -> None:
        """Pick the robot up: rotate it upright over STAND_UP_S (the gyro sees it), then hold it."""
        self._mode = _STANDING
        self._stand_t_s = 0.0
        self._stand_psi0 = self._psi
        self._theta_dot = self._phi_dot = 0.0

    def set_state(
        self,
        psi_rad: float | None = None,
        psi_dot_rad_s: float | None = None,
        theta_rad: float | None = None,
        theta_dot_rad_s: float | None = None,
        phi_rad: float | None = None,
        phi_dot_rad_s: float | None = None,
    ) -> None:
        """Put the robot free in a given state (values not given are kept); for tests and scenarios."""
        self._mode = _FREE
        for name, value in (("_psi", psi_rad), ("_psi_dot", psi_dot_rad_s), ("_theta", theta_rad),
                            ("_theta_dot", theta_dot_rad_s), ("_phi", phi_rad), ("_phi_dot", phi_dot_rad_s)):
            if value is not None:
                setattr(self, name, float(value))

    def set_external(self, pitch_torque_nm: float = 0.0, force_n: float = 0.0) -> None:
        """Apply a pitch torque on the body and a force along the path at its centre of mass until changed."""
        self.pitch_torque_nm = float(pitch_torque_nm)
        self.force_n = float(force_n)

    def encoder_glitch(self, dl_counts: int, dr_counts: int) -> None:
        """A one-off jump added to the left and right encoder counters."""
        self._enc_glitch_l += int(dl_counts)
        self._enc_glitch_r += int(dr_counts)

    # --- the tick ------------------------------------------------------------------------------

    def read_sensors(self) -> SensorSample:
        """The raw NXT sensor sample now; draws this tick's noise, so call it once per tick."""
        g = self.gyro
        t_s = self.time_us * 1e-6
        raw = (g.offset_counts + g.drift_counts_per_s * t_s + g.counts_per_dps * _RAD2DEG * self._psi_dot
               + g.noise_counts * self._gyro_noise.next())
        extra = self.gyro_extra_noise_counts
        if extra:
            raw += extra * self._extra_noise.next()
        stuck = self.gyro_stuck_counts
        if stuck is not None:
            adc = int(stuck)
        else:
            adc = math.floor(raw + 0.5)
        if adc < 0:
            adc = 0
        elif adc > 1023:
            adc = 1023
        motor_deg = (self._theta - self._psi) * _RAD2DEG
        wheel_deg = self._hw * self._phi * _RAD2DEG
        enc_l = _int32(math.floor(motor_deg - wheel_deg) + self._enc_glitch_l)
        enc_r = _int32(math.floor(motor_deg + wheel_deg) + self._enc_glitch_r)
        b = self.battery
        mv = math.floor(self.battery_v() * 1000.0 + b.reading_noise_mv * self._batt_noise.next() + 0.5)
        if mv < 0:
            mv = 0
        elif mv > 65535:
            mv = 65535
        return SensorSample(self.time_us & 0xFFFFFFFF, adc, enc_l, enc_r, mv, _BATTERY_LOW if mv < b.low_mv else 0)

    def step(self, pwm_l: int, pwm_r: int) -> None:
        """Apply the PWM duties (saturated to -100..100) for exactly one 4 ms tick."""
        pwm_l = -100 if pwm_l < -100 else (100 if pwm_l > 100 else pwm_l)
        pwm_r = -100 if pwm_r < -100 else (100 if pwm_r > 100 else pwm_r)
        vb_v = self.battery_v()
        vmax = BATTERY_GAIN * 1000.0 * vb_v - BATTERY_OFFSET_V
        if vmax < 0.0:
            vmax = 0.0
        v_l = pwm_l * 0.01 * vmax
        v_r = pwm_r * 0.01 * vmax
        mode = self._mode
        if mode == _FREE:
            self._integrate(v_l, v_r)
            if abs(self._psi) > self.fall_angle_rad:
                self._mode = _FALLEN
        elif mode == _FALLEN:
            self._lie_down()
        elif mode == _STANDING:
            self._stand()
        self.time_us += TICK_US
        self._v_l, self._v_r = v_l, v_r
        kb, rm = self._kb, self._rm
        hwp = self._hw * self._phi_dot
        i_l = (v_l + kb * (self._psi_dot - self._theta_dot + hwp)) / rm
        i_r = (v_r + kb * (self._psi_dot - self._theta_dot - hwp)) / rm
        self._i_l, self._i_r = i_l, i_r
        b = self.battery
        i_batt = b.idle_current_ma * 1e-3
        if vb_v > 0.1:
            i_batt += (v_l * i_l + v_r * i_r) / vb_v
        self._i_batt_a = i_batt
        charge = self._charge_mah + i_batt * (TICK_S / 3.6)
        self._charge_mah = charge if charge > 0.0 else 0.0

    def _integrate(self, v_l: float, v_r: float) -> None:
        acc = self._accel
        phi = self._phi
        if self.slope_rad:
            sg = math.sin(self.slope_rad) * math.cos(phi)
            cg = math.sqrt(1.0 - sg * sg)
        else:
            sg, cg = 0.0, 1.0
        ut, up, uf, fl = self._inputs(v_l, v_r, self.pitch_torque_nm, self.force_n, sg)
        th, ps, td, pd, fd = self._theta, self._psi, self._theta_dot, self._psi_dot, self._phi_dot
        th0, ph0 = th, phi
        n = SUBSTEPS if -FAST_RATE_RAD_S < pd < FAST_RATE_RAD_S and -FAST_RATE_RAD_S < fd < FAST_RATE_RAD_S else SUBSTEPS_FAST
        h = TICK_S / n
        h2 = 0.5 * h
        h6 = h / 6.0
        for _ in range(n):
            a1t, a1p, a1f = acc(ps, td, pd, fd, ut, up, uf, fl, sg, cg)
            td2, pd2, fd2 = td + h2 * a1t, pd + h2 * a1p, fd + h2 * a1f
            a2t, a2p, a2f = acc(ps + h2 * pd, td2, pd2, fd2, ut, up, uf, fl, sg, cg)
            td3, pd3, fd3 = td + h2 * a2t, pd + h2 * a2p, fd + h2 * a2f
            a3t, a3p, a3f = acc(ps + h2 * pd2, td3, pd3, fd3, ut, up, uf, fl, sg, cg)
            td4, pd4, fd4 = td + h * a3t, pd + h * a3p, fd + h * a3f
            a4t, a4p, a4f = acc(ps + h * pd3, td4, pd4, fd4, ut, up, uf, fl, sg, cg)
            th += h6 * (td + 2.0 * (td2 + td3) + td4)
            ps += h6 * (pd + 2.0 * (pd2 + pd3) + pd4)
            phi += h6 * (fd + 2.0 * (fd2 + fd3) + fd4)
            td += h6 * (a1t + 2.0 * (a2t + a3t) + a4t)
            pd += h6 * (a1p + 2.0 * (a2p + a3p) + a4p)
            fd += h6 * (a1f + 2.0 * (a2f + a3f) + a4f)
        self._theta, self._psi, self._theta_dot, self._psi_dot = th, ps, td, pd
        self._phi, self._phi_dot = phi, fd
        self._advance_floor(th - th0, ph0, phi)

    def _advance_floor(self, d_theta: float, phi0: float, phi1: float) -> None:
        ds = self.params.R * d_theta
        mid = 0.5 * (phi0 + phi1)
        self._x += ds * math.cos(mid)
        self._y += ds * math.sin(mid)

    def _stop_wheels(self) -> None:
        decay = math.exp(-TICK_S / WHEEL_STOP_TAU_S)
        gain = WHEEL_STOP_TAU_S * (1.0 - decay)
        th0, ph0 = self._theta, self._phi
        self._theta += self._theta_dot * gain
        self._phi += self._phi_dot * gain
        self._theta_dot *= decay
        self._phi_dot *= decay
        self._advance_floor(self._theta - th0, ph0, self._phi)

    def _lie_down(self) -> None:
        """Critically damped settling of the body onto the floor at the lying angle; wheels stop."""
        w = LIE_DOWN_OMEGA_RAD_S
        target = math.copysign(LYING_ANGLE_RAD, self._psi)
        e0, de0 = self._psi - target, self._psi_dot
        b = de0 + w * e0
        decay = math.exp(-w * TICK_S)
        self._psi = target + (e0 + b * TICK_S) * decay
        self._psi_dot = (de0 - w * b * TICK_S) * decay
        self._stop_wheels()

    def _stand(self) -> None:
        """Rotate the body upright along a half-cosine over STAND_UP_S, then hold it."""
        t = self._stand_t_s + TICK_S
        self._stand_t_s = t
        self._theta_dot = self._phi_dot = 0.0
        if t >= STAND_UP_S - 1e-9:
            self.hold()
            return
        k = math.pi / STAND_UP_S
        self._psi = self._stand_psi0 * 0.5 * (1.0 + math.cos(k * t))
        self._psi_dot = -self._stand_psi0 * 0.5 * k * math.sin(k * t)
