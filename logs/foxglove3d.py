"""Messages for Foxglove's 3D panel: the robot's frames from the plant truth, and a body/wheel scene.

Frames: world -> axle (position on the floor, yaw), axle -> body (pitch),
axle -> wheel_l / wheel_r (wheel angles). The scene attaches a box to
"body" and two cylinders to the wheels, so the robot can be watched moving.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import orjson

from core.records import Record

FRAMES_SCHEMA_NAME = "foxglove.FrameTransforms"
SCENE_SCHEMA_NAME = "foxglove.SceneUpdate"
TRUTH_FIELDS = ("psi_rad", "theta_rad", "phi_rad", "x_m", "y_m")  # what the frames need from a truth record

_DEFAULT_SIZE_M = {"R": 0.04, "W": 0.14, "H": 0.144, "D": 0.04}

_TIME = {"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}},
         "required": ["sec", "nsec"]}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}, "required": list("xyz")}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}, "required": list("xyzw")}
_COLOR = {"type": "object", "properties": {k: {"type": "number", "minimum": 0, "maximum": 1} for k in "rgba"}, "required": list("rgba")}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}, "required": ["position", "orientation"]}


def frames_schema() -> dict[str, Any]:
    """JSON Schema of foxglove.FrameTransforms (the fields Foxglove defines for it)."""
    transform = {
        "type": "object",
        "description": "A transform between two reference frames in 3D space",
        "properties": {
            "timestamp": {**_TIME, "description": "Timestamp of transform"},
            "parent_frame_id": {"type": "string", "description": "Name of the parent frame"},
            "child_frame_id": {"type": "string", "description": "Name of the child frame"},
            "translation": {**_VEC3, "description": "Translation component of the transform [m]"},
            "rotation": {**_QUAT, "description": "Rotation component of the transform"},
        },
        "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"],
    }
    return {"title": FRAMES_SCHEMA_NAME, "description": "An array of FrameTransform messages", "type": "object",
            "properties": {"transforms": {"type": "array", "items": transform, "description": "Array of transforms"}}, "required": ["transforms"]}


def scene_schema() -> dict[str, Any]:
    """JSON Schema of foxglove.SceneUpdate, restricted to the primitives used here (cubes, cylinders)."""
    cube = {"type": "object", "properties": {"pose": _POSE, "size": _VEC3, "color": _COLOR}, "required": ["pose", "size", "color"]}
    cylinder = {"type": "object",
                "properties": {"pose": _POSE, "size": _VEC3, "bottom_scale": {"type": "number"}, "top_scale": {"type": "number"}, "color": _COLOR},
                "required": ["pose", "size", "bottom_scale", "top_scale", "color"]}
    entity = {"type": "object", "properties": {
        "timestamp": _TIME, "frame_id": {"type": "string"}, "id": {"type": "string"}, "lifetime": _TIME, "frame_locked": {"type": "boolean"},
        "metadata": {"type": "array"}, "arrows": {"type": "array"}, "cubes": {"type": "array", "items": cube}, "spheres": {"type": "array"},
        "cylinders": {"type": "array", "items": cylinder}, "lines": {"type": "array"}, "triangles": {"type": "array"}, "texts": {"type": "array"},
        "models": {"type": "array"}}, "required": ["timestamp", "frame_id", "id", "lifetime", "frame_locked"]}
    return {"title": SCENE_SCHEMA_NAME, "description": "An update to the entities displayed in a 3D scene", "type": "object",
            "properties": {"deletions": {"type": "array"}, "entities": {"type": "array", "items": entity}}, "required": ["deletions", "entities"]}


def robot_size_m(robot_params: Mapping[str, Any] | None) -> dict[str, float]:
    """Wheel radius R, body width W, height H and depth D [m], from the logged robot parameters where given."""
    out = dict(_DEFAULT_SIZE_M)
    for key in out:
        value = (robot_params or {}).get(key)
        if isinstance(value, (int, float)) and not isinstance(value, bool) and value > 0:
            out[key] = float(value)
    return out


def _stamp(time_ns: int) -> dict[str, int]:
    return {"sec": time_ns // 1_000_000_000, "nsec": time_ns % 1_000_000_000}


def _about_y(angle_rad: float) -> dict[str, float]:
    return {"x": 0.0, "y": math.sin(angle_rad / 2), "z": 0.0, "w": math.cos(angle_rad / 2)}


class FrameEncoder:
    """Builds the frame and scene messages for one robot size."""

    def __init__(self, size_m: Mapping[str, float]) -> None:
        self.size_m = dict(size_m)
        self._half_track_rad = self.size_m["W"] / (2 * self.size_m["R"])

    def frames(self, truth: Record, time_ns: int) -> bytes:
        """JSON bytes of a foxglove.FrameTransforms message for a truth record with TRUTH_FIELDS."""
        stamp = _stamp(time_ns)
        r, w = self.size_m["R"], self.size_m["W"]
        phi, theta = float(truth.phi_rad), float(truth.theta_rad)
        zero = {"x": 0.0, "y": 0.0, "z": 0.0}
        transforms = [
            {"timestamp": stamp, "parent_frame_id": "world", "child_frame_id": "axle",
             "translation": {"x": float(truth.x_m), "y": float(truth.y_m), "z": r},
             "rotation": {"x": 0.0, "y": 0.0, "z": math.sin(phi / 2), "w": math.cos(phi / 2)}},
            {"timestamp": stamp, "parent_frame_id": "axle", "child_frame_id": "body", "translation": zero,
             "rotation": _about_y(float(truth.psi_rad))},
            {"timestamp": stamp, "parent_frame_id": "axle", "child_frame_id": "wheel_l", "translation": {"x": 0.0, "y": w / 2, "z": 0.0},
             "rotation": _about_y(theta - self._half_track_rad * phi)},
            {"timestamp": stamp, "parent_frame_id": "axle", "child_frame_id": "wheel_r", "translation": {"x": 0.0, "y": -w / 2, "z": 0.0},
             "rotation": _about_y(theta + self._half_track_rad * phi)},
        ]
        return orjson.dumps({"transforms": transforms})

    def scene(self, time_ns: int) -> bytes:
        """JSON bytes of a foxglove.SceneUpdate drawing the body (box) and the wheels (cylinders)."""
        s = self.size_m
        stamp = _stamp(time_ns)
        ident = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
        axis_y = {"x": math.sqrt(0.5), "y": 0.0, "z": 0.0, "w": math.sqrt(0.5)}  # cylinder axis (z) turned onto y

        def entity(frame: str, cubes: list, cylinders: list) -> dict:
            """One scene entity locked to `frame`."""
            return {"timestamp": stamp, "frame_id": frame, "id": f"nxtway/{frame}", "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": True,
                    "metadata": [], "arrows": [], "cubes": cubes, "spheres": [], "cylinders": cylinders, "lines": [], "triangles": [],
                    "texts": [], "models": []}

        body = {"pose": {"position": {"x": 0.0, "y": 0.0, "z": s["H"] / 2}, "orientation": ident},
                "size": {"x": s["D"], "y": s["W"] * 0.8, "z": s["H"]}, "color": {"r": 0.9, "g": 0.55, "b": 0.1, "a": 0.9}}
        entities = [entity("body", [body], [])]
        for frame in ("wheel_l", "wheel_r"):
            wheel = {"pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": axis_y},
                     "size": {"x": 2 * s["R"], "y": 2 * s["R"], "z": 0.02},
                     "bottom_scale": 1.0, "top_scale": 1.0, "color": {"r": 0.15, "g": 0.15, "b": 0.15, "a": 1.0}}
            spoke = {"pose": {"position": {"x": 0.0, "y": 0.0, "z": s["R"] / 2}, "orientation": ident}, "size": {"x": 0.006, "y": 0.022, "z": s["R"]},
                     "color": {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0}}
            entities.append(entity(frame, [spoke], [wheel]))
        return orjson.dumps({"deletions": [], "entities": entities})
