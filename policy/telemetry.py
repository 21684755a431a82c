"""Skill-graph events as recording messages: node changes, condition values, aborts, and the
board pose that global perception estimated (beside the true one the cell logs)."""

from __future__ import annotations

from policy.skill_graph import Event, Subscriber
from recordings import Recorder, timestamp
from workcell.spatial import Pose
from workcell.telemetry import frame_transform


def _jsonable(v):
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    return v.item() if hasattr(v, "item") else v


def event_logger(recorder: Recorder) -> Subscriber:
    """A skill-graph subscriber that logs every event on ``/skill``."""

    def log(e: Event) -> None:
        data = _jsonable(e.data)
        recorder.log("/skill", "cm4rasse.SkillEvent", e.time, {
            "timestamp": timestamp(e.time), "kind": e.kind, "node": e.node, "data": data,
        })  # fmt: skip
        if "X_O" in data:
            pose = Pose.from_xyzrpy(data["X_O"])
            recorder.log(
                "/tf/board_estimate", "foxglove.FrameTransform", e.time,
                frame_transform(e.time, "world", "board_estimate", pose),
            )  # fmt: skip

    return log
