"""The fixed-point rules of issue 3: no float in the run-time path, saturation never wraps and is counted, determinism."""

from __future__ import annotations

import ast
import pathlib

from hypothesis import given, settings
from hypothesis import strategies as st
from test_fw_support import ReplayHal, closed_loop, schedule

import firmware_py
from core.records import ControllerState, DriveCommand, SensorSample, StatusFlag
from firmware_py.balancer import Balancer
from firmware_py.config import FirmwareConfig
from firmware_py.firmware import Firmware
from firmware_py.ranges import I32_MAX, I32_MIN
from firmware_py.reference_float import FloatBalancer

PER_TICK_MODULES = ("core.py", "balancer.py", "firmware.py", "ranges.py", "drift.py", "encoders.py", "battery.py", "calibration.py",
                    "device_status.py")
PKG = pathlib.Path(firmware_py.__file__).parent


def _violations(path: pathlib.Path) -> list[str]:
    tree = ast.parse(path.read_text(), str(path))
    found = []
    for node in ast.walk(tree):
        where = f"{path.name}:{getattr(node, 'lineno', '?')}"
        if isinstance(node, ast.Constant) and isinstance(node.value, (float, complex)):
            found.append(f"{where}: float literal {node.value!r}")
        elif isinstance(node, (ast.BinOp, ast.AugAssign)) and isinstance(node.op, ast.Div):
            found.append(f"{where}: true division")
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in ("float", "round", "complex"):
            found.append(f"{where}: call to {node.func.id}()")
        elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in ("math", "cmath", "numpy", "np"):
            found.append(f"{where}: {node.value.id}.{node.attr}")
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names = [a.name for a in node.names] + ([node.module] if isinstance(node, ast.ImportFrom) and node.module else [])
            for n in names:
                if n.split(".")[0] in ("math", "cmath", "numpy", "decimal", "fractions", "statistics"):
                    found.append(f"{where}: imports {n}")
                if n.split(".")[0] in ("plant", "hil", "logs", "nxtway") or n == "firmware_py.reference_float":
                    found.append(f"{where}: run-time path imports {n}")
    return found


def test_per_tick_modules_have_no_float_operations():
    """No float literal, true division, float()/round() or math call in the modules that run every tick."""
    problems = [v for name in PER_TICK_MODULES for v in _violations(PKG / name)]
    assert problems == []


def test_the_source_checker_catches_floats(tmp_path):
    """The checker itself: a module with each forbidden construct is flagged for each of them."""
    bad = tmp_path / "bad.py"
    bad.write_text("import math\nx = 0.5\ny = 3 / 2\nz = float(3)\nw = math.sqrt(2)\nfrom plant import sim\n")
    kinds = " ".join(_violations(bad))
    for needle in ("imports math", "float literal", "true division", "float()", "math.sqrt", "imports plant"):
        assert needle in kinds


def _all_ints(value, where: str, bad: list[str]) -> None:
    if isinstance(value, float):
        bad.append(where)
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _all_ints(v, f"{where}[{i}]", bad)


def test_state_is_integers_after_a_run():
    """After balancing, driving and a fall, every state field, core slot and firmware attribute is an int (no float crept in)."""
    run, fw, _ = closed_loop(
        3000, seed=31, commands=schedule((1.5, 70, 30)),
        events=lambda tick, plant: plant.set_external(force_n=30.0) if tick == 2000 else None,
    )
    rec_state = None
    hal = ReplayHal(run.samples, run.commands)
    fresh = Firmware()
    for _ in run.samples:
        rec_state = fresh.tick(hal).state
        for f in ControllerState.FIELDS:
            v = getattr(rec_state, f.name)
            assert type(v) is int, f"{f.name} is {type(v).__name__}"
    bad: list[str] = []
    steps = ((fw.drift, "drift"), (fw.encoders, "encoders"), (fw.battery, "battery"), (fw.calibration, "calibration"))
    slots = tuple((s, f"slot {s.name}") for s in fw.tracker.slots)
    for obj, name in ((fw, "firmware"), (fw.core, "core"), (fw.tracker, "tracker"), (fw.gains, "gains")) + steps + slots:
        slots = getattr(type(obj), "__slots__", ())
        attrs = dict(vars(obj)) if hasattr(obj, "__dict__") else {}
        attrs.update({s: getattr(obj, s) for s in slots if hasattr(obj, s)})
        for k, v in attrs.items():
            _all_ints(v, f"{name}.{k}", bad)
    assert bad == []
    assert 2 in run.modes  # the run did include the fall


