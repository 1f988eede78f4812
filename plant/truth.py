"""The plant's true physical state after a step, in SI units, for logs and test oracles."""

from __future__ import annotations

from core.records import Record, record, spec


@record
class PlantTruth(Record):
    """What really happened in the simulated world (the firmware never sees this)."""

    time_us: int = spec("us", "simulated time since the plant was created", lo=0)
    psi_rad: float = spec("rad", "body pitch angle from the vertical, positive forward")
    psi_dot_rad_s: float = spec("rad/s", "body pitch rate")
    theta_rad: float = spec("rad", "average wheel angle (inertial)")
    theta_dot_rad_s: float = spec("rad/s", "average wheel speed")
    phi_rad: float = spec("rad", "body yaw angle")
    phi_dot_rad_s: float = spec("rad/s", "body yaw rate")
    x_m: float = spec("m", "floor position of the axle centre, x")
    y_m: float = spec("m", "floor position of the axle centre, y")
    v_l_v: float = spec("V", "left motor voltage applied during the last step")
    v_r_v: float = spec("V", "right motor voltage applied during the last step")
    i_l_a: float = spec("A", "left motor current at the end of the last step")
    i_r_a: float = spec("A", "right motor current at the end of the last step")
    battery_v: float = spec("V", "true battery terminal voltage")
    gyro_offset_counts: float = spec("count", "true gyro offset including drift")
    fallen: bool = spec("", "the robot lies on the floor")
    held: bool = spec("", "an operator holds the robot upright and still")
