"""N instances of the C firmware (firmware_c/src, one nxf_firmware each) advanced together by one C call a tick: VectorFirmware's interface.

The C twin is firmware_py bit for bit on every tick (tests/test_firmware_c.py),
so its outputs, events, range accounting (per-variable seen range and
saturations, each member's total) and reports are VectorFirmware's; the tick
runs nxf_balance, nxf_supervise when due and nxf_finish with SIL's 0 us task
times (sim/batch/csrc/vk_nxf.c). Members leave with `finish`, which
hands back their reports and compacts the array in place.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from core.errors import NxtwayError
from core.records import ControllerState, DriveCommand, SensorSample
from core.timebase import TICKS_PER_S
from firmware_c.firmware import EVENT_REASONS, tracked_slots
from firmware_py import reports
from firmware_py.config import FirmwareConfig
from firmware_py.gains import FixedGains
from sim.batch.batch import CommandBatch, SensorBatch, VectorTick

_INPUTS = (("SensorSample", SensorSample, ("gyro_adc", "enc_l_deg", "enc_r_deg", "battery_mv", "status")),
           ("DriveCommand", DriveCommand, ("forward", "turn", "stop")))
_INPUT_NAMES = [(record, name) for record, _, names in _INPUTS for name in names]
_STATE_FIELDS = [f.name for f in ControllerState.FIELDS]  # nxf_finish's out rows 4.. (NXF_OUT_STATE)
_I32 = (-(1 << 31), (1 << 31) - 1)


def _bounds(ffi):
    """The inputs' declared ranges (int32 where a record field declares none: the C twin's inputs are int32)."""
    b = ffi.new("vk_fw_bounds *")
    k = 0
    for _, record, names in _INPUTS:
        specs = {s.name: s for s in record.FIELDS}
        for name in names:
            s = specs[name]
            b.lo[k] = _I32[0] if s.lo is None else max(s.lo, _I32[0])
            b.hi[k] = _I32[1] if s.hi is None else min(s.hi, _I32[1])
            k += 1
    return b


def input_error(code: int, values, bounds) -> NxtwayError:
    """The error for vk_fw_tick's code 8 * i + k: input k of the member at position i outside its range (values: the 8 input rows)."""
    i, k = divmod(code, 8)
    record, name = _INPUT_NAMES[k]
    return NxtwayError(f"vector firmware: {record}.{name} = {int(values[k][i])} at position {i} is outside {bounds.lo[k]}..{bounds.hi[k]}")


