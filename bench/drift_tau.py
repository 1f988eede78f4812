"""SIL experiment behind the gyro drift tracking time constant (docs/firmware.md, "Drift compensation").

For each drift_tau_s (with drift_psi_tau_s = 2 x tau: critically damped),
closes the loop between the firmware and plant.sim.Plant and reports:
- drift: 5 min with the gyro offset drifting 0.05 counts/s: max |true psi|,
  max |estimated - true psi| over the last 4 minutes, final distance;
- push: a 0.1 s, 3 N shove while balancing: max |true psi|, settling distance;
- step: a 0.05 s, 0.03 N m pitch-torque kick, then the RMS pitch over 10 s.
Usage: python3 bench/drift_tau.py [tau ...]   (0 = tracking off)
"""

from __future__ import annotations

import math
import sys

from firmware_py.config import FirmwareConfig
from firmware_py.firmware import Firmware
from firmware_py.records import DriveCommand, Mode
from plant.sim import GyroConfig, Plant

TICK_US = 4000


class _Hal:
    def __init__(self, plant: Plant, events):
        self.plant, self.events, self.tick = plant, events, 0
        plant.hold()

    def read_sensors(self):
        self.events(self.tick, self.plant)
        return self.plant.read_sensors()

    def read_command(self):
        return DriveCommand(0, 0)

    def write_actuators(self, cmd):
        if self.plant.held and cmd.mode == Mode.BALANCING:
            self.plant.release(0.0)
        self.plant.step(cmd.pwm_l, cmd.pwm_r)
        self.tick += 1

    def now_us(self):
        return self.tick * TICK_US


def _run(cfg: FirmwareConfig, ticks: int, gyro: GyroConfig, events, seed: int):
    plant = Plant(gyro=gyro, seed=seed)
    hal = _Hal(plant, events)
    fw = Firmware(cfg)
    max_psi = max_err_late = 0.0
    sq = 0.0
    n = 0
    fell = None
    for k in range(ticks):
        rec = fw.tick(hal)
        t = plant.truth()
        if rec.actuator.mode == Mode.BALANCING and not t.held:
            max_psi = max(max_psi, abs(t.psi_rad))
            sq += t.psi_rad**2
            n += 1
            if k > 15000:
                max_err_late = max(max_err_late, abs(rec.state.psi_q24 / 2**24 - t.psi_rad))
        if fell is None and (t.fallen or rec.actuator.mode == Mode.FALLEN):
            fell = k * 0.004
    return {"max_psi_deg": math.degrees(max_psi), "est_err_deg": math.degrees(max_err_late), "x_m": plant.truth().x_m,
            "rms_psi_deg": math.degrees(math.sqrt(sq / max(n, 1))), "fell_s": fell}


def _impulse(start_s, dur_s, force_n=0.0, torque_nm=0.0):
    a, b = int(start_s / 0.004), int((start_s + dur_s) / 0.004)

    def ev(tick, plant):
        if tick == a:
            plant.set_external(force_n=force_n, pitch_torque_nm=torque_nm)
        elif tick == b:
            plant.set_external()

    return ev


def main(taus: list[float]) -> None:
    print(f"{'tau_s':>6} {'T_s':>5} | drift: {'max_psi':>7} {'est_err':>7} {'x_m':>6} {'fell':>6} | push: {'max_psi':>7} {'x_m':>6} | kick: {'rms_psi':>7}")
    for tau in taus:
        cfg = FirmwareConfig(drift_tau_s=tau, drift_psi_tau_s=2 * tau)
        d = _run(cfg, 75000, GyroConfig(offset_counts=598.0, drift_counts_per_s=0.05), lambda t, p: None, 16)
        p = _run(cfg, 3000, GyroConfig(), _impulse(4.0, 0.1, force_n=3.0), 14)
        k = _run(cfg, 3000, GyroConfig(), _impulse(2.0, 0.05, torque_nm=0.03), 15)
        fell = "-" if d["fell_s"] is None else f"{d['fell_s']:.0f}"
        print(f"{tau:6.2f} {2 * tau:5.1f} | drift: {d['max_psi_deg']:7.2f} {d['est_err_deg']:7.2f} {d['x_m']:6.3f} {fell:>6} | "
              f"push: {p['max_psi_deg']:7.2f} {p['x_m']:6.3f} | kick: {k['rms_psi_deg']:7.3f}", flush=True)


if __name__ == "__main__":
    main([float(a) for a in sys.argv[1:]] or [0.0, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0])
