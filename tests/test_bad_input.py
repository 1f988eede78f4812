"""Bad input through the command line: robot parameters, a diverging plant, output paths; one clear line and the right exit code each."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest

from logs.info import summarize
from nxtway.cli import main
from plant.params import RobotParams
from plant.sim import Plant, PlantDiverged

EXTREMES = [
    "Kt = 1e9", "Kt = 0", "Kb = 0", "Kb = 0.0", "Rm = 1e-9", "Rm = 0", "g = 1e6", "g = 0", "M = 1e300", "R = 1e-300",
    "fm = 1e9", "fw = 1e9", "n = 1e9", "n = 0", "Jm = 1e9", "Jw = 1e-300", "L = 1e300", "Jpsi = 1e300", "Jphi = 0",
    "H = 1e9", "W = -1", "D = 0", "m = 1e300", "M = inf", "M = -inf", "M = nan", "M = 'heavy'", "M = true",
    "M = 1" + "0" * 400, "M = [1, 2]", "Kt = {a = 1}",
]


def _nxtway(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "nxtway.cli", *args], capture_output=True, text=True, timeout=timeout)


def _in_process(capsys, *args: str) -> subprocess.CompletedProcess:
    """`nxtway ARGS` run by nxtway.cli.main in this process (no interpreter start-up per probe)."""
    code = main(list(args))
    out, err = capsys.readouterr()
    return subprocess.CompletedProcess(list(args), code, out, err)


def _one_error_line(done: subprocess.CompletedProcess, code: int = 2) -> str:
    assert done.returncode == code, (done.returncode, done.stdout, done.stderr)
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert "Traceback" not in done.stderr
    return lines[0]


@pytest.mark.parametrize("line", EXTREMES)
def test_gains_refuses_every_extreme_parameter_naming_the_key(tmp_path, capsys, line):
    params = tmp_path / "robot.toml"
    params.write_text(f"[robot]\n{line}\n")
    key = line.split(" ")[0]
    error = _one_error_line(_in_process(capsys, "gains", "--params", str(params)))
    assert f"robot.toml [robot]: {key}" in error


@pytest.mark.parametrize("line", ["Kt = 1e9", "Kt = 0", "Rm = 1e-9", "g = 1e6", "M = 1e300", "R = 1e-300", "fm = 1e9", "M = nan", "M = true"])
def test_sil_refuses_an_extreme_robot_table_before_running(tmp_path, capsys, line):
    scenario = tmp_path / "probe.toml"
    scenario.write_text(f'name = "probe"\nduration_s = 5.0\n[robot]\n{line}\n')
    key = line.split(" ")[0]
    error = _one_error_line(_in_process(capsys, "sil", str(scenario), "--out", str(tmp_path / "probe.mcap")))
    assert f"[robot]: {key}" in error and "expected" in error
    assert not (tmp_path / "probe.mcap").exists()


def test_out_of_range_message_names_the_value_and_the_range(tmp_path):
    params = tmp_path / "robot.toml"
    params.write_text("[robot]\nKt = 1e9\n")
    error = _one_error_line(_nxtway("gains", "--params", str(params)))
    assert "Kt: expected a value in 0.001..10 N m/A (DC motor torque constant), got 1000000000.0" in error


def test_gains_refuses_a_binary_parameters_file(tmp_path):
    params = tmp_path / "robot.toml"
    params.write_bytes(bytes(range(256)))
    error = _one_error_line(_nxtway("gains", "--params", str(params)))
    assert "robot.toml" in error and "UnicodeDecodeError" not in error


def test_a_huge_state_ends_the_step_with_plant_diverged():
    plant = Plant()
    plant.set_state(psi_dot_rad_s=1e300)
    with pytest.raises(PlantDiverged, match=r"diverged at t = 0\.004 s: psi_dot_rad_s"):
        plant.step(0, 0)
    assert PlantDiverged.exit_code == 3


@pytest.mark.parametrize("state", [{"theta_dot_rad_s": math.nan}, {"phi_dot_rad_s": math.inf}, {"psi_dot_rad_s": 2e5}])
def test_a_non_finite_or_absurd_state_is_caught(state):
    plant = Plant()
    plant.set_state(**state)
    with pytest.raises(PlantDiverged):
        plant.step(0, 0)


def test_an_ordinary_run_never_trips_the_divergence_check():
    plant = Plant(fall_angle_rad=math.inf)
    plant.set_state(psi_rad=0.5, theta_dot_rad_s=20.0, phi_dot_rad_s=20.0)
    for k in range(2500):
        plant.step(100 if k % 50 < 25 else -100, -100)


def test_in_range_parameters_that_diverge_end_sil_with_exit_3_and_a_finished_log(tmp_path):
    stiff = {"Kt": 10.0, "Kb": 10.0, "Rm": 0.01}  # every value in its range; too stiff for the 4 ms RK4 steps
    RobotParams.from_mapping(stiff)
    scenario = tmp_path / "stiff.toml"
    scenario.write_text('name = "stiff"\nduration_s = 8.0\n[robot]\n' + "".join(f"{k} = {v}\n" for k, v in stiff.items()))
    log = tmp_path / "stiff.mcap"
    error = _one_error_line(_nxtway("sil", str(scenario), "--out", str(log)), code=3)
    assert "the plant diverged at t = " in error
    summary = summarize(log)
    assert summary["finished"] and summary["problems"] == []
    assert summary["aborted"].startswith("PlantDiverged: the plant diverged")
    assert summary["passed"] is None
    assert summary["ticks"] > 1000


@pytest.mark.parametrize("where", ["folder", "file/report.xml", "scenario"])
def test_a_junit_path_that_cannot_be_written_is_refused_before_any_run(tmp_path, capsys, where):
    scenario = tmp_path / "short.toml"
    scenario.write_text('name = "short"\nduration_s = 0.5\n')
    (tmp_path / "folder").mkdir()
    (tmp_path / "file").write_text("x")
    junit = {"folder": tmp_path / "folder", "file/report.xml": tmp_path / "file" / "report.xml", "scenario": scenario}[where]
    log = tmp_path / "run.mcap"
    error = _one_error_line(_in_process(capsys, "sil", str(scenario), "--out", str(log), "--junit", str(junit)))
    assert f"--junit {junit}" in error
    assert not log.exists()
    assert scenario.read_text().startswith('name = "short"')


def test_a_junit_report_in_a_missing_folder_is_written_there(tmp_path, capsys):
    scenario = tmp_path / "short.toml"
    scenario.write_text('name = "short"\nduration_s = 0.5\n')
    junit = tmp_path / "new" / "sub" / "report.xml"
    _in_process(capsys, "sil", str(scenario), "--out", str(tmp_path / "run.mcap"), "--junit", str(junit))
    assert junit.read_text().startswith("<?xml") and 'name="short"' in junit.read_text()