class CVectorFirmware:
    """The state of N C firmwares (an nxf_firmware array) and their common tick; `members` maps positions to the caller's member ids."""

    def __init__(self, configs: Sequence[FirmwareConfig], kernel, members: Sequence[int] | None = None) -> None:
        n = len(configs)
        self.kernel = kernel
        ffi, lib = self._ffi, self._lib = kernel.ffi, kernel.lib
        if lib.NXF_N_SLOTS != len(tracked_slots()) or lib.NXF_N_OUT != 4 + len(_STATE_FIELDS) or ffi.sizeof("nxf_slot") != 5 * 8:
            raise NxtwayError(f"the C firmware tracks {lib.NXF_N_SLOTS} variables and writes {lib.NXF_N_OUT} outputs, "
                              f"firmware_py {len(tracked_slots())} and {4 + len(_STATE_FIELDS)}")
        self.members = np.arange(n, dtype=np.int64) if members is None else np.asarray(members, dtype=np.int64)
        self._fw = ffi.new("nxf_firmware[]", max(n, 1))
        self._n = n
        made: dict[int, tuple] = {}
        self.calib_window_ticks = np.zeros(n, dtype=np.int64)
        for i, config in enumerate(configs):
            entry = made.get(id(config))
            if entry is None:
                g = FixedGains.from_config(config)
                gains = ffi.new("nxf_gains *")
                for name in g.__slots__:
                    setattr(gains, name, getattr(g, name))
                entry = made[id(config)] = (config, gains, g.calib_window_ticks)
            lib.nxf_init(ffi.addressof(self._fw, i), entry[1])
            self.calib_window_ticks[i] = entry[2]
        self._bounds = _bounds(ffi)
        self._in_ptrs = ffi.new("int64_t *[8]")
        self.tick_count = 0
        self.mode = np.zeros(n, dtype=np.int64)
        self._saturations = np.zeros(n, dtype=np.int64)

    def __len__(self) -> int:
        return self._n

    def tick(self, s: SensorBatch, c: CommandBatch) -> VectorTick:
        """One 4 ms base tick of every member (one C call)."""
        n, ffi = self._n, self._ffi
        tick = self.tick_count
        inputs = [s.gyro_adc, s.enc_l_deg, s.enc_r_deg, s.battery_mv, s.status, c.forward, c.turn, c.stop]
        keep = []
        for k, a in enumerate(inputs):
            a = np.ascontiguousarray(a, dtype=np.int64)
            if a.shape != (n,):
                record, name = _INPUT_NAMES[k]
                raise NxtwayError(f"vector firmware: {record}.{name}: {a.shape} values for {n} members")
            keep.append(a)
            self._in_ptrs[k] = ffi.from_buffer("int64_t[]", a)
        out = np.empty((self._lib.NXF_N_OUT, n), dtype=np.int64)
        n_events = np.empty(n, dtype=np.int32)
        bad = self._lib.vk_fw_tick(n, self._fw, self._in_ptrs, self._bounds, ffi.from_buffer("int64_t[]", out),
                                   ffi.from_buffer("int32_t[]", n_events), True)
        if bad >= 0:
            raise input_error(int(bad), keep, self._bounds)
        self.absorb(out, 1)
        return self.tick_of(tick, out, n_events)

    def absorb(self, out: np.ndarray, ticks: int) -> None:
        """`ticks` ticks were run in C (this one or vk_run_ticks), `out` the outputs (NXF_N_OUT rows of n) of the last."""
        self.tick_count += ticks
        self.mode = out[2]
        self._saturations = out[4 + _STATE_FIELDS.index("saturations")]

    def tick_of(self, tick: int, out: np.ndarray, n_events: np.ndarray | None) -> VectorTick:
        """The VectorTick of tick `tick` from its outputs (NXF_N_OUT rows of n) and its events count per member (None: none)."""
        state = {name: out[4 + k] for k, name in enumerate(_STATE_FIELDS)}
        events = []
        if n_events is not None and n_events.any():
            ids = self.members
            for i in np.flatnonzero(n_events).tolist():
                member = int(ids[i])
                for e in self._fw[i].events[0:int(n_events[i])]:
                    events.append((member, e.tick, e.from_mode, e.to_mode, EVENT_REASONS[e.code](e.a, e.b)))
        return VectorTick(tick, out[0], out[1], out[2], state, events)

    def c_firmwares(self):
        """The nxf_firmware array (for vk_run_ticks)."""
        return self._fw

    def c_bounds(self):
        """The inputs' declared ranges as a vk_fw_bounds."""
        return self._bounds

    # ------------------------------------------------------------------ reports and leaving the batch

    def _slot_values(self, idx) -> np.ndarray:
        """The range slots (lo, hi, mn, mx, sat per variable) of the members at positions idx, read from the structs in one
        block: an int64 array (members, variables, 5)."""
        ffi = self._ffi
        size, off = ffi.sizeof("nxf_firmware"), ffi.offsetof("nxf_firmware", "slots")
        raw = np.frombuffer(ffi.buffer(self._fw, self._n * size), dtype=np.uint8).reshape(self._n, size)
        width = len(tracked_slots()) * 5 * 8
        return np.ascontiguousarray(raw[idx, off:off + width]).view(np.int64).reshape(-1, len(tracked_slots()), 5)

    def range_report(self, i: int, slots: list | None = None) -> dict[str, dict]:
        """Position i's Firmware.range_report() (slots: its _slot_values row, if read already)."""
        out = {}
        if slots is None:
            slots = self._slot_values([i])[0].tolist()
        for (_, _, mn, mx, sat), (name, unit, q) in zip(slots, tracked_slots()):
            seen = mn <= mx
            out[name] = {"min": mn if seen else None, "max": mx if seen else None, "saturations": sat, "q": q, "unit": unit}
        return out

    def calibration_report(self, i: int) -> dict:
        """Position i's Firmware.calibration_report()."""
        fw = self._fw[i]
        drift_q50 = fw.drift_q50
        report = reports.calibration_report(fw.cal_offset_q20, fw.offset_q20, fw.cal_restarts, fw.cal_windows, bool(fw.cal_converged),
                                            int(self.calib_window_ticks[i]))
        report["tracked_drift_q50"] = drift_q50
        report["tracked_drift_ucounts_per_s"] = (drift_q50 * TICKS_PER_S * 1_000_000 + (1 << 49)) >> 50
        return report

    def link_report(self, i: int) -> dict:
        """Position i's Firmware.link_report()."""
        fw = self._fw[i]
        return {"stale_ticks": fw.stale_ticks, "stale_episodes": fw.stale_episodes}

    def finish(self, done: np.ndarray, reports: bool = True) -> dict[int, dict]:
        """The members where `done` is True leave the batch, the rest compacted: {member id: {"saturations", "calibration",
        "mode"} and, with `reports`, "range" and "link"} (a sweep's row needs only the saturations of the range report)."""
        done = np.asarray(done, dtype=bool)
        out = {}
        idx = np.flatnonzero(done)
        slots = self._slot_values(idx)
        names = [name for name, _, _ in tracked_slots()]
        sat = slots[:, :, 4]
        any_sat = sat.any(axis=1).tolist()  # mostly none
        for k, i in enumerate(idx.tolist()):
            saturations = {names[j]: int(sat[k, j]) for j in np.flatnonzero(sat[k]).tolist()} if any_sat[k] else {}
            member = {"saturations": saturations, "calibration": self.calibration_report(i), "mode": int(self._fw[i].mode)}
            if reports:
                member.update(range=self.range_report(i, slots[k].tolist()), link=self.link_report(i))
            out[int(self.members[i])] = member
        if out:
            keep = np.ascontiguousarray(~done)
            self._n = int(self._lib.vk_fw_keep(self._n, self._fw, self._ffi.from_buffer("bool[]", keep)))
            self.members = self.members[keep]
            self.calib_window_ticks = self.calib_window_ticks[keep]
            self.mode = np.asarray(self.mode)[keep]
        return out
