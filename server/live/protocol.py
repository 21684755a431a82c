"""The wire between the live cell's two processes: the commands the parent may send, the
:class:`Frame` snapshots the child sends back, and the :class:`LiveStack` a trial runs. Plain
data, so that both sides (:mod:`server.live.sim_process`, :mod:`server.live.sim_loop`) import it
and neither imports the other."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

STREAM_HZ = 30.0  # state frames per second of wall time
IMAGE_HZ = 3.0  # camera images per second of wall time
OPS = (
    "pause",
    "resume",
    "step",
    "reset",
    "place",
    "task",
    "speed",
    "trial",
    "stop",
    "jog",
    "gripper",
    "record",
    "save_spec",
    "images",
)


@dataclass(frozen=True)
class LiveStack:
    """What the live cell's trials and panels use beyond the base policy and the oracle: the
    global detector with the cell's calibration (pose source of n1, detections on the
    eye-to-hand panel), the attention detector (the eye-in-hand box), a trained residual
    policy (node n4, for the task it was trained on). Paths; the child process loads them."""

    detector: str | None = None
    calibration: str | None = None
    attention_detector: str | None = None
    policy: str | None = None

    def check(self) -> None:
        """Refuse, naming the flag, a stack that cannot load (before any process starts)."""
        from perception.calibration.calibration_file import Calibration  # no torch

        if bool(self.detector) != bool(self.calibration):
            raise ValueError("--detector and --calibration go together")
        if self.calibration:
            Calibration.load(Path(self.calibration))
        for flag, path, need in (
            ("--detector", self.detector, "model.pt"),
            ("--attention-detector", self.attention_detector, "model.pt"),
            ("--policy", self.policy, "model.zip"),
        ):
            if path and not (Path(path) / need).is_file():
                raise ValueError(f"{flag} {path}: no {need} there")


@dataclass
class Frame:
    """One snapshot of the live cell, as the viewer needs it."""

    task: str
    t: float  # sim time since the task was loaded (a reset does not set it back)
    qpos: np.ndarray
    wrench: np.ndarray
    paused: bool
    speed: float
    node: str
    outcome: str
    depth_mm: float
    in_hand: bool
    board: list[float]  # true pose, xyzrpy
    tcp: list[float]  # xyzrpy
    taught: dict[str, list[float]] = field(default_factory=dict)  # key poses recorded so far
    message: str = ""  # the answer to the last teaching command (saved file, or what is wrong)
    board_estimate: list[float] | None = None  # what n1 estimated in the current trial
    plan: dict[str, Any] | None = None  # X_g (xyzrpy), W, path (N × 3) of the current trial
    images: dict[str, np.ndarray] = field(default_factory=dict)
    attention_box: tuple[int, int, int, int] | None = None
    #: The global detector's best box per class on the eye-to-hand panel image (its pixels):
    #: class → (score, (u0, v0, u1, v1)); empty without a detector.
    detections: dict[str, tuple[float, tuple[float, float, float, float]]] = field(
        default_factory=dict
    )
    stack: str = "base policy, oracle pose"  # what a trial runs, in words


def command(op: str, **args: Any) -> dict:
    """A validated command for the simulation process."""
    if op not in OPS:
        raise ValueError(f"unknown command {op!r}; expected one of {', '.join(OPS)}")
    return {"op": op, **args}
