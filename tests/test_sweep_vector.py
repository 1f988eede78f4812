"""The vector engine against single runs, tolerance zero (issue 13).

One batch holds every shipped scenario (passing, failing, falling and
standing up again, saturating, sensor and device faults), members of the
example sweeps with varied gains, batteries and payloads, and a robot too
stiff to integrate. For each member, every tick's firmware inputs and outputs
(sensor sample, command, PWM, mode, controller state, mode events) must equal
the tick records `nxtway sil` logs for that member's scenario, and its result
row must equal the single run's row.
"""

from __future__ import annotations

import dataclasses
import glob
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyarrow")

from core.errors import NxtwayError  # noqa: E402
from core.records import ControllerState  # noqa: E402
from logs.reader import LogReader  # noqa: E402
from logs.schemas import TRUTH_TOPIC, record_encoder  # noqa: E402
from plant.truth import PlantTruth  # noqa: E402
from sim.batch.engine import Diverged, run_batch  # noqa: E402
from sim.scenario import Scenario, load_scenario, parse_scenario  # noqa: E402
from sim.sil import run_scenario  # noqa: E402
from sweep import (
    engines,  # noqa: E402
    vector_chunk,  # noqa: E402
)
from sweep.members import build_member  # noqa: E402
from sweep.results import diverged_row, read_table, row_of  # noqa: E402
from sweep.runner import ChunkTask, run_chunk, run_member  # noqa: E402
from sweep.spec import load_sweep  # noqa: E402
from sweep.vector_chunk import run_vector_chunk  # noqa: E402

pytestmark = pytest.mark.twins

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = sorted(glob.glob(str(ROOT / "scenarios" / "*.toml")) + glob.glob(str(ROOT / "scenarios" / "expected_fail" / "*.toml")))
LONGEST_S = 40.0  # gyro_drift's 300 s stand-still is cut here: one member alone in a batch ticks at the batch's cost
STATE_FIELDS = [f.name for f in ControllerState.FIELDS]
STIFF = ("duration_s = 6.0\n[robot]\nM = 0.001\nm = 0.001\nJpsi = 1e-11\nJw = 1e-10\nJphi = 1e-11\n"
         "Kt = 10.0\nKb = 10.0\nRm = 0.01\nL = 0.0001\n")
ENCODER_JUMPS = "duration_s = 6.0\n" + "".join(  # encoders jumping by 2^31 - 1 while balancing: fixed-point saturations
    f"[[faults]]\nkind = 'encoder_glitch'\nt_s = {4.0 + 0.004 * k:.3f}\ncounts = 2147483647\n" for k in range(3))


def _shortened(scenario: Scenario) -> Scenario:
    return scenario if scenario.duration_s <= LONGEST_S else dataclasses.replace(scenario, duration_s=LONGEST_S)


def sample_members() -> list[Scenario]:
    """Every scenario, members of three example sweeps (gains, battery, payload, pushes), saturating encoders, a diverging robot."""
    out = [_shortened(load_scenario(p)) for p in SCENARIOS]
    for name, picks in (("gain_robustness", (0, 3, 7, 11)), ("push_monte_carlo", (2, 5, 9)), ("battery_payload", (0, 14, 29))):
        spec = load_sweep(ROOT / "sweeps" / f"{name}.toml")
        out += [_shortened(build_member(spec, k).scenario()) for k in picks]
    out += [parse_scenario(ENCODER_JUMPS, "encoder_jumps.toml"), parse_scenario(STIFF, "stiff.toml")]
    return out


class Recorder:
    """Every tick's firmware inputs and outputs, and the plant's truth encoded as the log encodes it, per member, from the
    vector engine's tick hook."""

    def __init__(self, n: int):
        self.ticks: list[list[tuple]] = [[] for _ in range(n)]
        self.events: list[list[tuple]] = [[] for _ in range(n)]
        self.truth: list[list[bytes]] = [[] for _ in range(n)]
        self._encode_truth = record_encoder(PlantTruth)

    def __call__(self, ids, block) -> None:
        columns = np.concatenate([block.sensors, block.commands, block.out[:, :3], block.out[:, 4:]], axis=1)  # (T, columns, n)
        names = [f.name for f in PlantTruth.FIELDS]
        for i, member in enumerate(ids.tolist()):
            self.ticks[member] += [tuple(row) for row in columns[:, :, i].tolist()]
            truth = zip(*(block.truth[name][:, i].tolist() for name in names))
            self.truth[member] += [self._encode_truth(block.tick0 + t, PlantTruth(*row)) for t, row in enumerate(truth)]
        for member, tick, a, b, reason in block.events:
            self.events[member].append((tick, a, b, reason))


