"""N scenario worlds advanced together: sim.world.World and plant.sim.Plant for every member, struct of arrays, bit for bit.

The common clock is the batch's tick; each member has its own robot, sensors,
battery, seed, operator settings, command schedule, disturbances and faults.
A tick is read_sensors() (the due events first), commands(), then
apply(pwm_l, pwm_r, mode); finish() takes members out of the batch.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from core.records import Mode
from core.timebase import TICK_US
from plant.sim import MAX_RATE_RAD_S
from plant.truth import PlantTruth
from sim.batch.batch import CommandBatch, SensorBatch
from sim.batch.battery import VectorBattery
from sim.batch.operator import VectorOperator
from sim.batch.plant import VectorBody
from sim.batch.sensors import VectorSensors
from sim.scenario import Scenario
from sim.world import STATUS_BITS, World, _tick_of

_MAX_SQUARES = MAX_RATE_RAD_S**2
_BALANCING = int(Mode.BALANCING)
TRUTH_FIELDS = tuple(f.name for f in PlantTruth.FIELDS)


class _Timeline:
    """(tick, member id, payload) entries of every member in one list sorted by tick, consumed in order."""

    def __init__(self, entries: list[tuple[int, int, object]]) -> None:
        self._entries = sorted(entries, key=lambda e: e[0])  # stable: each member's own order is kept
        self._next = 0
        self.next_tick = self._entries[0][0] if self._entries else math.inf

    def due(self, tick: int) -> list[tuple[int, object]]:
        """(member id, payload) of the entries at or before tick not yet consumed, in order."""
        entries, i = self._entries, self._next
        out = []
        while i < len(entries) and entries[i][0] <= tick:
            out.append(entries[i][1:])
            i += 1
        self._next = i
        self.next_tick = entries[i][0] if i < len(entries) else math.inf
        return out


class VectorWorld:
    """The robots of N scenarios (one per member), advanced one 4 ms tick per apply()."""

    def __init__(self, scenarios: Sequence[Scenario], members: Sequence[int] | None = None) -> None:
        n = len(scenarios)
        self.members = np.arange(n, dtype=np.int64) if members is None else np.asarray(members, dtype=np.int64)
        params = [s.robot for s in scenarios]
        gyros = [s.gyro for s in scenarios]
        batteries = [s.battery for s in scenarios]
        self.params = params
        self.body = VectorBody(params, [0.9] * n)
        self.battery = VectorBattery(batteries, self.body.kernel)
        self.sensors = VectorSensors(self.body, gyros, batteries, [s.seed for s in scenarios])
        self.operator = VectorOperator(self.body)
        self.ticks = np.array([s.ticks for s in scenarios], dtype=np.int64)
        self.release_tilt_rad = np.array([math.radians(s.release_tilt_deg) for s in scenarios], dtype=np.float64)
        self.stand_up_ticks = np.array([-1 if s.stand_up_after_s is None else _tick_of(s.stand_up_after_s) for s in scenarios],
                                       dtype=np.int64)
        self.fallen_since = np.full(n, -1, dtype=np.int64)
        self.motors_disabled = np.zeros(n, dtype=bool)
        self.diverged = np.zeros(n, dtype=bool)
        self.forward = np.zeros(n, dtype=np.int64)
        self.turn = np.zeros(n, dtype=np.int64)
        self.stop = np.zeros(n, dtype=np.int64)
        self.tick = 0
        self._pos = np.arange(n, dtype=np.int64)  # index of the position of each local member (-1: gone)
        self._active: list[dict[str, dict[int, object]]] = [{} for _ in range(n)]
        self._events = _Timeline([(t, j, action) for j, s in enumerate(scenarios)
                                  for t, _, action in sorted(World._events(s), key=lambda e: (e[0], e[1]))])
        self._steps = _Timeline([(_tick_of(c.t_s), j, (c.forward, c.turn)) for j, s in enumerate(scenarios) for c in s.commands])
        self.operator.hold(np.ones(n, dtype=bool))

    def __len__(self) -> int:
        return len(self.members)

    @property
    def time_us(self) -> int:
        """Simulated time since the start of the run (the same for every member)."""
        return self.tick * TICK_US

    @property
    def in_hands(self) -> np.ndarray:
        """The operator holds the member or is standing it up."""
        return self.operator.held | self.operator.standing_up

    # --- events ----------------------------------------------------------------------------------

    def _apply_event(self, j: int, event: tuple) -> None:
        """World._apply_event() for local member j (its original position in the batch)."""
        i = int(self._pos[j])
        if i < 0:
            return
        action, kind, index, value = event
        sensors = self.sensors
        if action == "glitch":
            sensors.glitch_l[i] += value
            sensors.glitch_r[i] += value
            return
        member_active = self._active[j]
        active = member_active.setdefault(kind, {})
        if action == "on":
            active[index] = value
        else:
            active.pop(index, None)
        values = list(active.values())
        body = self.body
        if kind == "push":
            body.force_n[i] = float(sum(v[0] for v in values))
            body.pitch_torque_nm[i] = float(sum(v[1] for v in values))
        elif kind == "slope":
            body.slope_rad[i] = float(values[-1] if values else 0.0)
        elif kind == "gyro_stuck":
            sensors.set_gyro_stuck(i, values[-1] if values else None)
        elif kind == "gyro_noise":
            sensors.set_gyro_extra_noise(i, float(values[0] if len(values) == 1 else math.sqrt(sum(v * v for v in values))))
        elif kind == "battery_dip":
            self.battery.set_dip(i, float(sum(values) if values else 0.0))
        elif kind in STATUS_BITS:
            sensors.forced_status[i] = sum(bit for k, bit in STATUS_BITS.items() if member_active.get(k))
            self.motors_disabled[i] = bool(member_active.get("motors_disabled"))

    def next_event_tick(self) -> float:
        """The next tick with a scenario event or a drive command step of some member (inf: none left)."""
        return min(self._events.next_tick, self._steps.next_tick)

    def advance(self, ticks: int) -> None:
        """`ticks` whole ticks were run in C (sim.batch.fused): the clock moves on and the battery changed."""
        self.tick += ticks
        self.battery.drawn()

    # --- the tick --------------------------------------------------------------------------------

    def read_sensors(self) -> SensorBatch:
        """Every member's sensor sample at the start of the current tick (due events applied first)."""
        events = self._events
        if events.next_tick <= self.tick:
            for j, event in events.due(self.tick):
                self._apply_event(j, event)
        with np.errstate(all="ignore"):
            return self.sensors.read(self.time_us, self.battery.terminal_v())

    def commands(self, tick: int | None = None) -> CommandBatch:
        """Every member's drive command in force at `tick` (default: the current tick); ticks asked in increasing order."""
        tick = self.tick if tick is None else tick
        steps = self._steps
        if steps.next_tick <= tick:
            for j, (forward, turn) in steps.due(tick):
                i = int(self._pos[j])
                if i >= 0:
                    self.forward[i], self.turn[i] = forward, turn
        return CommandBatch(self.forward, self.turn, self.stop)

    def apply(self, pwm_l: np.ndarray, pwm_r: np.ndarray, mode: np.ndarray) -> np.ndarray:
        """World.apply() of every member: the operator reacts to the mode, then the plant steps 4 ms.
        Returns the members that diverged this tick (Plant.step would raise PlantDiverged): they should leave."""
        operator, body, tick = self.operator, self.body, self.tick
        release = operator.held & (np.asarray(mode) == _BALANCING)
        if release.any():
            operator.release(release, self.release_tilt_rad)
        lying = body.fallen & ~release
        if lying.any():
            since = self.fallen_since
            seen = lying & (since >= 0)
            up = seen & (self.stand_up_ticks >= 0) & (tick - since >= self.stand_up_ticks)
            since[lying & (since < 0)] = tick
            if up.any():
                operator.stand_up(up)
                since[up] = -1
        if self.motors_disabled.any():
            pwm_l = np.where(self.motors_disabled, 0, pwm_l)
            pwm_r = np.where(self.motors_disabled, 0, pwm_r)
        with np.errstate(all="ignore"):
            battery_v = self.battery.terminal_v()
            if operator.standing_up.any():
                operator.tick()
            power_w = body.step(np.asarray(pwm_l), np.asarray(pwm_r), battery_v, operator.held | operator.standing_up)
            psd, thd, phd = body.psi_dot_rad_s, body.theta_dot_rad_s, body.phi_dot_rad_s
            bad = ~(psd * psd + thd * thd + phd * phd + power_w * power_w < _MAX_SQUARES)
            self.battery.draw(power_w, battery_v)
        self.diverged |= bad
        self.tick = tick + 1
        return bad

    def truth(self) -> dict[str, np.ndarray]:
        """Every member's PlantTruth now, field by field (time_us the same for all)."""
        b, n = self.body, len(self.members)
        with np.errstate(all="ignore"):
            values = {
                "time_us": np.full(n, self.time_us, dtype=np.int64),
                "psi_rad": b.psi_rad, "psi_dot_rad_s": b.psi_dot_rad_s, "theta_rad": b.theta_rad,
                "theta_dot_rad_s": b.theta_dot_rad_s, "phi_rad": b.phi_rad, "phi_dot_rad_s": b.phi_dot_rad_s,
                "x_m": b.x_m, "y_m": b.y_m, "v_l_v": b.v_l_v, "v_r_v": b.v_r_v, "i_l_a": b.i_l_a, "i_r_a": b.i_r_a,
                "battery_v": self.battery.terminal_v(), "gyro_offset_counts": self.sensors.gyro_offset_counts(self.time_us),
                "fallen": b.fallen, "held": self.operator.held,
            }
        return {name: values[name].copy() for name in TRUTH_FIELDS}

    def truth_of(self, i: int) -> PlantTruth:
        """The PlantTruth of the member at position i."""
        t = self.truth()
        return PlantTruth(**{name: t[name][i].item() for name in TRUTH_FIELDS})

    def finish(self, done: np.ndarray) -> np.ndarray:
        """The members where `done` is True leave the batch; returns their member ids, the rest compacted in order."""
        done = np.asarray(done, dtype=bool)
        gone = self.members[done]
        if gone.size:
            keep = ~done
            self.body.keep(keep)
            self.battery.keep(keep)
            self.sensors.keep(keep)
            self.operator.keep(keep)
            for name in ("members", "ticks", "release_tilt_rad", "stand_up_ticks", "fallen_since", "motors_disabled",
                         "diverged", "forward", "turn", "stop"):
                setattr(self, name, getattr(self, name)[keep])
            local = np.flatnonzero(self._pos >= 0)
            alive = local[keep]
            self._pos[:] = -1
            self._pos[alive] = np.arange(alive.size)
            self.params = [p for p, k in zip(self.params, keep.tolist()) if k]
        return gone
