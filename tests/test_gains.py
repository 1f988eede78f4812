"""The LQR servo design of facts section 2 and the `nxtway gains` command."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import scipy.linalg

from core.errors import ConfigError
from nxtway.cli import main
from plant.gains import Q_DIAG, R_WEIGHT, augmented, design_servo_gains
from plant.linear import state_space
from plant.params import RobotParams

PUBLISHED_K_F = (-0.870303, -31.9978, -1.1566, -2.78873)
PUBLISHED_K_I = -0.44721


def test_open_loop_upright_has_exactly_one_unstable_real_pole():
    design = design_servo_gains()
    unstable = [z for z in design.poles_open if z.real > 1e-9]
    assert len(unstable) == 1
    assert unstable[0].imag == 0.0
    assert unstable[0].real > 1.0
    assert len(design.poles_open) == 4
    assert np.allclose(sorted(np.linalg.eigvals(state_space()[0]).real), sorted(z.real for z in design.poles_open))


@pytest.mark.parametrize("params", [RobotParams(), RobotParams.from_mapping({"M": 0.8, "L": 0.1, "fw": 0.005})])
def test_closed_loop_with_designed_gains_is_stable(params):
    design = design_servo_gains(params)
    assert len(design.poles_closed) == 5
    assert max(z.real for z in design.poles_closed) < -0.1
    A_bar, B_bar = augmented(params)
    K = np.array([list(design.k_f) + [design.k_i]] * 2)
    assert max(np.linalg.eigvals(A_bar - B_bar @ K).real) < -0.1


def test_gains_solve_the_riccati_equation_and_both_rows_are_equal():
    A_bar, B_bar = augmented()
    Q, R = np.diag(Q_DIAG), R_WEIGHT * np.eye(2)
    P = scipy.linalg.solve_continuous_are(A_bar, B_bar, Q, R)
    K = np.linalg.solve(R, B_bar.T @ P)
    np.testing.assert_allclose(K[0], K[1], rtol=1e-9)
    design = design_servo_gains()
    np.testing.assert_allclose(list(design.k_f) + [design.k_i], K[0], rtol=1e-12)
    residual = A_bar.T @ P + P @ A_bar - P @ B_bar @ np.linalg.solve(R, B_bar.T) @ P + Q
    assert np.abs(residual).max() < 1e-6 * np.abs(Q).max()


def test_gains_have_the_published_sign_convention_and_magnitude():
    """u = K_F (ref - x) + K_I e with e the integral of (theta_ref - theta) is u = -K x_bar, same signs."""
    design = design_servo_gains()
    for ours, published in zip(design.k_f, PUBLISHED_K_F):
        assert math.copysign(1.0, ours) == math.copysign(1.0, published)
        assert abs(ours - published) < 0.25 * abs(published)
    # for this integral-of-position servo the LQR integral gain is sqrt(q_i / (2 r)) (two equal motors)
    assert design.k_i == pytest.approx(-math.sqrt(Q_DIAG[4] / (2 * R_WEIGHT)), rel=1e-9)
    assert design.k_i == pytest.approx(PUBLISHED_K_I, abs=1e-5)


def test_heavier_payload_changes_the_design():
    base = design_servo_gains()
    payload = design_servo_gains(RobotParams.from_mapping({"M": 0.9, "L": 0.11}))
    assert abs(payload.k_f[1]) > abs(base.k_f[1])
    assert max(z.real for z in payload.poles_open) < max(z.real for z in base.poles_open)


def test_gains_json_output_shape(capsys):
    assert main(["gains", "--json"]) == 0
    out = capsys.readouterr().out
    data = json.loads(out)
    assert set(data) == {"k_f", "k_i", "poles_closed", "poles_open"}
    assert len(data["k_f"]) == 4 and all(isinstance(k, float) for k in data["k_f"])
    assert isinstance(data["k_i"], float)
    assert len(data["poles_closed"]) == 5 and len(data["poles_open"]) == 4
    for pole in data["poles_closed"] + data["poles_open"]:
        assert len(pole) == 2 and all(isinstance(v, float) for v in pole)
    design = design_servo_gains()
    assert data["k_f"] == list(design.k_f)
    assert [complex(*p) for p in data["poles_closed"]] == design.poles_closed
    assert len(out.strip().splitlines()) == 1


def test_gains_text_and_params_file_via_console_script(tmp_path):
    table = tmp_path / "payload.toml"
    table.write_text("[robot]\nM = 0.9\nL = 0.11\n")
    done = subprocess.run([sys.executable, "-m", "nxtway.cli", "gains", "--params", str(table), "--json"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    expected = design_servo_gains(RobotParams.from_mapping({"M": 0.9, "L": 0.11}))
    assert json.loads(done.stdout)["k_f"] == list(expected.k_f)
    text = subprocess.run([sys.executable, "-m", "nxtway.cli", "gains"], capture_output=True, text=True, timeout=60)
    assert text.returncode == 0
    assert "k_f" in text.stdout and "k_i: -0.447214" in text.stdout and "closed-loop poles" in text.stdout


def test_gains_bad_params_file_is_one_line_error(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[robot]\nM = -0.6\n")
    done = subprocess.run([sys.executable, "-m", "nxtway.cli", "gains", "--params", str(bad)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert done.stdout == ""
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1
    assert "bad.toml [robot]: M: expected a value in 0.001..100 kg" in lines[0]


def test_an_unstable_design_is_an_error_naming_the_poles():
    """Kt = 1e9 (outside the parameter ranges, so only reachable by building RobotParams directly) once printed poles
    +2.11, +8.83 and exit 0. The model is so ill-conditioned there that the poles' values are LAPACK's rounding
    (+2.48 and +21.7 with another build), so the message is checked against this machine's own closed loop."""
    params = RobotParams(Kt=1e9)
    with pytest.raises(ConfigError) as info:
        design_servo_gains(params)
    text = str(info.value)
    A, B = augmented(params)
    R = R_WEIGHT * np.eye(2)
    K = np.linalg.solve(R, B.T @ scipy.linalg.solve_continuous_are(A, B, np.diag(Q_DIAG), R))
    unstable = sorted(z.real for z in np.linalg.eigvals(A - B @ K) if z.real >= 0)
    assert unstable and all(z.imag == 0 for z in np.linalg.eigvals(A - B @ K) if z.real >= 0)
    assert text.startswith("robot parameters: the LQR design is not stable: closed-loop pole(s) "
                           + ", ".join(f"{z:.6g}" for z in unstable) + " not in the left half-plane")
    assert "\n" not in text
