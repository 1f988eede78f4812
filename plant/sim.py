"""The simulated robot that SIL and the HIL device emulator drive once per 4 ms tick: the plant's pieces composed.

`Plant.read_sensors()` gives what the NXT would read now (gyro ADC, motor
encoders, battery mV); `Plant.step(pwm_l, pwm_r)` applies the PWM duties for
exactly 4 ms. The pieces, each with one job: `plant.body.Body` (physics),
`plant.battery.Battery`, `plant.sensors.NxtSensors` (reading the body) and
`plant.operator.Operator` (the hands); this class owns the clock and calls
them in order. Faults and disturbances go through its named set_* methods.
"""

from __future__ import annotations

from core.errors import NxtwayError
from core.records import SensorSample
from core.timebase import TICK_US
from plant.battery import Battery, BatteryConfig
from plant.body import Body
from plant.operator import Operator
from plant.params import RobotParams
from plant.sensors import GyroConfig, NxtSensors
from plant.truth import PlantTruth

__all__ = ["BatteryConfig", "GyroConfig", "Plant", "PlantDiverged"]

MAX_RATE_RAD_S = 1e5  # a pitch, wheel or yaw rate beyond this (16,000 rev/s) is numerical blow-up, not motion
_MAX_SQUARES = MAX_RATE_RAD_S**2


class PlantDiverged(NxtwayError):
    """The plant's state became non-finite or absurd: the model cannot be integrated with these parameters.

    time_us: the end of the step that diverged (its tick is time_us // TICK_US - 1).
    """

    exit_code = 3

    def __init__(self, message: str, time_us: int = 0):
        super().__init__(message)
        self.time_us = time_us


