"""`nxtway sil --firmware c` with its closed loop in the vector kernels (sim.batch.sil_run): the per-tick run's log, to the byte.

Every shipped scenario runs both ways with the C firmware: every message of the two logs (topic, log time, sequence and
payload, in file order), every metadata record but the one that names the loop, and the result must be the same.
(An interrupted run: tests/test_logs_recorder.py, test_sil_command_interrupted_leaves_a_finished_log.)
"""

from __future__ import annotations

import dataclasses
import glob
from pathlib import Path

import pytest

from logs.reader import LogReader
from plant.sim import PlantDiverged
from sim.batch import sil_run
from sim.scenario import Scenario, load_scenario, parse_scenario
from sim.sil import run_scenario

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = sorted(glob.glob(str(ROOT / "scenarios" / "*.toml")) + glob.glob(str(ROOT / "scenarios" / "expected_fail" / "*.toml")))
LONGEST_S = 40.0  # gyro_drift's 300 s stand-still is cut here
STIFF = ("duration_s = 6.0\n[robot]\nM = 0.001\nm = 0.001\nJpsi = 1e-11\nJw = 1e-10\nJphi = 1e-11\n"
         "Kt = 10.0\nKb = 10.0\nRm = 0.01\nL = 0.0001\n")
VARIABLE = {"nxtway.sil_loop"}  # says which loop ran: only in the kernels' log
RUN_ONLY = {"wall_time_s", "realtime_factor", "log"}

pytestmark = [pytest.mark.twins, pytest.mark.skipif(not sil_run.available(), reason="the vector engine's C kernels are not built here")]


def _log(path: Path) -> tuple[list[tuple], dict]:
    with LogReader(path) as reader:
        messages = list(reader.raw_messages())
        assert reader.finished and reader.problems == []
        return messages, reader.metadata()


def _both(scenario: Scenario, folder: Path):
    ticks = run_scenario(scenario, folder / "ticks.mcap", implementation="c", kernels=False)
    kernels = run_scenario(scenario, folder / "kernels.mcap", implementation="c", kernels=True)
    return ticks, kernels, _log(folder / "ticks.mcap"), _log(folder / "kernels.mcap")


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: Path(p).stem)
def test_every_scenario_logs_the_same_bytes_with_its_loop_in_the_kernels(tmp_path, path):
    scenario = load_scenario(path)
    if scenario.duration_s > LONGEST_S:
        scenario = dataclasses.replace(scenario, duration_s=LONGEST_S)
    ticks, kernels, (ticks_messages, ticks_meta), (kernel_messages, kernel_meta) = _both(scenario, tmp_path)
    assert len(ticks_messages) == len(kernel_messages) >= 3 * scenario.ticks
    first = next((k for k, (a, b) in enumerate(zip(ticks_messages, kernel_messages)) if a != b), None)
    assert first is None, f"message {first}: per tick {ticks_messages[first]}, kernels {kernel_messages[first]}"
    assert kernel_meta["nxtway.sil_loop"] == {"loop": sil_run.LOOP} and "nxtway.sil_loop" not in ticks_meta
    assert {k: v for k, v in ticks_meta.items() if k not in VARIABLE} == {k: v for k, v in kernel_meta.items() if k not in VARIABLE}
    a, b = ticks.to_json(), kernels.to_json()
    assert {k: v for k, v in a.items() if k not in RUN_ONLY} == {k: v for k, v in b.items() if k not in RUN_ONLY}


def test_a_diverging_plant_is_left_to_the_per_tick_run_and_its_error(tmp_path):
    scenario = parse_scenario(STIFF, "stiff.toml")
    errors = []
    for name, kernels in (("ticks", False), ("kernels", True)):
        with pytest.raises(PlantDiverged) as caught:
            run_scenario(scenario, tmp_path / f"{name}.mcap", implementation="c", kernels=kernels)
        errors.append((str(caught.value), caught.value.time_us))
    assert errors[0] == errors[1]
    (a, meta_a), (b, meta_b) = _log(tmp_path / "ticks.mcap"), _log(tmp_path / "kernels.mcap")
    assert a == b and meta_a == meta_b and "PlantDiverged" in meta_b["nxtway.aborted"]["reason"]


def test_only_an_unpaced_c_firmware_run_without_live_view_uses_the_kernels(tmp_path):
    scenario = dataclasses.replace(load_scenario(ROOT / "scenarios" / "stand_still.toml"), duration_s=2.0)
    for kwargs, loop in (({"implementation": "c"}, True), ({"implementation": "py"}, False),
                         ({"implementation": "c", "speed": 1000.0}, False), ({"implementation": "c", "kernels": False}, False)):
        path = tmp_path / "run.mcap"
        run_scenario(scenario, path, **kwargs)
        assert ("nxtway.sil_loop" in _log(path)[1]) is loop, kwargs
    with pytest.raises(Exception, match="the C kernels run only"):
        run_scenario(scenario, tmp_path / "py.mcap", implementation="py", kernels=True)