def test_saturation_is_counted_never_wrapped():
    """An absurd gyro drives the rate and then the pitch integral to int32 full scale: clamped, counted, reported."""
    b = Balancer()
    for _ in range(2000):
        b.control(0, 0, 1 << 40, 0, 0, 0, 8000)
    rep = b.range_report()
    assert rep["gyro_rate_q20"]["saturations"] == 2000
    assert rep["gyro_rate_q20"]["max"] == I32_MAX
    assert rep["psi_q24"]["saturations"] > 0 and rep["psi_q24"]["max"] == I32_MAX
    assert b.core.psi_q24 == I32_MAX  # not wrapped to a negative pitch
    assert rep["theta_q16"]["saturations"] == 0
    assert set(rep["psi_q24"]) == {"min", "max", "saturations", "q", "unit"}
    assert rep["psi_q24"]["q"] == 24 and rep["psi_q24"]["unit"] == "rad"


def test_saturation_of_the_wheel_angle_and_the_total_in_the_state():
    """Encoder counts at the int32 extremes saturate theta; the firmware's state counts all saturations."""
    b = Balancer()
    b.control(0, 0, 600, 600, I32_MAX, I32_MAX, 8000)
    b.control(0, 0, 600, 600, I32_MAX, I32_MAX, 8000)
    rep = b.range_report()
    assert rep["theta_q16"]["saturations"] == 2 and rep["theta_q16"]["max"] == I32_MAX
    b2 = Balancer()
    b2.control(0, 0, 600, 600, I32_MIN, I32_MIN, 8000)
    assert b2.range_report()["theta_q16"]["min"] == I32_MIN
    assert b.tracker.total == sum(r["saturations"] for r in rep.values())


def test_learned_drift_rate_saturates_at_its_declared_limit():
    """A gyro reading 15 counts above its calibrated offset (a robot turning steadily over) with the fastest ramp
    (drift_ramp_tau_s = 1 s): the learned drift rate hits +2^42 (0.98 counts/s), clamped and counted, before the fall."""
    cfg = FirmwareConfig(drift_ramp_tau_s=1.0)
    fw = Firmware(cfg)
    n_cal = cfg.calib_window_ticks
    samples = [SensorSample(4000 * i, 600 if i < n_cal else 615, 0, 0, 8000, 0) for i in range(n_cal + 750)]
    hal = ReplayHal(samples, [DriveCommand(0, 0)] * len(samples))
    modes = [fw.tick(hal).actuator.mode for _ in samples]
    rep = fw.range_report()["gyro_drift_q50"]
    assert rep["saturations"] > 0 and rep["max"] == 1 << 42 and (rep["q"], rep["unit"]) == (50, "count/tick")
    assert fw.drift_q50 <= 1 << 42
    assert 2 in modes  # the pitch estimate did run away, and the fall cut the motors
    assert fw.tracker.total == sum(r["saturations"] for r in fw.range_report().values())


def test_range_report_tracks_min_and_max_seen():
    """The range report's min/max are the extremes actually taken by a variable during a run."""
    run, fw, _ = closed_loop(2500, seed=32, commands=schedule((1.5, 50, 0)))
    hal = ReplayHal(run.samples, run.commands)
    fresh = Firmware()
    psis = [fresh.tick(hal).state.psi_q24 for _ in run.samples]
    rep = fresh.range_report()
    assert rep["psi_q24"]["min"] == min(psis) and rep["psi_q24"]["max"] == max(psis)
    assert rep["psi_q24"]["saturations"] == 0
    assert rep["gyro_offset_q20"]["min"] is not None
    assert all(r["saturations"] == 0 for r in rep.values())


