"""Whole ticks of a chunk in one C call (vk_run_ticks): run_batch's tick, repeated in C while nothing in it needs Python.

Python keeps what is rare and irregular: scenario events and drive commands,
members ending, the operator letting go or standing a robot up, extra gyro
noise, firmware mode events, falls and divergence. `span()` says how many
ticks from now hold none of the first kinds; the kernel stops by itself on the
others, after the tick's firmware (its rest is run_batch's) or after the whole
tick (a fall, a divergence). Each member's arithmetic is that of the per-step
kernels, so the results are the same to the bit (tests/test_sweep_vector.py
compares every member with its single run).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core.records import Mode
from core.timebase import TICK_US
from plant.sim import MAX_RATE_RAD_S
from sim.batch.batch import CommandBatch, SensorBatch, TickBlock, VectorTick
from sim.batch.battery import CHARGE_PER_A
from sim.batch.cfirmware import CVectorFirmware, input_error
from sim.batch.ckernel import CTYPES
from sim.batch.metrics import VectorMetrics
from sim.batch.plant import c_consts
from sim.batch.world import VectorWorld

MAX_SPAN = 256  # ticks per call at most (the recorded ticks of a hook: 256 x (5 + NXF_N_OUT + VK_TRUTH_N) rows of n)
TRUTH_ROWS = ("psi_rad", "psi_dot_rad_s", "theta_rad", "theta_dot_rad_s", "phi_rad", "phi_dot_rad_s", "x_m", "y_m", "v_l_v", "v_r_v",
              "i_l_a", "i_r_a", "battery_v")  # vk_run's record_truth rows (VK_TRUTH_*), PlantTruth's names


@dataclass
class Stop:
    """Where a fused run stopped: `ticks` whole ticks done; `partial`, the next tick's sensors, commands and firmware outputs
    (metrics taken) when its rest is run_batch's; `diverged`, the members that diverged in the last tick done (or None);
    `recorded`, when asked for, the ticks done and the partial one as a TickBlock."""

    ticks: int
    partial: tuple[SensorBatch, CommandBatch, VectorTick] | None = None
    diverged: np.ndarray | None = None
    recorded: TickBlock | None = None


class FusedTicks:
    """The kernel's view of a batch (world, C firmwares, metrics), rebuilt for each call since members leave in between."""

    def __init__(self, world: VectorWorld, firmware: CVectorFirmware, metrics: VectorMetrics) -> None:
        self.world, self.firmware, self.metrics = world, firmware, metrics
        self.kernel = world.body.kernel
        self._status = self.kernel.ffi.new("int64_t *")

    def span(self, tick: int) -> int:
        """How many ticks from `tick` on the kernel may run: none with an event, a drive command step, a member's end or a
        stand-up in it, nor while extra gyro noise is on or a robot is being stood up."""
        w = self.world
        if w.sensors.any_extra or w.operator.standing_up.any():
            return 0
        limit = min(w.next_event_tick(), float(w.ticks.min()) - 1, tick + MAX_SPAN) - tick
        fallen = w.body.fallen
        if fallen.any():
            since = w.fallen_since[fallen]
            if (since < 0).any():
                return 0
            up = w.stand_up_ticks[fallen]
            standing = up >= 0
            if standing.any():
                limit = min(limit, float((since[standing] + up[standing]).min()) - tick)
        return max(0, int(limit)) if math.isfinite(limit) else MAX_SPAN

    def run(self, tick: int, ticks: int, record: bool) -> Stop:
        """Up to `ticks` ticks from `tick` (a span() at most); `record` keeps each tick's inputs, outputs and truth for a hook."""
        w, fw, ffi, lib = self.world, self.firmware, self.kernel.ffi, self.kernel.lib
        n = len(w)
        n_out = lib.NXF_N_OUT
        sensors = np.empty((ticks if record else 1, 5, n), dtype=np.int64)
        out = np.empty((ticks if record else 1, n_out, n), dtype=np.int64)
        scratch = {name: np.empty(n, dtype=dtype) for name, dtype in (("pwm_l", np.int64), ("pwm_r", np.int64), ("battery_v", np.float64),
                                                                         ("power", np.float64), ("diverged", np.bool_),
                                                                         ("fallen_before", np.bool_), ("n_events", np.int32),
                                                                         ("gyro_noise", np.float64), ("battery_noise", np.float64))}
        commands = w.commands(tick)
        held = np.ascontiguousarray(w.operator.held, dtype=np.bool_)
        disabled = np.ascontiguousarray(w.motors_disabled, dtype=np.bool_)
        fb = ffi.from_buffer
        keep = [commands, held, disabled]
        r = ffi.new("vk_run *")
        r.n, r.tick0, r.tick_us, r.balancing_mode = n, tick, TICK_US, int(Mode.BALANCING)
        r.max_squares, r.charge_per_a = MAX_RATE_RAD_S**2, CHARGE_PER_A
        r.body, r.body_consts = w.body.c_struct(), c_consts(ffi)
        r.sensors_cfg, r.battery, r.metrics = w.sensors.c_struct(n), w.battery.c_struct(n), self.metrics.c_struct(n)
        r.fw, r.bounds = fw.c_firmwares(), fw.c_bounds()
        r.forward, r.turn, r.stop = (fb("int64_t[]", a) for a in (commands.forward, commands.turn, commands.stop))
        r.held, r.motors_disabled = fb("bool[]", held), fb("bool[]", disabled)
        r.gyro_streams, r.battery_streams = w.sensors.noise_streams()
        r.sensors, r.out = fb("int64_t[]", sensors), fb("int64_t[]", out)
        r.record_sensors = fb("int64_t[]", sensors) if record else ffi.NULL
        r.record_out = fb("int64_t[]", out) if record else ffi.NULL
        truth = np.empty((ticks, len(TRUTH_ROWS), n), dtype=np.float64) if record else None
        r.record_truth = fb("double[]", truth) if record else ffi.NULL
        if record:
            fallen, held = w.body.fallen.copy(), w.operator.held.copy()  # neither changes inside a call
        for name, a in scratch.items():
            setattr(r, name, fb(CTYPES[a.dtype.name], a))
        done = int(lib.vk_run_ticks(r, ticks, self._status))
        del keep
        status = int(self._status[0])
        if status >= lib.VK_RUN_BAD_INPUT:
            row = sensors[done if record else 0]
            values = [*row, commands.forward, commands.turn, commands.stop]
            raise input_error(status - lib.VK_RUN_BAD_INPUT, values, fw.c_bounds())
        partial = status == lib.VK_RUN_PARTIAL
        metered = done + partial
        w.advance(done)
        self.metrics.ticks += metered
        last = (done if partial else done - 1) if record else 0
        if metered:
            fw.absorb(out[last], metered)
        stop = Stop(done)
        if record:
            stop.recorded = self._block(tick, metered, sensors, commands, out, truth, (fallen, held),
                                        scratch["n_events"] if partial else None)
        if partial:
            row = done if record else 0
            stop.partial = SensorBatch(*sensors[row]), commands, fw.tick_of(tick + done, out[row], scratch["n_events"])
        elif status == lib.VK_RUN_STOPPED:
            stop.diverged = scratch["diverged"].copy()
            w.diverged |= stop.diverged
        return stop

    def _block(self, tick: int, ticks: int, sensors: np.ndarray, commands: CommandBatch, out: np.ndarray, truth: np.ndarray,
               flags: tuple[np.ndarray, np.ndarray], n_events: np.ndarray | None) -> TickBlock:
        """The TickBlock of the `ticks` ticks from `tick` that a call recorded (n_events: the last one's, if it has events)."""
        n = len(self.world)
        time_us = ((tick + np.arange(ticks, dtype=np.int64)) * TICK_US)[:, None]
        rows = {name: truth[:ticks, k] for k, name in enumerate(TRUTH_ROWS)}
        rows["time_us"] = np.broadcast_to(time_us, (ticks, n))
        rows["gyro_offset_counts"] = self.world.sensors.gyro_offset_counts(time_us)
        for name, flag in zip(("fallen", "held"), flags):
            rows[name] = np.broadcast_to(flag, (ticks, n))
        command_rows = np.stack([commands.forward, commands.turn, commands.stop])
        events = self.firmware.tick_of(tick + ticks - 1, out[ticks - 1], n_events).events if n_events is not None else []
        return TickBlock(tick, sensors[:ticks], np.broadcast_to(command_rows, (ticks, 3, n)), out[:ticks], rows, events)
