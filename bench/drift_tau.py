"""SIL experiment behind the gyro drift tracking settings (docs/firmware.md, "Drift compensation").

For each tracker setting, closes the loop between the firmware and plant.sim.Plant and reports:
- drift: 5 min with the gyro offset drifting 0.05 counts/s: max |true psi|,
  max |estimated - true psi| over the last 4 minutes, mean (estimated - true) over the last 5 s;
- push: a 0.1 s, 3 N shove while balancing: max |true psi|, settling distance;
- kick: a 0.05 s, 0.03 N m pitch-torque kick, then the RMS pitch over 10 s;
- drive: the built-in default scenario (drive, turn, stop; 0.02 counts/s drift) through nxtway.sil's
  World and SilHal: max |estimated - true psi| after release, mean over its last 5 s, and the means
  over the last 5 s and over the whole run (after release) of the same scenario run for 120 s;
  x16: the mean and the largest max |estimated - true psi| over the default, drive_1m, heavy_payload
  and low_battery scenarios with seeds 1 to 4.
Usage: python3 bench/drift_tau.py            (the tracker variants, v1.0 first)
       python3 bench/drift_tau.py tau ...    (drift_tau_s sweep, drift_psi_tau_s = 2 tau, 0 = tracking off)
"""

from __future__ import annotations

import dataclasses
import math
import sys

from plant_hal import PlantHal

from core.records import Mode
from firmware_py.config import FirmwareConfig
from firmware_py.firmware import Firmware
from plant.sim import GyroConfig, Plant


def _run(cfg: FirmwareConfig, ticks: int, gyro: GyroConfig, events, seed: int):
    plant = Plant(gyro=gyro, seed=seed)
    hal = PlantHal(plant, events=events)
    fw = Firmware(cfg)
    max_psi = max_err_late = 0.0
    sq = 0.0
    n = 0
    fell = None
    tail = _TailMean(ticks - 1250)
    for k in range(ticks):
        rec = fw.tick(hal)
        t = plant.truth()
        if rec.actuator.mode == Mode.BALANCING and not t.held:
            max_psi = max(max_psi, abs(t.psi_rad))
            sq += t.psi_rad**2
            n += 1
            if k > 15000:
                max_err_late = max(max_err_late, abs(rec.state.psi_q24 / 2**24 - t.psi_rad))
            tail.add(k, rec.state.psi_q24 / 2**24 - t.psi_rad)
        if fell is None and (t.fallen or rec.actuator.mode == Mode.FALLEN):
            fell = k * 0.004
    return {"max_psi_deg": math.degrees(max_psi), "est_err_deg": math.degrees(max_err_late), "x_m": plant.truth().x_m, "tail_err_deg": tail.deg(),
            "rms_psi_deg": math.degrees(math.sqrt(sq / max(n, 1))), "fell_s": fell}


class _TailMean:
    """Mean of the estimate error from tick `start` on (constant memory)."""

    def __init__(self, start: int):
        self.start, self.sum, self.n = start, 0.0, 0

    def add(self, tick: int, err_rad: float) -> None:
        if tick >= self.start:
            self.sum += err_rad
            self.n += 1

    def deg(self) -> float:
        return math.degrees(self.sum / max(self.n, 1))


def drive_error(cfg: FirmwareConfig, duration_s: float | None = 20.0, scenario=None, seed: int | None = None) -> tuple[float, float, float]:
    """A scenario (default: the built-in one: drive, turn, stop) for duration_s: max |est - true psi| after release,
    its mean over the last 5 s and over the whole run after release [deg]."""
    from sim.scenario import default_scenario
    from sim.sil import SilHal
    from sim.world import CommandSchedule, World

    scenario = (scenario or default_scenario()).with_run_overrides(duration_s, seed)
    world = World(scenario)
    hal = SilHal(world, CommandSchedule(scenario))
    fw = Firmware(cfg)
    worst = 0.0
    tail = _TailMean(scenario.ticks - 1250)
    whole = _TailMean(0)
    for k in range(scenario.ticks):
        truth = world.truth()
        rec = fw.tick(hal)
        if not truth.held:
            err = rec.state.psi_q24 / 2**24 - truth.psi_rad
            worst = max(worst, abs(err))
            tail.add(k, err)
            whole.add(k, err)
    return math.degrees(worst), tail.deg(), whole.deg()


