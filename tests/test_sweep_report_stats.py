"""Issue 31, items 1, 2 and 4: the statistics of a sweep's summary and report (Wilson intervals, rank correlations, the
verdict's logistic regression), the summary's new figures, the report's layout and bins, and zero as a varied push."""

from __future__ import annotations

import math

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from scipy import optimize
from scipy import stats as sps

from core.errors import ConfigError
from sim.scenario import parse_scenario
from sweep import report, stats
from sweep.members import build_member, check_axes
from sweep.runner import ChunkResult, ChunkTask, run_chunk
from sweep.spec import parse_sweep
from sweep.summary import Tracker, badness, never_released

# ---------------------------------------------------------------------------------------------------------- statistics


def test_wilson_is_scipys_wilson_and_exact_at_the_ends():
    for k, n in [(0, 10), (3, 10), (5, 10), (10, 10), (1, 1), (60, 200), (99, 100)]:
        lo, hi = stats.wilson(k, n)
        ref = sps.binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        assert (float(lo), float(hi)) == pytest.approx((ref.low, ref.high), abs=1e-12), (k, n)
    lo, hi = stats.wilson(0, 5)
    assert float(lo) == 0.0 and 0.4 < float(hi) < 0.5  # not degenerate: 0 of 5 could still be 43 %
    lo, hi = stats.wilson(np.array([0, 4, 2]), np.array([0, 4, 4]))
    assert math.isnan(lo[0]) and math.isnan(hi[0]) and hi[1] == 1.0 and lo[2] < 0.5 < hi[2]


def test_spearman_is_scipys_rho_with_an_interval_that_narrows_with_members():
    rng = np.random.default_rng(31)
    x = rng.uniform(0, 1, 400)
    y = x + rng.normal(0, 0.5, 400)
    r = stats.spearman(x, y)
    assert r["rho"] == pytest.approx(sps.spearmanr(x, y).statistic, abs=1e-12) and r["n"] == 400
    assert r["ci"][0] < r["rho"] < r["ci"][1] and r["ci"][0] > 0.3
    small = stats.spearman(x[:40], y[:40])
    assert small["ci"][1] - small["ci"][0] > r["ci"][1] - r["ci"][0]
    verdict = (x > 0.5).astype(float)  # a 0/1 verdict: ties everywhere, still the same rho as scipy's
    assert stats.spearman(x, verdict)["rho"] == pytest.approx(sps.spearmanr(x, verdict).statistic, abs=1e-12)
    with_nan = np.where(np.arange(400) % 7 == 0, np.nan, y)  # NaN pairs (members never released) are left out
    assert stats.spearman(x, with_nan)["n"] == 400 - len(range(0, 400, 7))
    assert stats.spearman(x, np.ones(400)) is None and stats.spearman(x[:3], y[:3]) is None


def test_logistic_recovers_known_coefficients_and_says_when_the_verdict_is_separable():
    rng = np.random.default_rng(7)
    n = 4000
    a, b, c = rng.normal(0, 1, n), rng.uniform(-1, 1, n), rng.normal(5, 2, n)
    za, zc = (a - a.mean()) / a.std(), (c - c.mean()) / c.std()
    p = 1 / (1 + np.exp(-(0.5 + 1.5 * za - 1.0 * zc)))
    y = (rng.uniform(0, 1, n) < p).astype(float)
    fit = stats.logistic({"a": a, "b": b, "c": c}, y)
    assert not fit["separated"] and fit["converged"] and fit["ridge"] == 0.0
    x = np.column_stack([np.ones(n), za, (b - b.mean()) / b.std(), zc])
    ml = optimize.minimize(lambda beta: np.sum(np.logaddexp(0, x @ beta) - y * (x @ beta)), np.zeros(4), method="BFGS", tol=1e-10).x
    assert [fit["intercept"], *(fit["coef"][k]["coef"] for k in "abc")] == pytest.approx(ml.tolist(), abs=1e-4)  # the ML estimate
    for key, true in (("a", 1.5), ("b", 0.0), ("c", -1.0)):
        lo, hi = fit["coef"][key]["ci"]
        se = (hi - lo) / (2 * stats.Z95)
        assert abs(fit["coef"][key]["coef"] - true) < 3 * se and 0.02 < se < 0.1, (key, fit["coef"][key])
    edge = stats.logistic({"a": a, "b": b}, (a > 0.2).astype(float))  # a clean edge: infinite ML coefficient
    assert edge["separated"] and edge["ridge"] == stats.RIDGE
    assert edge["coef"]["a"]["coef"] > 2.0 and abs(edge["coef"]["b"]["coef"]) < edge["coef"]["a"]["coef"] / 5
    assert stats.logistic({"a": a}, np.ones(n)) is None  # every member passed: no regression
    assert stats.logistic({"k": np.full(n, 3.0)}, y) is None  # no key varies


