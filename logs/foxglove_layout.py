"""The Foxglove layout shipped in docs/foxglove/nxtway-layout.json, built with the SDK's layout types.

One layout for a live run and for a log file: the robot in 3D, its pitch,
wheels, PWM (with the saturation limits as the plot's bounds), battery, gyro
offset, modes and faults, and a raw message panel. The topic and field names
come from logs.schemas and the record classes, so a renamed field breaks the
test that checks this file instead of an empty plot on the bench.

    python3 -m logs.foxglove_layout        # rewrites docs/foxglove/nxtway-layout.json
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from core.records import Mode
from firmware_py.core import PWM_MAX_Q16
from logs.schemas import FAULT_TOPIC, INPUT_TOPIC, OUTPUT_TOPIC, SCENE_TOPIC, TF_TOPIC, TRUTH_TOPIC

LAYOUT_PATH = Path(__file__).resolve().parent.parent / "docs" / "foxglove" / "nxtway-layout.json"
PWM_LIMIT_PCT = PWM_MAX_Q16 >> 16
_OUT, _IN, _TRUTH = OUTPUT_TOPIC, INPUT_TOPIC, TRUTH_TOPIC
_WINDOW_S = 20.0  # the plots' sliding window: a few pushes and a turn


def _plot(fl: Any, title: str, series: list[tuple[str, str]], y_label: str, secondary: tuple[str, list[tuple[str, str]]] | None = None,
          y_range: tuple[float, float] | None = None) -> Any:
    paths = [fl.PlotSeries(value=value, label=label, timestamp_method="receiveTime") for value, label in series]
    axes = None
    if secondary is not None:
        axis_label, right = secondary
        axes = [fl.PlotSecondaryAxis(id="right", label=axis_label)]
        paths += [fl.PlotSeries(value=value, label=label, timestamp_method="receiveTime", y_axis_id="right", line_style="dashed")
                  for value, label in right]
    lo, hi = y_range if y_range is not None else (None, None)
    config = fl.PlotConfig(paths=paths, show_legend=True, legend_display="top", y_axis_label=y_label, is_synced=True,
                           time_window_mode="sliding", following_view_width=_WINDOW_S, min_y_value=lo, max_y_value=hi, secondary_axes=axes)
    return fl.PlotPanel(title=title, config=config)


def build_layout() -> Any:
    """The layout as a foxglove.layouts.Layout."""
    import foxglove.layouts as fl

    pwm_span = PWM_LIMIT_PCT * 1.2
    plots = [
        _plot(fl, "Pitch", [(f"{_OUT}.phys.psi", "psi estimate (firmware)"), (f"{_TRUTH}.psi_rad", "psi true (plant)")], "rad"),
        _plot(fl, "Wheels", [(f"{_OUT}.phys.theta", "wheel angle estimate"), (f"{_TRUTH}.theta_rad", "wheel angle true")], "rad",
              secondary=("rad/s", [(f"{_OUT}.phys.theta_dot", "wheel speed estimate"), (f"{_TRUTH}.theta_dot_rad_s", "wheel speed true")])),
        _plot(fl, f"PWM (saturates at +/-{PWM_LIMIT_PCT} %: the plot's bounds are 1.2x that)",
              [(f"{_OUT}.actuator.pwm_l", "PWM left"), (f"{_OUT}.actuator.pwm_r", "PWM right"),
               (f"{_OUT}.phys.u", "balance demand before saturation")],
              "% duty", y_range=(-pwm_span, pwm_span)),
        _plot(fl, "Battery", [(f"{_IN}.sensor.battery_mv", "reading"), (f"{_OUT}.phys.battery_mv", "filtered (PWM compensation)")], "mV",
              secondary=("V", [(f"{_TRUTH}.battery_v", "true terminal voltage")])),
        _plot(fl, "Gyro offset", [(f"{_OUT}.phys.gyro_offset", "offset estimate"), (f"{_TRUTH}.gyro_offset_counts", "true offset with drift")],
              "ADC counts"),
    ]
    modes = fl.StateTransitionsDiscreteCustomStates(states=[fl.StateTransitionsDiscreteCustomState(value=str(m.value), label=m.name) for m in Mode])
    states = fl.StateTransitionsPanel(title="Mode and faults", config=fl.StateTransitionsConfig(paths=[
        fl.StateTransitionsSeries(value=f"{_OUT}.actuator.mode", label="mode", timestamp_method="receiveTime", custom_states=modes),
        fl.StateTransitionsSeries(value=f"{_IN}.sensor.status", label="device status bits", timestamp_method="receiveTime"),
        fl.StateTransitionsSeries(value=f"{FAULT_TOPIC}.code", label="fault code", timestamp_method="receiveTime"),
    ], is_synced=True, show_legend=True, time_window_mode="sliding"))
    robot = fl.ThreeDeePanel(title="Robot (plant truth)", config=fl.ThreeDeeConfig(
        follow_tf="axle", follow_mode="follow-position", topics={SCENE_TOPIC: {"visible": True}, TF_TOPIC: {"visible": True}},
        camera_state=fl.ThreeDeeCameraState(distance=0.8, phi=60.0, theta_offset=45.0, perspective=True)))
    raw = fl.RawMessagesPanel(title="Firmware output", config=fl.RawMessagesConfig(topic_path=_OUT))
    faults = fl.TablePanel(title="Faults", config=fl.TableConfig(topic_path=FAULT_TOPIC))
    left = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=3, content=robot), fl.SplitItem(proportion=2, content=states),
        fl.SplitItem(proportion=1, content=faults), fl.SplitItem(proportion=3, content=raw)])
    right = fl.SplitContainer(direction="column", items=[fl.SplitItem(content=p) for p in plots])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[fl.SplitItem(proportion=2, content=left),
                                                                       fl.SplitItem(proportion=3, content=right)]))


def layout_json() -> str:
    """The layout file's text: the SDK's JSON, indented for review, with a final newline."""
    return json.dumps(json.loads(build_layout().to_json()), indent=2) + "\n"


def message_paths(layout: Any) -> list[str]:
    """Every message path ("/topic.field.field") and topic a layout document (parsed JSON) names: the values the test checks."""
    found: list[str] = []
    if isinstance(layout, dict):
        for key, value in layout.items():
            if key in ("value", "topicPath") and isinstance(value, str) and value.startswith("/"):
                found.append(value)
            elif key == "topics" and isinstance(value, dict):
                found += list(value)
            else:
                found += message_paths(value)
    elif isinstance(layout, list):
        for item in layout:
            found += message_paths(item)
    return found


def main() -> int:
    """Write the layout file."""
    try:
        text = layout_json()
    except ImportError:
        print("python3 -m logs.foxglove_layout needs foxglove-sdk: pip install '.[live]'", file=sys.stderr)
        return 2
    LAYOUT_PATH.parent.mkdir(parents=True, exist_ok=True)
    LAYOUT_PATH.write_text(text)
    print(f"wrote {LAYOUT_PATH}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
