"""The NXT sensors of N members: plant.sensors.NxtSensors' gyro ADC, encoders and battery ADC, read by the C engine
(vk_sensors_read), noise and faults included.

Each member's noise comes from its own streams, spawned from its seed as the
reference code spawns them (gyro, extra gyro, battery reading, in that order).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from core.records import StatusFlag
from plant.battery import BatteryConfig
from plant.sensors import _RAD2DEG, GyroConfig
from sim.batch.batch import SensorBatch
from sim.batch.ckernel import ArrayStruct
from sim.batch.noise import CNoise, LazyNoise, kernel_states
from sim.batch.plant import VectorBody

_BATTERY_LOW = int(StatusFlag.BATTERY_LOW)
_CONFIG = ("offset_counts", "drift_counts_per_s", "counts_per_rad_s", "noise_counts", "reading_noise_mv", "low_mv", "hw")
STATE = ("stuck", "stuck_counts", "extra_noise_counts", "glitch_l", "glitch_r", "forced_status")


class VectorSensors:
    """What each member's NXT reads from its body: one SensorBatch per tick, with seeded noise and injectable faults."""

    def __init__(self, body: VectorBody, gyros: Sequence[GyroConfig], batteries: Sequence[BatteryConfig],
                 seeds: Sequence[int]) -> None:
        n = len(seeds)
        self._body = body
        f64 = np.float64
        self.offset_counts = np.array([g.offset_counts for g in gyros], dtype=f64)
        self.drift_counts_per_s = np.array([g.drift_counts_per_s for g in gyros], dtype=f64)
        self.counts_per_rad_s = np.array([g.counts_per_dps * _RAD2DEG for g in gyros], dtype=f64)
        self.noise_counts = np.array([g.noise_counts for g in gyros], dtype=f64)
        self.reading_noise_mv = np.array([b.reading_noise_mv for b in batteries], dtype=f64)
        self.low_mv = np.array([b.low_mv for b in batteries], dtype=f64)
        self.hw = body.k.hw.copy()
        self.kernel = body.kernel
        self._gyro_noise, self._battery_noise = (CNoise(self.kernel, kernel_states(self.kernel, seeds, child)) for child in (0, 2))
        self._extra_noise = [LazyNoise(seed, 1) for seed in seeds]
        self.stuck = np.zeros(n, dtype=bool)
        self.stuck_counts = np.zeros(n, dtype=np.int64)
        self.extra_noise_counts = np.zeros(n, dtype=f64)
        self.glitch_l = np.zeros(n, dtype=np.int64)
        self.glitch_r = np.zeros(n, dtype=np.int64)
        self.forced_status = np.zeros(n, dtype=np.int64)
        self.any_extra = False
        self.any_stuck = False
        self.has_extra = np.zeros(n, dtype=bool)
        f64, i64, b = "float64", "int64", "bool"
        fields = [(name, self, name, f64) for name in _CONFIG]
        fields += [("stuck", self, "stuck", b), ("has_extra", self, "has_extra", b), ("stuck_counts", self, "stuck_counts", i64),
                   ("glitch_l", self, "glitch_l", i64), ("glitch_r", self, "glitch_r", i64), ("forced_status", self, "forced_status", i64),
                   ("psi_dot", body, "psi_dot_rad_s", f64), ("theta", body, "theta_rad", f64), ("psi", body, "psi_rad", f64),
                   ("phi", body, "phi_rad", f64)]
        self._c = ArrayStruct(self.kernel.ffi, "vk_sensors", fields, {"rad2deg": _RAD2DEG, "battery_low_bit": _BATTERY_LOW})
        self._c_out = self.kernel.ffi.new("int64_t *[5]")

    def keep(self, keep: np.ndarray) -> None:
        """Only the members where keep is True remain."""
        for name in _CONFIG + STATE:
            setattr(self, name, getattr(self, name)[keep])
        self._gyro_noise.keep(keep)
        self._battery_noise.keep(keep)
        self._extra_noise = [e for e, k in zip(self._extra_noise, keep.tolist()) if k]
        self.has_extra = self.has_extra[keep]
        self.any_extra = bool(self.extra_noise_counts.any())
        self.any_stuck = bool(self.stuck.any())

    def set_gyro_stuck(self, i: int, counts: int | None) -> None:
        """Member i's gyro ADC reads `counts` until set back to None."""
        self.stuck[i] = counts is not None
        self.stuck_counts[i] = 0 if counts is None else int(counts)
        self.any_stuck = bool(self.stuck.any())

    def set_gyro_extra_noise(self, i: int, counts: float) -> None:
        """Member i's extra gyro noise std [counts] (0: none)."""
        self.extra_noise_counts[i] = counts
        self.any_extra = bool(self.extra_noise_counts.any())

    def c_struct(self, n: int):
        """The vk_sensors over the current arrays."""
        return self._c.get(n)

    def noise_streams(self):
        """The gyro and battery noise streams as vk_pcg64 arrays, which the fused ticks draw from."""
        return self._gyro_noise.c_streams(), self._battery_noise.c_streams()

    def gyro_offset_counts(self, time_us: int | np.ndarray) -> np.ndarray:
        """NxtSensors.gyro_offset_counts(): the true offset with drift [counts], in its operation order (time_us: a column
        of T times gives T rows)."""
        return self.offset_counts + self.drift_counts_per_s * np.asarray(time_us, dtype=np.float64) * 1e-6

    def read(self, time_us: int, battery_v: np.ndarray) -> SensorBatch:
        """NxtSensors.read() of every member at time_us; draws this tick's noise, so once per tick."""
        n = len(self.offset_counts)
        ffi, lib = self.kernel.ffi, self.kernel.lib
        gyro_noise = self._gyro_noise.next()
        extra = ffi.NULL
        if self.any_extra:
            has = self.extra_noise_counts != 0.0
            if not np.array_equal(has, self.has_extra):
                self.has_extra = has
            values = np.zeros(n, dtype=np.float64)
            counts = self.extra_noise_counts
            for i in np.flatnonzero(has).tolist():
                values[i] = counts[i] * self._extra_noise[i].next()
            extra = ffi.from_buffer("double[]", values)
        s = self._c.get(n)
        battery_noise = self._battery_noise.next()
        out = np.empty((5, n), dtype=np.int64)
        ptrs = self._c_out
        for k in range(5):
            ptrs[k] = ffi.from_buffer("int64_t[]", out[k])
        battery_v = np.ascontiguousarray(battery_v, dtype=np.float64)
        lib.vk_sensors_read(s, time_us * 1e-6, ffi.from_buffer("double[]", np.ascontiguousarray(gyro_noise)), extra,
                            ffi.from_buffer("double[]", battery_v), ffi.from_buffer("double[]", np.ascontiguousarray(battery_noise)), ptrs)
        return SensorBatch(out[0], out[1], out[2], out[3], out[4])
