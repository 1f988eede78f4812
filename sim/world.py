"""The scenario-driven robot: the plant plus the operator, disturbances and faults over time.

Both the SIL runner and the HIL device emulator drive a World once per 4 ms
tick: read the sensors, then apply the firmware's actuator command, which
advances the plant one tick. The operator holds the robot still while the
firmware calibrates and lets go when it starts balancing; a fallen robot is
stood up again if the scenario asks for it.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

from core.records import ActuatorCommand, DriveCommand, Mode, SensorSample, StatusFlag
from core.timebase import TICK_S, TICK_US
from plant.sim import Plant
from plant.truth import PlantTruth
from sim.scenario import Scenario

# the status bit each status fault kind (sim.scenario.STATUS_FAULT_KINDS) makes the device report
STATUS_BITS = {
    "gyro_fault": int(StatusFlag.GYRO_FAULT),
    "encoder_fault": int(StatusFlag.ENCODER_FAULT),
    "battery_low": int(StatusFlag.BATTERY_LOW),
    "motors_disabled": int(StatusFlag.MOTORS_DISABLED),
}

def _tick_of(t_s: float) -> int:
    return int(round(t_s / TICK_S))


def _end_tick_of(start_tick: int, end_s: float) -> int:
    """The tick an event starting at start_tick and ending at end_s ends on: at least one tick later, so that
    an end sorted before a start on the same tick cannot leave a short push or fault on for the rest of the run."""
    return max(start_tick + 1, _tick_of(end_s))


class _Timeline:
    """Events sorted by tick, consumed in order: flat memory, O(1) per tick."""

    def __init__(self, events: list[tuple[int, int, object]]):
        self._events = sorted(events, key=lambda e: (e[0], e[1]))
        self._next = 0
        self.next_tick: float = self._events[0][0] if self._events else math.inf  # of the next event not consumed

    def due(self, tick: int) -> Iterator[object]:
        """The actions of the events at or before `tick` not yet consumed, in order."""
        events = self._events
        while self._next < len(events) and events[self._next][0] <= tick:
            yield events[self._next][2]
            self._next += 1
        self.next_tick = events[self._next][0] if self._next < len(events) else math.inf


class CommandSchedule:
    """The scenario's drive commands as a function of the tick (held until the next step)."""

    def __init__(self, scenario: Scenario):
        self._steps = [(_tick_of(c.t_s), DriveCommand(c.forward, c.turn)) for c in scenario.commands]
        self._next = 0
        self._current = DriveCommand(0, 0)

    def at(self, tick: int) -> DriveCommand:
        """The command in force at `tick`; ticks must be asked in increasing order."""
        steps = self._steps
        while self._next < len(steps) and steps[self._next][0] <= tick:
            self._current = steps[self._next][1]
            self._next += 1
        return self._current


