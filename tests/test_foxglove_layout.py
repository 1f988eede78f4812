"""The shipped Foxglove layout: generated from the code, parseable, and every topic and field it plots is one the runs publish."""

from __future__ import annotations

import json

import pytest

from logs.foxglove_layout import LAYOUT_PATH, message_paths
from logs.reader import LogReader
from logs.schemas import TF_TOPIC
from sim.scenario import default_scenario
from sim.sil import run_scenario


@pytest.fixture(scope="module")
def sil_log(tmp_path_factory):
    """A short SIL run's log: the topics and schemas a run publishes, live or in the file."""
    path = tmp_path_factory.mktemp("layout") / "run.mcap"
    run_scenario(default_scenario().with_run_overrides(1.2), path)
    return path


def _resolve(schema: dict, fields: list[str], path: str) -> None:
    node = schema
    for name in fields:
        props = node.get("properties", {})
        assert name in props, f"{path}: no field {name!r} (there are {sorted(props)})"
        node = props[name]
    assert fields == [] or "type" in node or "properties" in node, f"{path}: {fields[-1]!r} is not a value"


def test_the_layout_file_is_the_generated_one():
    pytest.importorskip("foxglove.layouts")
    from logs.foxglove_layout import layout_json

    assert LAYOUT_PATH.read_text() == layout_json(), "docs/foxglove/nxtway-layout.json is stale: python3 -m logs.foxglove_layout"


def test_every_topic_and_field_in_the_layout_is_published(sil_log):
    layout = json.loads(LAYOUT_PATH.read_text())
    paths = message_paths(layout)
    with LogReader(sil_log) as reader:
        schemas = {c.topic: json.loads(reader.schemas[c.schema_id][2]) for c in reader.channels.values()}
    assert len(paths) >= 20
    for path in paths:
        topic = max((t for t in schemas if path == t or path.startswith(t + ".")), key=len, default=None)
        assert topic is not None, f"the layout names {path!r}, which no run publishes (topics: {sorted(schemas)})"
        fields = path[len(topic) + 1:].split(".") if path != topic else []
        _resolve(schemas[topic], fields, path)
    plotted = {p.split(".")[0] for p in paths}
    assert {"/firmware/output", "/firmware/input", "/plant/truth", "/robot/scene", "/tf", "/faults"} <= plotted


def test_the_3d_panel_follows_a_frame_the_run_publishes(sil_log):
    def follow(node):
        if isinstance(node, dict):
            if "followTf" in node:
                yield node["followTf"]
            for value in node.values():
                yield from follow(value)
        elif isinstance(node, list):
            for item in node:
                yield from follow(item)

    frames = set(follow(json.loads(LAYOUT_PATH.read_text())))
    with LogReader(sil_log) as reader:
        children = {t["child_frame_id"] for m in reader.messages([TF_TOPIC]) for t in m.data["transforms"]}
    assert frames and frames <= children