def test_sample_member_is_a_fixed_fraction_by_member_number_with_no_grid_period():
    chosen = np.array([stats.sample_member(k, 4) for k in range(40_000)])
    assert 0.23 < chosen.mean() < 0.27
    for period in (2, 4, 8):  # a grid's period does not alias with the sample: every phase is sampled alike
        rates = [chosen[phase::period].mean() for phase in range(period)]
        assert max(rates) - min(rates) < 0.03, (period, rates)
    assert chosen.tolist() == [stats.sample_member(k, 4) for k in range(40_000)]
    assert all(stats.sample_member(k, 1) for k in range(100))
    assert stats.sample_members(np.arange(40_000), 4).tolist() == chosen.tolist()  # the vectorized form, the same members


# ---------------------------------------------------------------------------------------------------------- the summary

SPEC = """
name = "stats"
members = 50
seed = 3
[base]
duration_s = 1.0
[[base.disturbances]]
kind = "push"
t_s = 0.5
duration_s = 0.1
force_n = 1.0
[[vary]]
key = "disturbances.0.force_n"
uniform = [0.0, 10.0]
[[vary]]
key = "robot.M"
uniform = [0.6, 1.0]
[[vary]]
key = "seed"
per_member = true
"""


def _spec(text: str = SPEC, tmp_path=None):
    return parse_sweep(text, str(tmp_path / "s.toml") if tmp_path else "s.toml")


def _rows(n: int, seed: int = 0) -> list[dict]:
    """Synthetic rows: failing above a force of 5 N (falls), the mass only changes the pitch; every 10th never released."""
    rng = np.random.default_rng(seed)
    rows = []
    for k in range(n):
        force, mass = float(rng.uniform(0, 10)), float(rng.uniform(0.6, 1.0))
        held = k % 10 == 9
        fell = not held and force > 5.0
        psi = 0.0 if held else (50.0 if fell else 2.0 * force + 20.0 * (1.0 - mass))
        rows.append({"member": k, "passed": not held and not fell, "fell": fell, "fall_time_s": 0.7 if fell else None,
                     "max_abs_psi_deg": psi, "upright_time_s": 0.0 if held else 0.5, "diverged": False, "ticks": 250,
                     "disturbances.0.force_n": force, "robot.M": mass, "seed": k,
                     "criterion.upright.passed": not held and not fell, "criterion.calibration_converged.passed": not held,
                     "criterion.no_overrun.passed": True})
    return rows


def test_summary_counts_failures_by_criterion_and_members_never_released():
    spec = _spec()
    tracker = Tracker(spec)
    rows = _rows(50)
    rows.append({"member": 50, "passed": False, "diverged": True, "ticks": 3, "fell": None, "max_abs_psi_deg": None,
                 "disturbances.0.force_n": 1.0, "robot.M": 0.8, "seed": 1})
    tracker.add(ChunkResult(0, 51, rows, 100))
    s = tracker.summary(engine="vector", workers=1, out="o", wall_time_s=1.0)
    fell = sum(r.get("fell") is True for r in rows)
    held = sum(never_released(r) for r in rows)
    assert held == 5 and s["never_released"] == 5
    assert s["failures_by_criterion"] == {"upright": fell + held, "calibration_converged": held, "no_overrun": 0, "diverged": 1}
    lo, hi = s["pass_rate_ci"]
    assert lo < s["pass_rate"] < hi and (lo, hi) == tuple(float(v) for v in stats.wilson(s["passed"], 51))
    worst = s["worst"]
    assert worst[0]["diverged"] and worst[1]["fell"]
    assert [w["passed"] for w in worst] == sorted(w["passed"] for w in worst)  # failed members first, whatever their pitch
    held_entries = [w for w in worst if w["never_released"]]
    assert all(w["failed_criteria"] == ["upright", "calibration_converged"] for w in held_entries)


