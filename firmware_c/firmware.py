"""The C firmware behind the interface of `firmware_py.firmware.Firmware`: `tick(hal) -> TickRecord` and the reports.

The HAL stays here, in Python: a tick reads the sample and the command, hands them to the C balance task, times
it with `hal.now_us()`, runs the C supervisor task when it is due (timed too), finishes the tick in C (overruns,
PWM, tick count) and writes the actuators, in firmware_py's order (the same now_us calls). The C code reports
events as codes with integer arguments; their reason texts are made here, the same strings firmware_py makes.
"""

from __future__ import annotations

from array import array

from core.records import ActuatorCommand, ControllerState, Mode, ModeEvent, TaskTiming, TickRecord
from core.timebase import TICKS_PER_S
from firmware_c.build import load
from firmware_py import reports
from firmware_py.config import FirmwareConfig
from firmware_py.device_status import (
    BATTERY_LOW_STANDSTILL_TICKS,
    BATTERY_LOW_STOP_TICKS,
    SENSOR_FAULT_MAX_TICKS,
    SENSOR_FAULT_SETTLE_TICKS,
    fault_name,
)
from firmware_py.firmware import STOP_REQUESTED_REASON, Firmware, q20_text
from firmware_py.gains import FixedGains

IMPLEMENTATION = "c"

_ONSET = {1: "gyro reading not used", 2: "encoder counts not used", 8: "PWM 0, integrator and drive reference frozen"}

# event code (nxf_firmware.h) -> its ModeEvent reason text from the event's (a, b); the vector engine's C firmware uses it too
EVENT_REASONS = {
    1: lambda a, b: STOP_REQUESTED_REASON,
    2: lambda a, b: f"calibrated: gyro offset {q20_text(a)} counts over {b} ticks",
    3: lambda a, b: "fallen: pitch estimate beyond fall_psi_deg",
    4: lambda a, b: "fallen: balancing PWM demand saturated for fall_saturation_s",
    5: lambda a, b: "stood up: rotated from rest, then still",
    6: lambda a, b: "link stale: no fresh sample, motors off, nothing integrated",
    7: lambda a, b: f"link fresh again after {a} stale ticks",
    8: lambda a, b: f"fallen: link stale for {a} ticks (> stale_max_s): pitch estimate not trusted",
    9: lambda a, b: "fallen: pitch estimate beyond fall_psi_deg after a stale link",
    10: lambda a, b: f"link fresh again after {a} stale ticks: balancing resumed",
    11: lambda a, b: f"{fault_name(a)} reported by the device: {_ONSET[a]}",
    12: lambda a, b: f"{fault_name(a)} clear again after {b} ticks",
    13: lambda a, b: (f"{fault_name(a)} reported for {b} ticks (> SENSOR_FAULT_MAX_TICKS = {SENSOR_FAULT_MAX_TICKS}): "
                      "motors off until stood up again"),
    14: lambda a, b: f"stand-up watch on: {SENSOR_FAULT_SETTLE_TICKS} ticks to lie still since the fault stop or the last GYRO_FAULT",
    15: lambda a, b: f"battery below battery_cutoff_mv for {a} supervisor runs",
    16: lambda a, b: (f"BATTERY_LOW reported by the device (reading {a} mV): standstill in "
                      f"{BATTERY_LOW_STANDSTILL_TICKS} ticks, stop in {BATTERY_LOW_STOP_TICKS} ticks if it persists"),
    17: lambda a, b: f"BATTERY_LOW clear for {a} ticks: episode over",
    18: lambda a, b: f"BATTERY_LOW reported for {a} ticks (BATTERY_LOW_STOP_TICKS): stopped before the battery reaches battery_floor_mv",
    19: lambda a, b: f"BATTERY_LOW reported for {a} ticks: drive command ignored from now on (standstill before the stop)",
}

_slot_meta: list[tuple[str, str, int]] | None = None


def tracked_slots() -> list[tuple[str, str, int]]:
    """(name, unit, q) of each range-tracked variable, in declaration order: firmware_py's, so the reports cannot drift apart."""
    global _slot_meta
    if _slot_meta is None:
        _slot_meta = [(s.name, s.unit, s.q) for s in Firmware().tracker.slots]
    return _slot_meta


