"""The NXT's sensor models, reading the body's state: HiTechnic gyro ADC, motor encoders, battery ADC.

Their faults (a stuck gyro, extra gyro noise, encoder jumps, status bits the
device reports) live here, not in the physics. Noise is deterministic: one SeedSequence per seed spawns three
independent streams (gyro, extra gyro, battery reading), in that order.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from core.errors import ConfigError
from core.records import SensorSample, StatusFlag
from plant.battery import BatteryConfig
from plant.body import Body
from plant.params import config_from_mapping

_NOISE_BLOCK = 4096
_RAD2DEG = 180.0 / math.pi
_BATTERY_LOW = int(StatusFlag.BATTERY_LOW)

_GYRO_LIMITS = {
    "offset_counts": (0.0, True, "gyro ADC value at rest, counts", 1023.0),
    "counts_per_dps": (0.0, False, "gyro sensitivity, counts per deg/s"),
    "drift_counts_per_s": (-math.inf, True, "offset drift, counts per second"),
    "noise_counts": (0.0, True, "white noise standard deviation, counts", 1023.0),  # beyond the ADC's whole range: no sensor
}


@dataclass(frozen=True)
class GyroConfig:
    """HiTechnic gyro as a 10-bit ADC: offset + sensitivity x rate + drift x t + noise, clipped 0..1023."""

    offset_counts: float = 600.0
    counts_per_dps: float = 1.0
    drift_counts_per_s: float = 0.0
    noise_counts: float = 0.5

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any], source: str = "gyro", base: GyroConfig | None = None) -> GyroConfig:
        """Validated gyro settings from a table over `base` (default: the defaults); unknown keys and bad values name the key."""
        return config_from_mapping(cls, table, source, _GYRO_LIMITS, base)

    def to_dict(self) -> dict[str, float]:
        """The settings as a JSON-able dict."""
        return dataclasses.asdict(self)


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


class NxtSensors:
    """What the NXT reads from a Body: one SensorSample per tick, with seeded noise and injectable faults."""

    __slots__ = ("gyro", "battery", "_body", "_hw", "_offset_counts", "_drift_counts_per_s", "_counts_per_rad_s",
                 "_noise_counts", "_reading_noise_mv", "_low_mv", "_gyro_noise", "_extra_noise", "_battery_noise",
                 "gyro_stuck_counts", "gyro_extra_noise_counts", "_enc_glitch_l", "_enc_glitch_r", "forced_status")

    def __init__(self, body: Body, gyro: GyroConfig | None = None, battery: BatteryConfig | None = None,
                 seed: int = 0) -> None:
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ConfigError(f"seed: expected an integer >= 0, got {seed!r}")
        self._body = body
        self.gyro = g = gyro or GyroConfig()
        self.battery = b = battery or BatteryConfig()
        p = body.params
        self._hw = p.W / (2 * p.R)
        self._offset_counts = g.offset_counts
        self._drift_counts_per_s = g.drift_counts_per_s
        self._counts_per_rad_s = g.counts_per_dps * _RAD2DEG
        self._noise_counts = g.noise_counts
        self._reading_noise_mv = b.reading_noise_mv
        self._low_mv = b.low_mv
        gyro_ss, extra_ss, batt_ss = np.random.SeedSequence(seed).spawn(3)
        self._gyro_noise = _Noise(gyro_ss).next
        self._extra_noise = _Noise(extra_ss).next
        self._battery_noise = _Noise(batt_ss).next
        self.gyro_stuck_counts: int | None = None
        self.gyro_extra_noise_counts = 0.0
        self._enc_glitch_l = self._enc_glitch_r = 0
        self.forced_status = 0

    # --- faults --------------------------------------------------------------------------------

    def set_gyro_stuck(self, counts: int | None) -> None:
        """The gyro ADC reads `counts` (clipped to 0..1023) until set back to None."""
        self.gyro_stuck_counts = None if counts is None else int(counts)

    def set_gyro_extra_noise(self, counts: float) -> None:
        """Extra gyro noise std [counts], from its own stream so switching it does not shift the base noise."""
        self.gyro_extra_noise_counts = float(counts)

    def encoder_glitch(self, dl_counts: int, dr_counts: int) -> None:
        """A one-off jump added to the left and right encoder counters."""
        self._enc_glitch_l += int(dl_counts)
        self._enc_glitch_r += int(dr_counts)

    def set_forced_status(self, bits: int) -> None:
        """Status bits (StatusFlag) the device reports on every sample until set back to 0: a fault the device itself detected."""
        if isinstance(bits, bool) or not isinstance(bits, int) or not 0 <= bits <= 255 or bits & StatusFlag.LINK_STALE:
            raise ConfigError(f"forced status: expected device StatusFlag bits (0..255, not LINK_STALE), got {bits!r}")
        self.forced_status = bits

    # --- readings ------------------------------------------------------------------------------

    def gyro_offset_counts(self, time_us: int) -> float:
        """The true gyro offset at time_us, including drift [counts]."""
        return self._offset_counts + self._drift_counts_per_s * time_us * 1e-6

    def read(self, time_us: int, battery_v: float) -> SensorSample:
        """The raw sample at time_us with the battery at battery_v [V]; draws this tick's noise, so once per tick."""
        body = self._body
        raw = (self._offset_counts + self._drift_counts_per_s * (time_us * 1e-6)
               + self._counts_per_rad_s * body.psi_dot_rad_s + self._noise_counts * self._gyro_noise())
        extra = self.gyro_extra_noise_counts
        if extra:
            raw += extra * self._extra_noise()
        stuck = self.gyro_stuck_counts
        adc = math.floor(raw + 0.5) if stuck is None else stuck
        if adc < 0:
            adc = 0
        elif adc > 1023:
            adc = 1023
        motor_deg = (body.theta_rad - body.psi_rad) * _RAD2DEG
        wheel_deg = self._hw * body.phi_rad * _RAD2DEG
        # the counters wrap at signed 32 bits
        enc_l = ((math.floor(motor_deg - wheel_deg) + self._enc_glitch_l + 0x80000000) & 0xFFFFFFFF) - 0x80000000
        enc_r = ((math.floor(motor_deg + wheel_deg) + self._enc_glitch_r + 0x80000000) & 0xFFFFFFFF) - 0x80000000
        mv = math.floor(battery_v * 1000.0 + self._reading_noise_mv * self._battery_noise() + 0.5)
        if mv < 0:
            mv = 0
        elif mv > 65535:
            mv = 65535
        return SensorSample(time_us & 0xFFFFFFFF, adc, enc_l, enc_r, mv,
                            (_BATTERY_LOW if mv < self._low_mv else 0) | self.forced_status)