def _impulse(start_s, dur_s, force_n=0.0, torque_nm=0.0):
    a, b = int(start_s / 0.004), int((start_s + dur_s) / 0.004)

    def ev(tick, plant):
        if tick == a:
            plant.set_external(force_n=force_n, pitch_torque_nm=torque_nm)
        elif tick == b:
            plant.set_external()

    return ev


VARIANTS = {
    "v1.0 (no filter, no ramp, no hold)": dict(drift_rate_filter_s=0.0, drift_ramp_tau_s=0.0, drift_hold_rdot_rad_s=0.0),
    "filter 0.1, no ramp, no hold": dict(drift_ramp_tau_s=0.0, drift_hold_rdot_rad_s=0.0),
    "filter 0.1, ramp 8, no hold": dict(drift_hold_rdot_rad_s=0.0),
    "filter 0.1, ramp 8, hold 0.5 (default)": dict(),
    "filter 0.1, ramp 8, hold 0.3": dict(drift_hold_rdot_rad_s=0.3),
    "filter 0.1, ramp 8, hold 1.0": dict(drift_hold_rdot_rad_s=1.0),
    "filter 0.04, ramp 8, hold 0.5": dict(drift_rate_filter_s=0.04),
    "filter 0.3, ramp 8, hold 0.5": dict(drift_rate_filter_s=0.3),
    "filter 0.1, ramp 6, hold 0.5": dict(drift_ramp_tau_s=6.0),
    "filter 0.1, ramp 12, hold 0.5": dict(drift_ramp_tau_s=12.0),
}
DRIVES = ("drive_1m", "heavy_payload", "low_battery")


def row(cfg: FirmwareConfig) -> str:
    """One table row of the experiments for a configuration."""
    d = _run(cfg, 75000, GyroConfig(offset_counts=598.0, drift_counts_per_s=0.05), lambda t, p: None, 16)
    p = _run(cfg, 3000, GyroConfig(), _impulse(4.0, 0.1, force_n=3.0), 14)
    k = _run(cfg, 3000, GyroConfig(), _impulse(2.0, 0.05, torque_nm=0.03), 15)
    dmax, dtail, _ = drive_error(cfg)
    _, dtail120, dmean120 = drive_error(cfg, 120.0)
    many = [drive_error(cfg, None, sc, seed)[0] for sc in _drive_scenarios() for seed in (1, 2, 3, 4)]
    fell = "-" if d["fell_s"] is None else f"{d['fell_s']:.0f}"
    return (f"drift: {d['max_psi_deg']:6.2f} {d['est_err_deg']:6.2f} {d['tail_err_deg']:+6.2f} {fell:>4} | "
            f"push: {p['max_psi_deg']:6.2f} {p['x_m']:6.3f} | kick: {k['rms_psi_deg']:6.3f} | "
            f"drive: {dmax:5.2f} {dtail:+6.2f} {dtail120:+6.2f} {dmean120:+6.2f} | x16: {sum(many) / len(many):5.2f} {max(many):5.2f}")


HEADER = (f"drift: {'maxpsi':>6} {'esterr':>6} {'tail':>6} {'fell':>4} | push: {'maxpsi':>6} {'x_m':>6} | kick: {'rmspsi':>6} | "
          f"drive: {'maxerr':>5} {'tail':>6} {'tail120':>6} {'mean120':>6} | x16: {'mean':>5} {'max':>5}")


def _drive_scenarios():
    """The default scenario and the example scenarios that drive forward."""
    from pathlib import Path

    from sim.scenario import default_scenario, load_scenario

    root = Path(__file__).resolve().parents[1] / "scenarios"
    return [default_scenario()] + [load_scenario(root / f"{name}.toml") for name in DRIVES]


def main(taus: list[float]) -> None:
    if taus:
        print(f"{'tau_s':>6} {'T_s':>5} | {HEADER}")
        for tau in taus:
            cfg = FirmwareConfig(drift_tau_s=tau, drift_psi_tau_s=2 * tau, drift_ramp_tau_s=4 * tau if tau else 0.0)
            print(f"{tau:6.2f} {2 * tau:5.1f} | {row(cfg)}", flush=True)
        return
    print(f"{'variant':<38} | {HEADER}")
    for name, overrides in VARIANTS.items():
        print(f"{name:<38} | {row(dataclasses.replace(FirmwareConfig(), **overrides))}", flush=True)


if __name__ == "__main__":
    main([float(a) for a in sys.argv[1:]])
