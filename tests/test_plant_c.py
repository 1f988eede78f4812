"""plant.cbody: the single-run plant's RK4 in C gives plant/body.py's Python loop's bits, and its selector says what it does."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from core.errors import NxtwayError
from plant import body as body_module
from plant import cbody

pytestmark = pytest.mark.twins

STATE = ("theta_rad", "psi_rad", "theta_dot_rad_s", "psi_dot_rad_s", "phi_rad", "phi_dot_rad_s", "x_m", "y_m")


def _body(monkeypatch, choice: str) -> body_module.Body:
    monkeypatch.setenv(cbody.ENV, choice)
    return body_module.Body()


def test_the_c_and_python_integrations_agree_to_the_bit(monkeypatch):
    c, py = _body(monkeypatch, "c"), _body(monkeypatch, "python")
    assert c._c_integrate is not None and py._c_integrate is None
    rng = np.random.default_rng(11)
    cases = 3000
    fast = 0
    for _ in range(cases):
        state = dict(theta_rad=rng.uniform(-50, 50), psi_rad=rng.uniform(-0.9, 0.9), theta_dot_rad_s=rng.uniform(-20, 20),
                     psi_dot_rad_s=rng.uniform(-12, 12), phi_rad=rng.uniform(-300, 300), phi_dot_rad_s=rng.uniform(-12, 12))
        if rng.random() < 0.02:
            state["psi_dot_rad_s"] = float(rng.choice([np.nan, np.inf, 1e300]))
        slope = 0.0 if rng.random() < 0.5 else rng.uniform(-0.3, 0.3)
        torque, force = (0.0, 0.0) if rng.random() < 0.5 else (rng.uniform(-1, 1), rng.uniform(-5, 5))
        x, y, v_l, v_r = rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-8, 8), rng.uniform(-8, 8)
        fast += not (abs(state["psi_dot_rad_s"]) < body_module.FAST_RATE_RAD_S and abs(state["phi_dot_rad_s"]) < body_module.FAST_RATE_RAD_S)
        for b in (c, py):
            b.set_state(**state)
            b.x_m, b.y_m = float(x), float(y)
            b.set_slope(slope)
            b.set_external(torque, force)
            with np.errstate(all="ignore"):
                b.integrate(float(v_l), float(v_r))
        got = np.array([getattr(c, n) for n in STATE]).view(np.int64)
        want = np.array([getattr(py, n) for n in STATE]).view(np.int64)
        assert (got == want).all(), (state, slope, torque, force, v_l, v_r)
    assert 0.1 * cases < fast < 0.9 * cases  # both sub-step counts were exercised


def test_a_balancing_run_is_the_same_with_either_plant(tmp_path):
    """The built-in scenario (nxtway sil --json) gives the same figures with NXTWAY_PLANT=c and =python."""
    results = []
    for choice in ("c", "python"):
        proc = subprocess.run([sys.executable, "-m", "nxtway.cli", "sil", "--json", "--out", str(tmp_path / f"{choice}.mcap")],
                              capture_output=True, text=True, timeout=300, env={**os.environ, cbody.ENV: choice})
        assert proc.returncode == 0, proc.stderr
        result = json.loads(proc.stdout)
        for varies in ("wall_time_s", "realtime_factor", "log"):
            result.pop(varies)
        results.append(result)
    assert results[0] == results[1] and results[0]["passed"] and results[0]["distance_m"] > 0.3


def test_a_bad_selector_value_is_a_clear_error(monkeypatch):
    monkeypatch.setenv(cbody.ENV, "fortran")
    with pytest.raises(NxtwayError, match=r"NXTWAY_PLANT='fortran': expected c, python or auto"):
        cbody.selected()


def test_without_a_build_auto_falls_back_with_one_line_and_c_is_an_error(monkeypatch, capsys):
    def no_compiler():
        raise cbody.PlantBuildError("compiling plant/csrc/nx_body.c failed: no gcc")

    monkeypatch.setattr(cbody, "load", no_compiler)
    cbody.selector().clear()
    try:
        monkeypatch.setenv(cbody.ENV, "auto")
        assert cbody.selected() is None and cbody.selected() is None
        assert capsys.readouterr().err == "nxtway: plant: C plant unavailable, using Python (compiling plant/csrc/nx_body.c failed: no gcc)\n"
        monkeypatch.setenv(cbody.ENV, "c")
        with pytest.raises(NxtwayError, match=r"NXTWAY_PLANT=c but the C plant cannot be used: compiling .* no gcc"):
            cbody.selected()
    finally:
        cbody.selector().clear()