class Plant:
    """The NXTway-GS on a floor, with its motors, battery, sensors and an operator; advanced 4 ms per step()."""

    def __init__(
        self,
        params: RobotParams | None = None,
        gyro: GyroConfig | None = None,
        battery: BatteryConfig | None = None,
        seed: int = 0,
        fall_angle_rad: float = 0.9,
    ) -> None:
        self.params = params or RobotParams()
        battery = battery or BatteryConfig()
        self.body = Body(self.params, fall_angle_rad)
        self.sensors = NxtSensors(self.body, gyro, battery, seed)
        self.battery = Battery(battery)
        self.operator = Operator(self.body)
        self.time_us = 0
        # bound methods of the per-tick path, looked up once
        self._battery_v = self.battery.terminal_v
        self._battery_draw = self.battery.draw
        self._read = self.sensors.read
        self._body_step = self.body.step
        self._stand_tick = self.operator.tick

    # --- state queries -------------------------------------------------------------------------

    @property
    def fall_angle_rad(self) -> float:
        """|psi| beyond which the free robot falls [rad]."""
        return self.body.fall_angle_rad

    @property
    def fallen(self) -> bool:
        """The robot lies on the floor (until stand_up())."""
        return self.body.fallen

    @property
    def held(self) -> bool:
        """An operator holds the robot upright and still."""
        return self.operator.held

    @property
    def standing_up(self) -> bool:
        """An operator is rotating the fallen robot upright (stand_up(), until it is held)."""
        return self.operator.standing_up

    def battery_v(self) -> float:
        """The true battery terminal voltage now [V]."""
        return self._battery_v()

    def gyro_offset_counts(self) -> float:
        """The true gyro offset now, including drift [counts]."""
        return self.sensors.gyro_offset_counts(self.time_us)

    def truth(self) -> PlantTruth:
        """The true physical state now."""
        b = self.body
        return PlantTruth(
            self.time_us, b.psi_rad, b.psi_dot_rad_s, b.theta_rad, b.theta_dot_rad_s, b.phi_rad, b.phi_dot_rad_s,
            b.x_m, b.y_m, b.v_l_v, b.v_r_v, b.i_l_a, b.i_r_a, self._battery_v(),
            self.sensors.gyro_offset_counts(self.time_us), b.fallen, self.operator.held,
        )

    # --- operator ------------------------------------------------------------------------------

    def hold(self) -> None:
        """An operator holds the robot upright and still (psi = 0, no motion); sensors keep reading."""
        self.operator.hold()

    def release(self, psi_rad: float = 0.0) -> None:
        """Let go of the robot, upright or with an initial tilt, at rest."""
        self.operator.release(psi_rad)

    def stand_up(self) -> None:
        """Pick the robot up: rotate it upright over STAND_UP_S (the gyro sees it), then hold it."""
        self.operator.stand_up()

    def set_state(self, **state: float) -> None:
        """Put the robot free in a given state (Body.set_state()'s keywords; values not given are kept)."""
        self.operator.let_go()
        self.body.set_state(**state)

    # --- disturbances and faults ---------------------------------------------------------------

    def set_external(self, pitch_torque_nm: float = 0.0, force_n: float = 0.0) -> None:
        """Apply a pitch torque on the body and a force along the path at its centre of mass until changed."""
        self.body.set_external(pitch_torque_nm, force_n)

    def set_slope(self, slope_rad: float) -> None:
        """Tilt the floor: it rises by slope_rad along +x from now on (0: flat)."""
        self.body.set_slope(slope_rad)

    def set_gyro_stuck(self, counts: int | None) -> None:
        """The gyro ADC reads `counts` until set back to None."""
        self.sensors.set_gyro_stuck(counts)

    def set_gyro_extra_noise(self, counts: float) -> None:
        """Extra gyro noise std [counts] until set back to 0."""
        self.sensors.set_gyro_extra_noise(counts)

    def set_battery_dip(self, dip_mv: float) -> None:
        """The battery's terminal voltage is dip_mv lower until set back to 0."""
        self.battery.set_dip(dip_mv)

    def encoder_glitch(self, dl_counts: int, dr_counts: int) -> None:
        """A one-off jump added to the left and right encoder counters."""
        self.sensors.encoder_glitch(dl_counts, dr_counts)

    # --- the tick ------------------------------------------------------------------------------

    def read_sensors(self) -> SensorSample:
        """The raw NXT sensor sample now; draws this tick's noise, so call it once per tick."""
        return self._read(self.time_us, self._battery_v())

    def step(self, pwm_l: int, pwm_r: int) -> None:
        """Apply the PWM duties (saturated to -100..100) for exactly one 4 ms tick."""
        battery_v = self._battery_v()
        operator = self.operator
        if operator.standing_up:
            self._stand_tick()
        try:
            power_w = self._body_step(pwm_l, pwm_r, battery_v, operator.held or operator.standing_up)
        except (ValueError, OverflowError, ZeroDivisionError) as exc:  # math.sin(inf), a float overflow inside a sub-step
            self.time_us += TICK_US
            raise self._diverged(f"{type(exc).__name__} ({exc}) inside the step") from None
        self.time_us += TICK_US
        b = self.body
        psi_dot, theta_dot, phi_dot = b.psi_dot_rad_s, b.theta_dot_rad_s, b.phi_dot_rad_s
        # one comparison a tick; NaN fails it too, and a product that overflows is inf (x**2 would raise)
        if not (psi_dot * psi_dot + theta_dot * theta_dot + phi_dot * phi_dot + power_w * power_w < _MAX_SQUARES):
            rates = {"psi_dot_rad_s": psi_dot, "theta_dot_rad_s": theta_dot, "phi_dot_rad_s": phi_dot, "motor_power_w": power_w}
            bad = ", ".join(f"{k} = {v:.3g}" for k, v in rates.items() if not abs(v) < MAX_RATE_RAD_S)
            raise self._diverged(f"{bad} (limit {MAX_RATE_RAD_S:g})")
        self._battery_draw(power_w, battery_v)

    def _diverged(self, what: str) -> PlantDiverged:
        """The error saying what blew up, when, and the likely cause."""
        return PlantDiverged(
            f"the plant diverged at t = {self.time_us / 1e6:.3f} s: {what}; "
            "the robot parameters make the model too stiff or unstable to integrate at 4 ms (see docs/robot-parameters.md)",
            time_us=self.time_us,
        )
