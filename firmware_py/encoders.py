"""The motor encoders: raw signed 32-bit counters differenced modulo 2^32 into int32 motor angles (degrees)."""

from __future__ import annotations

from firmware_py.ranges import Slot


class Encoders:
    """Last raw counters and the unwrapped motor angles since balancing started."""

    __slots__ = ("enc_l", "enc_r", "motor_l_deg", "motor_r_deg", "_l_slot", "_r_slot")

    def __init__(self, motor_l_slot: Slot, motor_r_slot: Slot) -> None:
        self._l_slot = motor_l_slot
        self._r_slot = motor_r_slot
        self.latch(0, 0)
        self.zero()

    def latch(self, enc_l: int, enc_r: int) -> None:
        """Remember the counters without moving the motor angles (not balancing)."""
        self.enc_l = enc_l
        self.enc_r = enc_r

    def zero(self) -> None:
        """Motor angles back to 0: balancing starts."""
        self.motor_l_deg = self.motor_r_deg = 0

    def unwrap(self, enc_l: int, enc_r: int) -> tuple[int, int]:
        """Add this tick's counter steps (a wrap from 2^31 - 1 to -2^31 is +1 deg); returns (motor_l_deg, motor_r_deg)."""
        ml = self.motor_l_deg + ((enc_l - self.enc_l + (1 << 31)) & ((1 << 32) - 1)) - (1 << 31)
        slot = self._l_slot
        if not slot.mn <= ml <= slot.mx:
            ml = slot.track(ml)
        mr = self.motor_r_deg + ((enc_r - self.enc_r + (1 << 31)) & ((1 << 32) - 1)) - (1 << 31)
        slot = self._r_slot
        if not slot.mn <= mr <= slot.mx:
            mr = slot.track(mr)
        self.enc_l = enc_l
        self.enc_r = enc_r
        self.motor_l_deg = ml
        self.motor_r_deg = mr
        return ml, mr