def test_badness_puts_a_failed_member_that_never_fell_before_any_passed_one():
    held = {"member": 3, "passed": False, "fell": False, "max_abs_psi_deg": 0.0}
    wobbly = {"member": 1, "passed": True, "fell": False, "max_abs_psi_deg": 19.0}
    fallen = {"member": 9, "passed": False, "fell": True, "fall_time_s": 2.0, "max_abs_psi_deg": 50.0}
    assert sorted([wobbly, held, fallen], key=badness) == [fallen, held, wobbly]


def test_sensitivity_ranks_the_key_that_moves_the_verdict_first_whatever_the_chunk_order():
    spec = _spec(SPEC.replace("members = 50", "members = 400"))
    rows = _rows(400, seed=5)
    one, two = Tracker(spec), Tracker(spec)
    one.add(ChunkResult(0, 400, rows, 1))
    two.add(ChunkResult(200, 400, rows[200:], 1))
    two.add(ChunkResult(0, 200, rows[:200], 1))
    sens = one.sensitivity()
    assert sens == two.sensitivity()  # the same numbers whatever order the chunks finished in
    assert sens["ranked"] == ["disturbances.0.force_n", "robot.M"] and sens["members"] == 400 and not sens["sampled"]
    force, mass = sens["keys"]
    assert force["verdict"]["ci"][1] < -0.5  # more force, fewer passes, surely
    assert mass["verdict"]["ci"][0] < 0 < mass["verdict"]["ci"][1]  # the mass does not move the verdict ...
    assert mass["max_abs_psi_deg"]["ci"][1] < 0  # ... but a heavier robot pitches less
    assert force["logistic"]["coef"] < -2 and not sens["logistic"]["separated"]  # held members fail at any force: not separable
    assert force["logistic"]["ci"][1] < 0 and mass["logistic"]["ci"][0] < 0 < mass["logistic"]["ci"][1]
    assert "seed" not in sens["ranked"]  # a per-member seed is no key to rank


def test_sensitivity_is_computed_on_a_bounded_sample_of_a_large_sweep(monkeypatch):
    from sweep import summary

    monkeypatch.setattr(summary, "SAMPLE_MAX", 100)
    spec = _spec(SPEC.replace("members = 50", "members = 1000"))
    tracker = Tracker(spec)
    tracker.add(ChunkResult(0, 1000, _rows(1000), 1))
    sens = tracker.sensitivity()
    assert sens["sampled"] and 60 < sens["members"] < 140
    assert sens["members"] == sum(stats.sample_member(k, 10) for k in range(1000))
    assert tracker.completed == 1000 and sum(tracker.failures_by_criterion.values()) > 100  # the counts are of every member


# ---------------------------------------------------------------------------------------------------------- the report

KEYS = [("robot.M", "uniform = [0.6, 1.0]"), ("battery.initial_mv", "uniform = [6500.0, 8500.0]"),
        ("gyro.noise_counts", "uniform = [0.5, 4.0]"), ("firmware.k_i", "scale = { uniform = [0.7, 1.3] }"),
        ("robot.L", "values = [0.05, 0.07, 0.09]"), ("gyro.drift_counts_per_s", "values = [0.0, 0.1]")]


def _report_spec(count: int, members: int = 300):
    vary = "".join(f'\n[[vary]]\nkey = "{k}"\n{v}\n' for k, v in KEYS[:count])
    return parse_sweep(f"name = \"r{count}\"\nmembers = {members}\nseed = 1\n[base]\nduration_s = 1.0\n{vary}", "r.toml")