def logged_ticks(path: Path) -> tuple[list[tuple], list[tuple]]:
    """The same columns from a SIL log's tick records, and its mode events."""
    ticks, events = [], []
    with LogReader(path) as reader:
        for rec in reader.ticks():
            s, c, a = rec.sensor, rec.command, rec.actuator
            ticks.append((s.gyro_adc, s.enc_l_deg, s.enc_r_deg, s.battery_mv, s.status, c.forward, c.turn, c.stop,
                          a.pwm_l, a.pwm_r, a.mode, *(getattr(rec.state, f) for f in STATE_FIELDS)))
            events += [(e.tick, e.from_mode, e.to_mode, e.reason) for e in rec.events]
    return ticks, events


@pytest.fixture(scope="module")
def batch(tmp_path_factory):
    scenarios = sample_members()
    recorder = Recorder(len(scenarios))
    return scenarios, run_batch(scenarios, recorder), recorder, tmp_path_factory.mktemp("sil")


def test_the_sample_covers_what_the_issue_names(batch):
    scenarios, results, _, _ = batch
    runs = [r for r in results if not isinstance(r, Diverged)]
    assert any(r.passed for r in runs) and any(not r.passed for r in runs)
    assert any(r.summary["fell"] and r.summary["upright_time_s"] > r.summary["fall_time_s"] for r in runs)  # fell, stood up again
    assert any(r.summary["pwm_saturation_pct"] > 0 for r in runs)
    assert any(r.firmware_saturations for r in runs)
    assert any(s.faults for s in scenarios) and sum(isinstance(r, Diverged) for r in results) == 1


def test_every_tick_of_every_member_is_the_single_runs(batch):
    scenarios, results, recorder, folder = batch
    for k, (scenario, result) in enumerate(zip(scenarios, results)):
        if isinstance(result, Diverged):
            continue
        log = folder / f"{k}.mcap"
        single = run_scenario(scenario, log)
        ticks, events = logged_ticks(log)
        assert len(recorder.ticks[k]) == len(ticks) == scenario.ticks, scenario.name
        first = next((t for t, (a, b) in enumerate(zip(recorder.ticks[k], ticks)) if a != b), None)
        assert first is None, f"{scenario.name}: tick {first}: vector {recorder.ticks[k][first]} != sil {ticks[first]}"
        assert recorder.events[k] == events, scenario.name
        with LogReader(log) as reader:
            truth = [payload for _, _, _, payload in reader.raw_messages([TRUTH_TOPIC])]
        first = next((t for t, (a, b) in enumerate(zip(recorder.truth[k], truth)) if a != b), None)
        assert len(recorder.truth[k]) == len(truth) and first is None, f"{scenario.name}: truth of tick {first}"
        assert (result.passed, result.ticks, result.summary, result.criteria, result.firmware_saturations, result.calibration) == \
               (single.passed, single.ticks, single.summary, single.criteria, single.firmware_saturations, single.calibration), scenario.name


def test_a_diverging_member_leaves_on_the_tick_its_single_run_raises(batch):
    scenarios, results, recorder, _ = batch
    k = next(i for i, r in enumerate(results) if isinstance(r, Diverged))
    spec = load_sweep(ROOT / "sweeps" / "gain_robustness.toml")
    member = build_member(spec, 0)
    single = run_member(member, scenarios[k], None)
    assert single["diverged"] and single == diverged_row(member, results[k].ticks)
    assert len(recorder.ticks[k]) == results[k].ticks  # it ran its ticks up to and including the one that blew up