def test_deterministic_bit_identical():
    """The same inputs give bit-identical records, run after run (closed loop and replay)."""
    a, fa, _ = closed_loop(2000, seed=33, commands=schedule((1.5, 40, 20)))
    b, fb, _ = closed_loop(2000, seed=33, commands=schedule((1.5, 40, 20)))
    assert a.pwm == b.pwm and a.samples == b.samples
    outs = []
    for _ in range(2):
        hal = ReplayHal(a.samples, a.commands)
        fw = Firmware()
        outs.append([fw.tick(hal).state.values() for _ in a.samples])
    assert outs[0] == outs[1]
    assert fa.range_report() == fb.range_report()


def test_control_ignores_the_time_base():
    """Only the samples and commands steer the firmware: a jittery clock and device times change nothing but timing."""
    run, _, _ = closed_loop(1500, seed=34, commands=schedule((1.5, 40, 0)))

    class JitterHal(ReplayHal):
        def __init__(self, *a):
            super().__init__(*a)
            self.t = 0

        def read_sensors(self):
            s = super().read_sensors()
            return SensorSample(123456789 * self.i & 0xFFFFFFFF, s.gyro_adc, s.enc_l_deg, s.enc_r_deg, s.battery_mv, s.status)

        def now_us(self):
            self.t += 7919 if self.i % 3 == 0 else 1
            return self.t

    ref, jit = Firmware(), Firmware()
    h1, h2 = ReplayHal(run.samples, run.commands), JitterHal(run.samples, run.commands)
    for _ in run.samples:
        r1, r2 = ref.tick(h1), jit.tick(h2)
        assert r1.actuator == r2.actuator and r1.state == r2.state
    assert r2.timing.overruns > 0 and r1.timing.overruns == 0


def test_encoder_counter_wrap_changes_nothing():
    """Encoder counts offset so that the 32-bit counters wrap mid-run give exactly the same control."""
    run, _, _ = closed_loop(2500, seed=35, commands=schedule((1.5, 80, 0)))
    shift = I32_MAX - 200

    def wrap(v):
        return ((v + shift + 2**31) % 2**32) - 2**31

    shifted = [SensorSample(s.device_time_us, s.gyro_adc, wrap(s.enc_l_deg), wrap(s.enc_r_deg), s.battery_mv, s.status) for s in run.samples]
    assert any(s.enc_l_deg < 0 for s in shifted) and any(s.enc_l_deg > 0 for s in shifted)
    a, b = Firmware(), Firmware()
    ha, hb = ReplayHal(run.samples, run.commands), ReplayHal(shifted, run.commands)
    for _ in run.samples:
        ra, rb = a.tick(ha), b.tick(hb)
        assert ra.actuator == rb.actuator and ra.state == rb.state


def test_balancer_api_matches_float_balancer_and_unwraps():
    """Balancer.control (ET Robocon signature, ints) vs the float balance_control on a recorded sequence, counters wrapping."""
    run, fw, _ = closed_loop(2500, seed=36, commands=schedule((1.5, 60, 40)))
    offset = fw.calibration_report()["offset_q20"] >> 20
    start = run.modes.index(1)
    fixed, ref = Balancer(), FloatBalancer()
    diffs = []
    for s, c in zip(run.samples[start:], run.commands[start:]):
        el = ((s.enc_l_deg + I32_MAX + 2**31) % 2**32) - 2**31
        er = ((s.enc_r_deg + I32_MAX + 2**31) % 2**32) - 2**31
        a = fixed.control(c.forward, c.turn, s.gyro_adc, offset, el, er, s.battery_mv)
        b = ref.control(c.forward, c.turn, s.gyro_adc, offset, el, er, s.battery_mv)
        assert all(type(v) is int for v in a)
        diffs.append(max(abs(a[0] - b[0]), abs(a[1] - b[1])))
    assert max(diffs) <= 2 and sum(d > 1 for d in diffs) <= len(diffs) // 1000
    fixed.reset()
    assert fixed.core.psi_q24 == 0 and fixed.core.e_q32 == 0


def test_battery_floor_protects_the_division():
    """A dead (0 mV) or absurd (65535 mV) battery reading is clamped to floor/ceiling: same PWM as at the limit, no blow-up."""
    cfg = FirmwareConfig()
    out = {}
    for mv in (0, cfg.battery_floor_mv, 65535, cfg.battery_ceiling_mv):
        b = Balancer(cfg)
        out[mv] = [b.control(0, 0, 620, 600, 0, 0, mv) for _ in range(5)]
    assert out[0] == out[cfg.battery_floor_mv]
    assert out[65535] == out[cfg.battery_ceiling_mv]
    assert all(abs(p) <= 100 for seq in out.values() for pair in seq for p in pair)