class CFirmware:
    """The NXTway-GS firmware compiled from firmware_c/src, one 4 ms tick per call; the interface of firmware_py's Firmware."""

    implementation = IMPLEMENTATION

    def __init__(self, config: FirmwareConfig | None = None) -> None:
        self.config = config or FirmwareConfig()
        self.gains = g = FixedGains.from_config(self.config)
        module = load()
        self._ffi, lib = ffi, lib = module.ffi, module.lib
        gains = ffi.new("nxf_gains *")
        for name in g.__slots__:
            setattr(gains, name, getattr(g, name))
        self._fw = fw = ffi.new("nxf_firmware *")
        lib.nxf_init(fw, gains)
        if lib.NXF_N_SLOTS != len(tracked_slots()):
            raise RuntimeError(f"the C firmware tracks {lib.NXF_N_SLOTS} variables, firmware_py {len(tracked_slots())}")
        # nxf_finish writes the outputs into a Python array (tolist() is half the cost of ffi.unpack of a C array)
        self._out_array = array("q", bytes(8 * lib.NXF_N_OUT))
        self._out = ffi.from_buffer("int64_t[]", self._out_array)
        self._outputs = self._out_array.tolist
        self._balance = lib.nxf_balance_args
        self._supervise = lib.nxf_supervise
        self._finish = lib.nxf_finish
        self._tick = 0
        self._period = g.supervisor_period_ticks

    # ------------------------------------------------------------------ public

    @property
    def mode(self) -> Mode:
        """The current operating mode."""
        return Mode(self._fw.mode)

    @property
    def offset_q20(self) -> int:
        """The gyro offset estimate now (Q20 counts)."""
        return self._fw.offset_q20

    @property
    def drift_q50(self) -> int:
        """The learned gyro offset drift rate now (Q50 counts per tick)."""
        return self._fw.drift_q50

    def range_report(self) -> dict[str, dict]:
        """{variable: {"min", "max", "saturations", "q", "unit"}} of every fixed-point variable since start."""
        out = {}
        for s, (name, unit, q) in zip(self._fw.slots, tracked_slots()):
            seen = s.mn <= s.mx
            out[name] = {"min": s.mn if seen else None, "max": s.mx if seen else None, "saturations": s.sat, "q": q, "unit": unit}
        return out

    def calibration_report(self) -> dict:
        """The gyro calibration: offset found, window restarts, converged, and the drift-tracked offset and drift rate now."""
        fw = self._fw
        drift_q50 = fw.drift_q50
        report = reports.calibration_report(fw.cal_offset_q20, fw.offset_q20, fw.cal_restarts, fw.cal_windows, bool(fw.cal_converged),
                                            self.gains.calib_window_ticks)
        report["tracked_drift_q50"] = drift_q50
        report["tracked_drift_ucounts_per_s"] = (drift_q50 * TICKS_PER_S * 1_000_000 + (1 << 49)) >> 50
        return report

    def link_report(self) -> dict:
        """Link-stale ticks and episodes seen (HIL)."""
        return {"stale_ticks": self._fw.stale_ticks, "stale_episodes": self._fw.stale_episodes}

    # ------------------------------------------------------------------ tick

    def tick(self, hal) -> TickRecord:
        """One 4 ms base tick: read, the C balance task, the C supervisor task at its multiple, write; returns the TickRecord."""
        now = hal.now_us
        t_start = now()
        s = hal.read_sensors()
        c = hal.read_command()
        fw = self._fw
        tb0 = now()
        self._balance(fw, s.gyro_adc, s.enc_l_deg, s.enc_r_deg, s.battery_mv, s.status, c.forward, c.turn, c.stop)
        tb1 = now()
        balance_us = tb1 - tb0
        tick = self._tick  # the C firmware's tick count, kept here too (no struct read per tick)
        if tick % self._period:
            supervisor_us = 0
        else:
            self._supervise(fw)
            supervisor_us = now() - tb1
        n_events = self._finish(fw, balance_us, supervisor_us, self._out)
        self._tick = tick + 1
        v = self._outputs()
        actuator = ActuatorCommand(v[0], v[1], v[2])
        hal.write_actuators(actuator)
        return TickRecord(TaskTiming(tick, t_start, balance_us, supervisor_us, v[3]), s, c, actuator, ControllerState(*v[4:]),
                          self._events(n_events) if n_events else ())

    def _events(self, n: int) -> tuple[ModeEvent, ...]:
        return tuple(ModeEvent(e.tick, e.from_mode, e.to_mode, EVENT_REASONS[e.code](e.a, e.b)) for e in self._fw.events[0:n])