def test_chunks_of_a_sweep_give_the_process_engines_rows(monkeypatch):
    monkeypatch.setattr(vector_chunk, "SMALLEST_BATCH", 4)
    spec = load_sweep(ROOT / "sweeps" / "gain_robustness.toml", members=10, settings=[("duration_s", 6.0)])
    vector = run_vector_chunk(spec, ChunkTask(0, 10))
    assert vector.rows == run_chunk(spec, ChunkTask(0, 10)).rows and vector.robot_ticks == 10 * 1500
    batches = []
    monkeypatch.setattr(vector_chunk, "run_batch", lambda scenarios: batches.append(len(scenarios)) or run_batch(scenarios))
    assert [r["member"] for r in run_vector_chunk(spec, ChunkTask(1, 5)).rows] == list(range(1, 5)) and batches == [4]
    assert run_vector_chunk(spec, ChunkTask(2, 5)).rows == vector.rows[2:5] and batches == [4]  # 3 members: run alone


def test_failure_logs_are_checked_against_the_members_single_run(tmp_path, monkeypatch):
    monkeypatch.setattr(vector_chunk, "SMALLEST_BATCH", 8)
    spec = load_sweep(ROOT / "sweeps" / "battery_payload.toml")
    task = ChunkTask(12, 20, "failures", str(tmp_path))  # members that pass and members that fail
    rows = run_vector_chunk(spec, task).rows
    failing = [r["member"] for r in rows if not r["passed"]]
    assert 0 < len(failing) < 8 and sorted(p.name for p in tmp_path.iterdir()) == [f"{k:06d}.mcap" for k in failing]
    real_row_of = vector_chunk.row_of
    monkeypatch.setattr(vector_chunk, "row_of", lambda member, run: {**real_row_of(member, run), "max_abs_psi_deg": 1.0})
    with pytest.raises(NxtwayError, match=rf"member {failing[0]}: max_abs_psi_deg is 1.0, but .* when the member runs alone"):
        run_vector_chunk(spec, task)


def test_the_vector_engine_is_the_default_with_batch_sized_chunks():
    assert engines.DEFAULT_ENGINE == "vector"
    chunk_max = engines.ENGINES["vector"](engines.EngineOptions(2)).chunk_max
    assert engines.default_chunk(30, 2, chunk_max) == 15
    assert engines.default_chunk(10_000, 2, chunk_max) == 500  # 20 equal chunks, 10 per worker
    assert engines.default_chunk(1_000_000, 2, chunk_max) <= chunk_max
    assert engines.default_chunk(1_000, 2) == 64  # the process engine: single runs, small chunks


def test_rows_of_diverged_and_judged_members_share_the_columns():
    spec = load_sweep(ROOT / "sweeps" / "gain_robustness.toml", members=1, settings=[("duration_s", 6.0)])
    member = build_member(spec, 0)
    judged = row_of(member, run_scenario(member.scenario(), None))
    assert judged["diverged"] is False and set(diverged_row(member, 3)) <= set(judged)


DIVERGING_SWEEP = """
name = "div"
[base]
duration_s = 6.0
[base.robot]
M = 0.001
m = 0.001
Jpsi = 1e-11
Jw = 1e-10
Jphi = 1e-11
Kt = 10.0
Kb = 10.0
Rm = 0.01
[[vary]]
key = "robot.L"
values = [0.0001, 0.0002, 0.0003, 0.0004, 0.0005, 0.0006, 0.0007, 0.0008]
"""


def test_a_sweep_whose_plants_diverge_runs_to_the_end_with_failed_rows(tmp_path):
    (tmp_path / "div.toml").write_text(DIVERGING_SWEEP)
    out = tmp_path / "out"
    done = subprocess.run([sys.executable, "-m", "nxtway.cli", "sweep", tmp_path / "div.toml", "--out", out, "--workers", "1", "--json"],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert (summary["completed"], summary["failed"]) == (8, 8) and all(w["diverged"] for w in summary["worst"])
    rows = read_table(out / "results.parquet").to_pylist()
    assert all(r["diverged"] and r["max_abs_psi_deg"] is None and r["ticks"] > 0 for r in rows)
    assert (out / "report.png").stat().st_size > 0