def _synthetic_table(spec, path, rows: int = 300) -> list[dict]:
    """A results table of the report's columns (no runs): the first key decides the verdict; every 7th member held."""
    from sweep.members import member_choices

    out = []
    for k in range(rows):
        c = member_choices(spec, k)
        first = next(iter(c.values()))
        rank = (first - 0.6) / 0.4 if "robot.M" in c else 0.5
        held = k % 7 == 3
        passed = not held and rank < 0.6
        out.append({"member": k, "passed": passed, "max_abs_psi_deg": 0.0 if held else 5.0 + 40.0 * rank, "fell": not held and not passed,
                    "diverged": False, "upright_time_s": 0.0 if held else 1.0, "fall_time_s": None if passed or held else 0.5, **c,
                    "criterion.upright.passed": passed})
    table = pa.table({name: [r[name] for r in out] for name in out[0]})
    pq.write_table(table, path)
    return out


@pytest.mark.parametrize("count", [1, 2, 4, 6])
def test_the_report_keeps_a_fixed_width_and_wraps_its_panels(count, tmp_path):
    import matplotlib.image

    spec = _report_spec(count)
    rows = _synthetic_table(spec, tmp_path / "results.parquet")
    tracker = Tracker(spec)
    tracker.add(ChunkResult(0, len(rows), rows, 1))
    summary = tracker.summary(engine="vector", workers=1, out=str(tmp_path), wall_time_s=1.0)
    report.write_report(spec, tmp_path / "results.parquet", tmp_path / "report.png", summary)
    height, width = matplotlib.image.imread(tmp_path / "report.png").shape[:2]
    panels = 4 + count  # overview, sensitivity, failures, max |pitch|, one per key
    rows_of_panels = math.ceil(panels / report.COLUMNS)
    assert width == round(report.PANEL_W * report.COLUMNS * 100)  # the same width for 1 or 6 keys (was 2,484 px at 4)
    assert height == round((report.PANEL_H * rows_of_panels + 0.5) * 100)


def test_the_report_bins_random_keys_with_enough_members_and_leaves_held_members_out_of_the_pitch(tmp_path):
    spec = _report_spec(4)
    rows = _synthetic_table(spec, tmp_path / "results.parquet")
    agg = report._aggregate(tmp_path / "results.parquet", ["robot.M", "scale(firmware.k_i)"], 1)
    along = agg["along"]["robot.M"]
    assert along["n"].sum() == 300 and along["n"].min() >= report.MIN_BIN_MEMBERS and len(along["n"]) == 300 // report.MIN_BIN_MEMBERS
    assert along["ok"].sum() == sum(r["passed"] for r in rows)
    assert np.all(np.diff(along["sum"] / along["n"]) > 0)  # quantile bins, in order along the key
    held = sum(r["upright_time_s"] == 0.0 for r in rows)
    assert agg["psi_passed"].sum() + agg["psi_failed"].sum() == 300 - held  # never released: no pitch, not 0 deg
    assert (agg["sample"]["kind"] == 2).sum() == held and np.isnan(agg["sample"]["psi"][agg["sample"]["kind"] == 2]).all()


