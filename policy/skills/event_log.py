"""The policy's side of a recording: skill-graph events (node changes, condition values,
aborts), the board pose global perception estimated (beside the true one the cell logs), the
residual's actions with the attention crop and box it saw, rewards, the curriculum, progress and
log lines of a training run."""

from __future__ import annotations

import functools
import hashlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from policy.skills.deployment import PoseSource, Residual, TrialContext
from policy.skills.skill_graph import Event, Subscriber
from policy.task.task_spec import TaskSpec
from recordings import Recorder, timestamp
from workcell.maths.spatial import Pose
from workcell.recording.cell_sample import frame_transform
from workcell.recording.telemetry import jpeg_image
from workcell.workcell import Workcell

LOG_INFO = 2  # foxglove.Log level


def _jsonable(v: Any) -> Any:
    """``v`` with numpy scalars and arrays' items as Python numbers, tuples as lists."""
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    return v.item() if hasattr(v, "item") else v


def event_logger(recorder: Recorder, offset: Callable[[], float] = lambda: 0.0) -> Subscriber:
    """A skill-graph subscriber that logs every event on ``/skill``. ``offset`` is added to the
    events' times: a session whose recording outlives cell resets (the live cell) passes the
    sim time before the last reset, so the file's clock never runs backwards."""

    def log(e: Event) -> None:
        data, t = _jsonable(e.data), e.time + offset()
        recorder.log(
            "/skill",
            "cm4rasse.SkillEvent",
            t,
            {
                "timestamp": timestamp(t),
                "kind": e.kind,
                "node": e.node,
                "data": data,
            },
        )
        if "X_O" in data:
            pose = Pose.from_xyzrpy(data["X_O"])
            recorder.log(
                "/tf/board_estimate",
                "foxglove.FrameTransform",
                t,
                frame_transform(t, "world", "board_estimate", pose),
            )

    return log


def log_scalars(recorder: Recorder, topic: str, t: float, values: dict[str, float]) -> None:
    recorder.log(
        topic,
        "cm4rasse.Scalars",
        t,
        {
            "timestamp": timestamp(t),
            "values": {k: float(v) for k, v in values.items()},
        },
    )


def model_versions(**files: str | None) -> dict[str, str]:
    """``NAME_version`` → the first 12 hex digits of the SHA-256 of each model file given (a
    run or model directory stands for its ``model.zip`` / ``model.pt``), and the project's
    own version: what a recording's metadata needs to say which models made it."""
    from importlib.metadata import version

    out = {"cm4rasse_version": version("cm4rasse")}
    for name, path in files.items():
        if not path:
            continue
        f = Path(path)
        if f.is_dir():
            f = next((f / n for n in ("model.zip", "model.pt") if (f / n).is_file()), f)
        out[f"{name}_version"] = _digest(f) if f.is_file() else "missing"
    return out


@functools.lru_cache(maxsize=32)
def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:12]


def log_line(recorder: Recorder, t: float, message: str, name: str = "cm4rasse") -> None:
    recorder.log(
        "/log",
        "foxglove.Log",
        t,
        {
            "timestamp": timestamp(t),
            "level": LOG_INFO,
            "message": message,
            "name": name,
            "file": "",
            "line": 0,
        },
    )


def log_residual(recorder: Recorder, t: float, policy: str, action, F_d) -> None:
    """The residual's normalised action ``a`` and the wrench ``F_d = a ⊙ F_max`` it asked for."""
    recorder.log(
        "/residual",
        "cm4rasse.Residual",
        t,
        {
            "timestamp": timestamp(t),
            "action": np.asarray(action, float).tolist(),
            "wrench": np.asarray(F_d, float).tolist(),
            "policy": policy,
        },
    )


def _boxes(t: float, boxes) -> dict:
    """``foxglove.ImageAnnotations`` drawing each ``(u0, v0, u1, v1)`` as a red line loop."""
    red = {"r": 1.0, "g": 0.15, "b": 0.15, "a": 1.0}
    loops = []
    for box in boxes:
        u0, v0, u1, v1 = (float(v) for v in box)
        points = [{"x": x, "y": y} for x, y in ((u0, v0), (u1, v0), (u1, v1), (u0, v1))]
        loops.append(
            {
                "timestamp": timestamp(t),
                "type": 2,
                "outline_color": red,
                "thickness": 2.0,
                "points": points,
            }
        )
    return {"circles": [], "texts": [], "points": loops}


def log_attention(recorder: Recorder, t: float, crop: np.ndarray, box) -> None:
    """The attention crop the policy saw (JPEG) and its box on the eye-in-hand image."""
    recorder.log(
        "/camera/attention_crop",
        "foxglove.CompressedImage",
        t,
        jpeg_image(t, "attention_crop", crop),
    )
    recorder.log("/camera/eye_in_hand/attention", "foxglove.ImageAnnotations", t, _boxes(t, [box]))


@dataclass
class RecordedPoseSource:
    """Wraps a pose source; when it is a detector, the eye-to-hand image it looked at and its
    detections (one box per class) go to ``recorder``."""

    inner: PoseSource
    recorder: Recorder

    @property
    def name(self) -> str:
        return self.inner.name

    def estimate(self, cell: Workcell, spec: TaskSpec) -> Pose | None:
        pose = self.inner.estimate(cell, spec)
        seen = getattr(self.inner, "last", None)
        if seen is not None:
            image, best = seen
            t = cell.time
            self.recorder.log(
                "/camera/eye_to_hand",
                "foxglove.CompressedImage",
                t,
                jpeg_image(t, "eye_to_hand", image),
            )
            self.recorder.log(
                "/camera/eye_to_hand/detections",
                "foxglove.ImageAnnotations",
                t,
                _boxes(t, [d.box for d in best.values()]),
            )
        return pose


@dataclass
class RecordedResidual:
    """Wraps a residual so that every action it takes (and, if it observes an attention crop,
    what it saw) goes to ``recorder``; behaves exactly as the residual it wraps."""

    inner: Residual
    recorder: Recorder

    @property
    def name(self) -> str:
        return self.inner.name

    @property
    def base(self) -> bool:
        return getattr(self.inner, "base", True)

    def reset(self) -> None:
        self.inner.reset()

    def act(self, ctx: TrialContext) -> np.ndarray:
        F_d = self.inner.act(ctx)
        t = ctx.cell.time
        log_residual(self.recorder, t, self.name, F_d / ctx.spec.F_max, F_d)
        seen = getattr(getattr(self.inner, "observer", None), "last", None)
        if seen is not None and seen.box is not None:
            log_attention(self.recorder, t, seen.image, seen.box)
        return F_d
