"""nxtway plot: a PNG with the expected panels from a SIL log; the envelope decimation keeps extremes in flat memory."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from core.errors import NxtwayError
from logs.plot import Envelope, plot_log
from logs.recorder import Recorder
from nxtway.cli import main
from sim.scenario import load_scenario
from sim.sil import run_scenario

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parents[1]


def test_envelope_keeps_min_and_max_in_bounded_memory():
    rng = np.random.default_rng(5)
    values = rng.normal(size=100_000)
    values[71_234] = 50.0
    values[12_345] = -40.0
    env = Envelope(max_bins=1000)
    for i, v in enumerate(values):
        env.add(i * 0.004, float(v))
    assert len(env.t) <= 1000 and env.width == 128
    assert max(env.hi) == 50.0 and min(env.lo) == -40.0
    assert env.t == sorted(env.t) and env.t[0] == 0.0
    xs, ys = env.xy()
    assert len(xs) == len(ys) == 2 * len(env.t)


def test_envelope_is_exact_when_short():
    env = Envelope(max_bins=10)
    for i in range(10):
        env.add(float(i), float(i * i))
    assert env.xy() == ([float(i) for i in range(10)], [float(i * i) for i in range(10)])


def test_plot_of_a_sil_run(tmp_path, capsys):
    log = tmp_path / "push.mcap"
    run_scenario(load_scenario(ROOT / "scenarios/push_recover.toml").with_run_overrides(8.0, None), log)
    assert main(["plot", str(log)]) == 0
    png = log.with_suffix(".png")
    assert capsys.readouterr().out.strip() == f"wrote {png}"
    import matplotlib.image as mpimg

    img = mpimg.imread(png)
    assert img.shape[0] == 1300 and img.shape[1] == 1200
    assert float(img[..., :3].std()) > 0.05  # not a blank canvas
    out, problems = plot_log(log, tmp_path / "other.png")
    assert out == tmp_path / "other.png" and out.exists() and problems == []


def test_plot_series_are_the_logged_estimates_truth_outputs_and_modes(tmp_path):
    """What the panels draw: firmware estimate and plant truth of pitch, PWM, battery, gyro offset; the mode timeline."""
    from core.records import Mode
    from logs.plot import collect
    from logs.reader import LogReader

    log = tmp_path / "push.mcap"
    result = run_scenario(load_scenario(ROOT / "scenarios/push_recover.toml").with_run_overrides(8.0, None), log)
    with LogReader(log) as reader:
        data = collect(reader)
    s = data["series"]
    assert all(s[name] for name in s), [name for name in s if not s[name]]
    assert len(s["psi_est"].t) == result.ticks and s["psi_est"].width == 1  # 2000 ticks: no decimation yet
    assert min(s["psi_true"].lo) < -5.0 and max(s["psi_true"].hi) < 5.0  # the push tips the robot back by about 11 deg
    assert abs(min(s["psi_est"].lo) - min(s["psi_true"].lo)) < 1.0  # the push, seen by the firmware and by the plant
    assert -100 <= min(s["pwm_l"].lo) and max(s["pwm_r"].hi) <= 100 and max(s["pwm_l"].hi) > 20
    assert 7.0 < min(s["battery_true"].lo) <= max(s["battery_raw"].hi) < 9.0
    assert abs(s["offset_est"].lo[-1] - s["offset_true"].lo[-1]) < 5.0
    assert [m for _, m in data["modes"]][:2] == [Mode.CALIBRATING, Mode.BALANCING]
    assert data["events"] and data["events"][0][1].startswith("calibrated")
    assert data["end_s"] == s["psi_est"].t[-1]


def test_plot_of_a_log_without_ticks_is_a_clear_error(tmp_path):
    log = tmp_path / "bare.mcap"
    Recorder(log, {"nxtway.run": {"kind": "sil"}}).close()
    with pytest.raises(NxtwayError, match="nothing to plot: no /firmware/output message"):
        plot_log(log, tmp_path / "x.png")


def test_plot_to_an_unwritable_place_is_a_clear_error(tmp_path):
    log = tmp_path / "run.mcap"
    run_scenario(load_scenario(ROOT / "scenarios/spin_360.toml").with_run_overrides(2.0, None), log)
    (tmp_path / "file").write_text("x")
    with pytest.raises(NxtwayError, match="cannot write"):
        plot_log(log, tmp_path / "file" / "x.png")


@pytest.mark.parametrize("name", ["x.xyz", "x.mcap", "x.png.bak"])
def test_an_unsupported_extension_is_refused_before_the_log_is_read(tmp_path, capsys, name):
    assert main(["plot", str(tmp_path / "no-such-log.mcap"), "-o", str(tmp_path / name)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot write a ." in err and ".png, .svg, .pdf, .jpg, .jpeg" in err
    assert not (tmp_path / name).exists()


def test_a_name_without_extension_gets_png_and_the_real_path_is_reported(tmp_path, capsys):
    log = tmp_path / "run.mcap"
    run_scenario(load_scenario(ROOT / "scenarios/spin_360.toml").with_run_overrides(2.0, None), log)
    capsys.readouterr()
    assert main(["plot", str(log), "-o", str(tmp_path / "p")]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {tmp_path / 'p.png'}"
    assert (tmp_path / "p.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not (tmp_path / "p").exists()
    out, _problems = plot_log(log, tmp_path / "new" / "folder" / "f.svg")
    assert out == tmp_path / "new" / "folder" / "f.svg" and b"<svg" in out.read_bytes()[:400]
    (tmp_path / "adir").mkdir()
    with pytest.raises(NxtwayError, match="adir: it is a directory"):
        plot_log(log, tmp_path / "adir")


@pytest.mark.parametrize("topic, change", [("/firmware/output", "pwm_l"), ("/firmware/mode", "list")])
def test_messages_of_another_shape_are_left_out_with_a_warning(tmp_path, capsys, topic, change):
    """Issue 32, probe M4: an output with pwm_l "x", or a mode event that is a list, is not plotted and is said, not a traceback."""
    import orjson
    from test_replay import _rewrite

    src, dst = tmp_path / "run.mcap", tmp_path / "odd.mcap"
    run_scenario(load_scenario(ROOT / "scenarios" / "push_recover.toml").with_run_overrides(3.0, None), src)

    def odd(t: str, data: bytes) -> bytes:
        if t != topic:
            return data
        if change == "list":
            return b"[1]"
        msg = orjson.loads(data)
        if msg["tick"] % 100 == 0:
            msg["actuator"]["pwm_l"] = "x"
        return orjson.dumps(msg)

    _rewrite(src, dst, change_message=odd)
    assert main(["plot", str(dst), "-o", str(tmp_path / "odd.png")]) == 0
    out, err = capsys.readouterr()
    assert (tmp_path / "odd.png").is_file() and f"message(s) on {topic} are not of the shape nxtway writes" in err, err