class World:
    """The robot of a scenario, advanced one 4 ms tick per actuator command."""

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        self.params = scenario.robot
        self.plant = Plant(self.params, scenario.gyro, scenario.battery, seed=scenario.seed)
        self.tick = 0
        self._release_tilt_rad = math.radians(scenario.release_tilt_deg)
        self._fallen_since: int | None = None
        self._stand_up_ticks = None if scenario.stand_up_after_s is None else _tick_of(scenario.stand_up_after_s)
        self._timeline = _Timeline(self._events(scenario))
        self._active: dict[str, dict[int, object]] = {}  # kind -> {index: value} of the disturbances and faults on now
        self._motors_disabled = False  # a motors_disabled fault is on: the plant's motors get 0 V whatever the firmware writes
        # looked up once for the per-tick path: read_sensors() and apply() only read these
        self._read_sensors, self._operator, self._body = self.plant.read_sensors, self.plant.operator, self.plant.body
        self.plant.hold()

    @staticmethod
    def _events(scenario: Scenario) -> list[tuple[int, int, object]]:
        """(tick, order, (action, kind, index, value)) triples: ends before starts at the same tick."""
        events: list[tuple[int, int, object]] = []
        for i, d in enumerate(scenario.disturbances):
            start = _tick_of(d.t_s)
            end = None if math.isinf(d.duration_s) else _end_tick_of(start, d.t_s + d.duration_s)
            value = (d.force_n, d.pitch_torque_nm) if d.kind == "push" else math.radians(d.angle_deg)
            events.append((start, 1, ("on", d.kind, i, value)))
            if end is not None:
                events.append((end, 0, ("off", d.kind, i, None)))
        for i, f in enumerate(scenario.faults):
            start = _tick_of(f.t_s)
            if f.kind == "encoder_glitch":
                events.append((start, 1, ("glitch", f.kind, i, int(f.value))))
                continue
            value = int(f.value) if f.kind == "gyro_stuck" else f.value
            events.append((start, 1, ("on", f.kind, i, value)))
            events.append((_end_tick_of(start, f.t_s + f.duration_s), 0, ("off", f.kind, i, None)))
        return events

    def _apply_event(self, event: tuple) -> None:
        """Start or end one disturbance or fault, then set the plant from every one still active of that kind:
        pushes and battery dips add up, gyro noises add in quadrature, the latest slope or stuck value wins; a status
        bit is reported while any fault of its kind is on."""
        action, kind, index, value = event
        plant = self.plant
        if action == "glitch":
            plant.encoder_glitch(value, value)
            return
        active = self._active.setdefault(kind, {})
        if action == "on":
            active[index] = value
        else:
            active.pop(index, None)
        values = list(active.values())
        if kind == "push":
            plant.set_external(force_n=sum(v[0] for v in values), pitch_torque_nm=sum(v[1] for v in values))
        elif kind == "slope":
            plant.set_slope(values[-1] if values else 0.0)
        elif kind == "gyro_stuck":
            plant.set_gyro_stuck(values[-1] if values else None)
        elif kind == "gyro_noise":
            plant.set_gyro_extra_noise(values[0] if len(values) == 1 else math.sqrt(sum(v * v for v in values)))
        elif kind == "battery_dip":
            plant.set_battery_dip(sum(values) if values else 0.0)
        elif kind in STATUS_BITS:
            on = self._active
            plant.sensors.set_forced_status(sum(bit for k, bit in STATUS_BITS.items() if on.get(k)))
            self._motors_disabled = bool(on.get("motors_disabled"))

    def read_sensors(self) -> SensorSample:
        """The NXT sensor readings at the start of the current tick (applies due events first)."""
        timeline = self._timeline
        if timeline.next_tick <= self.tick:  # most ticks have no event: skip the generator
            for event in timeline.due(self.tick):
                self._apply_event(event)
        return self._read_sensors()

    def truth(self) -> PlantTruth:
        """The plant's true state at the start of the current tick."""
        return self.plant.truth()

    def apply(self, actuator: ActuatorCommand) -> None:
        """Drive the motors with the firmware's command for one tick (0 V while a motors_disabled fault is on); the operator reacts to the mode."""
        plant = self.plant
        if self._operator.held and actuator.mode == Mode.BALANCING:
            plant.release(self._release_tilt_rad)
        elif self._body.fallen:
            if self._fallen_since is None:
                self._fallen_since = self.tick
            elif self._stand_up_ticks is not None and self.tick - self._fallen_since >= self._stand_up_ticks:
                plant.stand_up()
                self._fallen_since = None
        if self._motors_disabled:
            plant.step(0, 0)
        else:
            plant.step(actuator.pwm_l, actuator.pwm_r)
        self.tick += 1

    @property
    def in_hands(self) -> bool:
        """The operator holds the robot or is standing it up: its motion is not the controller's doing."""
        operator = self._operator
        return operator.held or operator.standing_up

    @property
    def time_us(self) -> int:
        """Simulated time since the start of the run."""
        return self.tick * TICK_US