def test_the_report_maps_two_grid_keys_cell_by_cell(tmp_path):
    spec = parse_sweep('name = "g"\n[base]\nduration_s = 1.0\n[[vary]]\nkey = "robot.L"\nvalues = [0.05, 0.07, 0.09]\n'
                       '[[vary]]\nkey = "robot.M"\nvalues = [0.6, 0.8]\n', "g.toml")
    rows = [{"member": k, "passed": k % 2 == 0, "max_abs_psi_deg": 3.0, "fell": k % 2 == 1, "fall_time_s": 0.5, "diverged": False,
             "upright_time_s": 1.0, "robot.L": [0.05, 0.07, 0.09][k // 2], "robot.M": [0.6, 0.8][k % 2]} for k in range(6)]
    pq.write_table(pa.table({n: [r[n] for r in rows] for n in rows[0]}), tmp_path / "results.parquet")
    agg = report._aggregate(tmp_path / "results.parquet", ["robot.L", "robot.M"], 1)
    ok, total = agg["pairs"][("robot.L", "robot.M")]
    assert total.tolist() == [[1, 1, 1], [1, 1, 1]] and ok.tolist() == [[1, 1, 1], [0, 0, 0]]  # rows: M, columns: L
    tracker = Tracker(spec)
    tracker.add(ChunkResult(0, 6, rows, 1))
    report.write_report(spec, tmp_path / "results.parquet", tmp_path / "report.png", tracker.summary(
        engine="vector", workers=1, out="o", wall_time_s=1.0))
    assert (tmp_path / "report.png").stat().st_size > 10_000


# ---------------------------------------------------------------------------------------------------------- zero is a value

ZERO = """
name = "zero"
[base]
duration_s = 1.6
[[base.disturbances]]
kind = "push"
t_s = 1.2
duration_s = 0.1
force_n = 1.0
[[base.disturbances]]
kind = "push"
t_s = 1.4
duration_s = 0.1
pitch_torque_nm = 0.05
[base.criteria]
upright = true
[[vary]]
key = "disturbances.0.force_n"
values = [0.0, 2.0]
"""


def test_a_push_varied_to_zero_is_a_member_without_that_push(tmp_path):
    spec = parse_sweep(ZERO, str(tmp_path / "zero.toml"))
    check_axes(spec)  # was: "a push needs 'force_n' or 'pitch_torque_nm' (non-zero)"
    zero, two = build_member(spec, 0), build_member(spec, 1)
    assert [d.t_s for d in zero.scenario().disturbances] == [1.4]  # the other push stays, renumbered
    assert [(d.t_s, d.force_n) for d in two.scenario().disturbances] == [(1.2, 2.0), (1.4, 0.0)]
    assert "left out: the base's disturbances.0" in zero.text and "left out" not in two.text
    alone = parse_scenario(zero.text, "exported.toml")  # the exported file runs alone with nxtway sil, without the push
    assert alone.disturbances == zero.scenario().disturbances
    assert zero.choices == {"disturbances.0.force_n": 0.0}  # the table's column still says 0
    assert len(spec.base["disturbances"]) == 2  # the base is not changed for other members
    rows = run_chunk(spec, ChunkTask(0, 2)).rows
    assert rows[0]["disturbances.0.force_n"] == 0.0 and rows[0]["passed"]


def test_a_push_whose_torque_stays_is_kept_and_a_hand_written_zero_push_is_still_refused(tmp_path):
    torque = ZERO.replace('key = "disturbances.0.force_n"', 'key = "disturbances.1.force_n"')
    member = build_member(parse_sweep(torque, "t.toml"), 0)
    assert len(member.scenario().disturbances) == 2  # force 0 but pitch torque 0.05: still a push
    both = ZERO.replace("values = [0.0, 2.0]", "values = [0.0, 2.0]\n[[vary]]\nkey = \"disturbances.1.pitch_torque_nm\"\nvalues = [0.0]")
    assert build_member(parse_sweep(both, "b.toml"), 0).scenario().disturbances == ()  # both varied to zero: no pushes left
    by_hand = "duration_s = 1.0\n[[disturbances]]\nkind = \"push\"\nt_s = 0.5\nduration_s = 0.1\nforce_n = 0.0\n"
    with pytest.raises(ConfigError, match="non-zero"):
        parse_scenario(by_hand, "hand.toml")


def test_a_drive_command_of_zero_is_a_value_too(tmp_path):
    spec = parse_sweep('name = "drive"\n[base]\nduration_s = 1.0\n[[base.commands]]\nt_s = 0.5\nforward = 30\n'
                       '[[vary]]\nkey = "commands.0.forward"\nvalues = [0, 30]\n', "d.toml")
    check_axes(spec)
    assert build_member(spec, 0).scenario().commands[0].forward == 0