def test_stale_samples_are_not_integrated():
    """LINK_STALE samples: PWM 0, the pitch integral does not move, one event per episode, balancing resumes after a short gap."""
    run, _, _ = closed_loop(1000, seed=37)
    samples = list(run.samples)
    for i in range(600, 605):
        s = samples[599]
        samples[i] = SensorSample(s.device_time_us, 700, s.enc_l_deg, s.enc_r_deg, s.battery_mv, int(StatusFlag.LINK_STALE))
    fw = Firmware()
    hal = ReplayHal(samples, run.commands)
    recs = [fw.tick(hal) for _ in samples]
    assert all(r.actuator.pwm_l == 0 and r.actuator.pwm_r == 0 for r in recs[600:605])
    assert len({r.state.psi_q24 for r in recs[599:605]}) == 1
    stale_events = [e for r in recs for e in r.events if "stale" in e.reason]
    assert [e.tick for e in stale_events] == [600, 605]
    assert "resumed" in stale_events[1].reason
    assert recs[-1].actuator.mode == 1
    assert fw.link_report() == {"stale_ticks": 5, "stale_episodes": 1}


def test_long_stale_episode_means_fallen():
    """A stale episode longer than stale_max_s: the pitch estimate is not trusted, FALLEN when fresh samples return."""
    run, _, _ = closed_loop(1000, seed=38)
    samples = list(run.samples)
    for i in range(600, 660):
        samples[i] = SensorSample(0, 600, 0, 0, 8000, int(StatusFlag.LINK_STALE))
    fw = Firmware()
    hal = ReplayHal(samples, run.commands)
    recs = [fw.tick(hal) for _ in samples]
    assert recs[659].actuator.mode == 1 and recs[660].actuator.mode == 2
    assert any("stale for 60 ticks" in e.reason for e in recs[660].events)
    assert all(r.actuator.pwm_l == 0 for r in recs[600:])


def test_commands_reach_the_wheels():
    """Turn and forward commands do what balance_control says: opposite PWM offsets for a turn."""
    b = Balancer()
    pl, pr = b.control(0, 100, 600, 600, 0, 0, 8000)
    assert (pl, pr) == (25, -25)  # K_PHIDOT = 25.0 (nxtOSEK's balancer_param.c)
    b.reset()
    assert b.control(0, -100, 600, 600, 0, 0, 8000) == (-25, 25)
    assert DriveCommand(0, 0).forward == 0




@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.integers(-100, 100), st.integers(-100, 100), st.integers(-25, 25), st.integers(-3, 3), st.integers(-3, 3),
            st.integers(6500, 9500),
        ),
        min_size=1,
        max_size=300,
    ),
    st.integers(550, 650),
)
def test_balancer_matches_float_on_arbitrary_inputs(steps, offset):
    """Any short sequence of plausible inputs (rates, wheel steps, commands, battery): within 1 count of the float balance_control.

    The pitch stays within about 30 degrees here, where no fixed-point variable saturates."""
    fixed, ref = Balancer(), FloatBalancer()
    enc_l = r = 0
    for fwd, turn, rate, dl, dr, mv in steps:
        enc_l += dl
        r += dr
        a = fixed.control(fwd, turn, offset + rate, offset, enc_l, r, mv)
        b = ref.control(fwd, turn, offset + rate, offset, enc_l, r, mv)
        assert abs(a[0] - b[0]) <= 1 and abs(a[1] - b[1]) <= 1, (a, b)
    assert fixed.tracker.total == 0


def test_event_text_of_a_q20_value_is_exact():
    from firmware_py.firmware import q20_text

    assert q20_text(round(603.4125 * 2**20)) == "603.413"
    assert q20_text(600 << 20) == "600.000"
    assert q20_text((600 << 20) - 1) == "600.000"
    assert q20_text(round(0.0625 * 2**20)) == "0.063"
