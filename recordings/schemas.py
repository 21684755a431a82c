"""Message schemas of a cm4rasse recording (JSON Schema; messages are JSON-encoded).

Foxglove's well-known schemas are used where one exists — ``foxglove.FrameTransform``,
``foxglove.CompressedImage``, ``foxglove.ImageAnnotations`` (the attention box),
``foxglove.Log`` — so that a file opens in Foxglove with transforms, images, boxes and logs
without conversion; the project's own messages (wrench, joint state, skill-graph events,
controller setpoints, residual actions, scalars) are plain JSON objects that Foxglove plots.
"""

from __future__ import annotations

from typing import Any

_TIME = {
    "type": "object",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0},
    },
    "required": ["sec", "nsec"],
}
_VEC3 = {
    "type": "object",
    "properties": {k: {"type": "number"} for k in "xyz"},
    "required": list("xyz"),
}
_QUAT = {
    "type": "object",
    "properties": {k: {"type": "number"} for k in "xyzw"},
    "required": list("xyzw"),
}


def _obj(
    title: str, properties: dict[str, Any], required: list[str] | None = None
) -> dict[str, Any]:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "type": "object",
        "properties": properties,
        "required": required if required is not None else list(properties),
    }


_NUMBERS = {"type": "array", "items": {"type": "number"}}
_FRAME_TRANSFORM: dict[str, Any] = {
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "parent_frame_id": {"type": "string"},
        "child_frame_id": {"type": "string"},
        "translation": _VEC3,
        "rotation": _QUAT,
    },
    "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"],
}

_COLOR = {
    "type": "object",
    "properties": {k: {"type": "number", "minimum": 0, "maximum": 1} for k in "rgba"},
    "required": list("rgba"),
}
_POINTS_ANNOTATION = {  # foxglove.PointsAnnotation; type 2 = LINE_LOOP
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "type": {"type": "integer", "minimum": 0, "maximum": 4},
        "points": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {"x": {"type": "number"}, "y": {"type": "number"}},
                "required": ["x", "y"],
            },
        },
        "outline_color": _COLOR,
        "outline_colors": {"type": "array", "items": _COLOR},
        "fill_color": _COLOR,
        "thickness": {"type": "number", "minimum": 0},
    },
    "required": ["timestamp", "type", "points", "outline_color", "thickness"],
}

SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.FrameTransform": _obj(
        "foxglove.FrameTransform", _FRAME_TRANSFORM["properties"], _FRAME_TRANSFORM["required"]
    ),
    "foxglove.FrameTransforms": _obj(
        "foxglove.FrameTransforms",
        {"transforms": {"type": "array", "items": {"$ref": "#/$defs/FrameTransform"}}},
    )
    | {"$defs": {"FrameTransform": _FRAME_TRANSFORM}},
    "foxglove.CompressedImage": _obj(
        "foxglove.CompressedImage",
        {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "data": {"type": "string", "contentEncoding": "base64"},
            "format": {"type": "string", "enum": ["jpeg", "png"]},
        },
    ),
    "foxglove.Log": _obj(
        "foxglove.Log",
        {
            "timestamp": _TIME,
            "level": {"type": "integer", "minimum": 0, "maximum": 5},
            "message": {"type": "string"},
            "name": {"type": "string"},
            "file": {"type": "string"},
            "line": {"type": "integer", "minimum": 0},
        },
    ),
    "cm4rasse.Wrench": _obj(
        "cm4rasse.Wrench",
        {"timestamp": _TIME, "frame_id": {"type": "string"}, "force": _VEC3, "torque": _VEC3},
    ),
    "cm4rasse.JointState": _obj(
        "cm4rasse.JointState",
        {"timestamp": _TIME, "qpos": _NUMBERS, "qvel": _NUMBERS, "act": _NUMBERS},
    ),
    "cm4rasse.Setpoint": _obj(
        "cm4rasse.Setpoint",
        {
            "timestamp": _TIME,
            "position": _VEC3,
            "rotation": _QUAT,
            "wrench": _NUMBERS,
            "stiffness": _NUMBERS,
            "damping": {"type": ["array", "null"], "items": {"type": "number"}},
        },
    ),
    "cm4rasse.SkillEvent": _obj(
        "cm4rasse.SkillEvent",
        {
            "timestamp": _TIME,
            "kind": {"type": "string", "enum": ["enter", "exit", "condition", "abort", "end"]},
            "node": {"type": "string"},
            "data": {"type": "object"},
        },
    ),
    "foxglove.ImageAnnotations": _obj(
        "foxglove.ImageAnnotations",
        {
            "circles": {"type": "array", "maxItems": 0},
            "points": {"type": "array", "items": {"$ref": "#/$defs/PointsAnnotation"}},
            "texts": {"type": "array", "maxItems": 0},
        },
    )
    | {"$defs": {"PointsAnnotation": _POINTS_ANNOTATION}},
    "cm4rasse.Residual": _obj(
        "cm4rasse.Residual",
        {"timestamp": _TIME, "action": _NUMBERS, "wrench": _NUMBERS, "policy": {"type": "string"}},
    ),
    "cm4rasse.Scalars": _obj(
        "cm4rasse.Scalars",
        {
            "timestamp": _TIME,
            "values": {"type": "object", "additionalProperties": {"type": "number"}},
        },
    ),
}


def timestamp(t: float) -> dict[str, int]:
    """Foxglove ``time`` from seconds."""
    ns = max(0, round(t * 1e9))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}
