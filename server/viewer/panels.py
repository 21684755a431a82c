"""Viser panels and overlays beside the 3D cell: force/torque plot, camera images with the
attention box and the crop the policy sees, the skill graph with its active node, and the
scene overlays of a trial (true vs. estimated board pose, planned path, exploration space W).

Pure drawing: callers hand in numbers and images; nothing here runs the simulator.
"""

from __future__ import annotations

import csv
from collections import deque
from pathlib import Path

import cv2
import numpy as np
import viser
from viser import uplot

from policy.residual.observation import attention_crop
from policy.residual.training import trailing_mean
from workcell.maths.spatial import Pose
from workcell.scene import EYE_IN_HAND, EYE_TO_HAND

PLOT_SECONDS = 10.0
PLOT_HZ = 10.0  # plot refreshes per second (the data keep every frame)
NODES = ("n1_global_perception", "n2_plan", "n3_contact_free", "n4_contact_rich")
AXES = ("x", "y", "z")
COLOURS = ("#d62728", "#2ca02c", "#1f77b4")


def _axis_series(name: str) -> tuple[uplot.Series, ...]:
    """The time axis and one line per axis (x, y, z) of ``name`` (F or τ)."""
    lines: list[uplot.Series] = [
        {"label": f"{name}{a}", "stroke": c, "width": 1.5}
        for a, c in zip(AXES, COLOURS, strict=True)
    ]
    return ({"label": "t (s)"}, *lines)


class WrenchPlot:
    """Forces (N) and torques (N·m) of the wrist sensor over the last ``PLOT_SECONDS``."""

    def __init__(self, gui: viser.GuiApi) -> None:
        self.samples: deque[tuple[float, np.ndarray]] = deque()
        self._last = -np.inf
        empty = tuple(np.zeros(2) for _ in range(4))
        self.plots = [
            gui.add_uplot(
                empty,
                _axis_series(name),
                title=title,
                aspect=2.0,
                scales={"x": {"time": False}},
            )
            for name, title in (("F", "force (N)"), ("τ", "torque (N·m)"))
        ]

    def add(self, t: float, wrench: np.ndarray) -> None:
        if self.samples and t < self.samples[-1][0]:
            self.samples.clear()  # the clock went back: a reset or a new task
        self.samples.append((t, np.asarray(wrench, dtype=float)))
        while self.samples[0][0] < t - PLOT_SECONDS:
            self.samples.popleft()
        if t - self._last >= 1.0 / PLOT_HZ or t < self._last:
            self._last = t
            ts = np.array([s[0] for s in self.samples])
            w = np.array([s[1] for s in self.samples])
            self.plots[0].data = (ts, w[:, 0], w[:, 1], w[:, 2])
            self.plots[1].data = (ts, w[:, 3], w[:, 4], w[:, 5])


class CameraPanels:
    """Eye-to-hand image, eye-in-hand image with the attention box, and the attention crop."""

    def __init__(self, gui: viser.GuiApi, crop_size: int = 64) -> None:
        self.crop_size = crop_size
        blank = np.zeros((48, 64, 3), np.uint8)
        self.eye_to_hand = gui.add_image(blank, label="eye-to-hand")
        self.eye_in_hand = gui.add_image(blank, label="eye-in-hand + attention box")
        self.crop = gui.add_image(blank, label="attention crop (what the policy sees)")

    def show(
        self,
        images: dict[str, np.ndarray],
        box: tuple[int, int, int, int] | None,
        detections: dict[str, tuple[float, tuple[float, float, float, float]]] | None = None,
    ) -> None:
        if EYE_TO_HAND in images:
            self.eye_to_hand.image = draw_detections(images[EYE_TO_HAND], detections or {})
        if EYE_IN_HAND in images:
            eih = images[EYE_IN_HAND]
            drawn = eih.copy()
            if box is not None:
                u0, v0, u1, v1 = box
                cv2.rectangle(drawn, (u0, v0), (u1 - 1, v1 - 1), (255, 40, 40), 2)
                crop = attention_crop(eih, box, self.crop_size)
                self.crop.image = cv2.resize(crop, (128, 128), interpolation=cv2.INTER_NEAREST)
            self.eye_in_hand.image = drawn


#: Box colours of the global detector's classes (RGB), as in ``bench/detectors.py``'s tiles.
CLASS_COLOURS = {"board": (0, 255, 0), "feature_1": (255, 60, 60), "feature_2": (60, 120, 255)}


def draw_detections(image: np.ndarray, detections: dict) -> np.ndarray:
    """A copy of ``image`` with each ``class → (score, box)`` drawn and labelled."""
    if not detections:
        return image
    out = image.copy()
    for cls, (score, box) in detections.items():
        colour = CLASS_COLOURS.get(cls, (255, 255, 0))
        u0, v0, u1, v1 = (int(round(v)) for v in box)
        cv2.rectangle(out, (u0, v0), (u1, v1), colour, 1)
        cv2.putText(
            out,
            f"{cls} {score:.2f}",
            (u0, max(8, v0 - 3)),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.3,
            colour,
            1,
            cv2.LINE_AA,
        )
    return out


class TrainingCurves:
    """Reward (10-episode mean) and curriculum E_r of the most recently active training run."""

    def __init__(self, gui: viser.GuiApi, runs_dir: Path) -> None:
        self.runs_dir = runs_dir
        self.caption = gui.add_markdown("no training run yet")
        empty = (np.zeros(2), np.zeros(2))
        series: tuple[uplot.Series, ...] = (
            {"label": "episode"},
            {"label": "value", "stroke": "#d62728", "width": 1.5},
        )
        self.plots = [
            gui.add_uplot(empty, series, title=t, aspect=2.0, scales={"x": {"time": False}})
            for t in ("episode reward (10-episode mean)", "curriculum E_r (mm)")
        ]
        self._seen: tuple[str, float] | None = None

    def refresh(self) -> None:
        """Redraw if the newest ``episodes.csv`` under ``runs_dir`` changed since last time."""
        logs = sorted(self.runs_dir.glob("*/episodes.csv"), key=lambda p: p.stat().st_mtime)
        if not logs or self._seen == (str(logs[-1]), logs[-1].stat().st_mtime):
            return
        path = logs[-1]
        self._seen = (str(path), path.stat().st_mtime)
        rows = list(csv.DictReader(path.open()))
        if not rows:
            return
        ep = np.array([float(r["episode"]) for r in rows])
        reward = np.array([float(r["reward"]) for r in rows])
        self.plots[0].data = (ep, trailing_mean(reward))
        self.plots[1].data = (ep, 1000 * np.array([float(r["E_r"]) for r in rows]))
        ok = sum(int(r["success"]) for r in rows[-20:]) / len(rows[-20:])
        self.caption.content = (
            f"**{path.parent.name}** · episode {int(ep[-1])} · success (last 20) {ok:.2f}"
        )


def skill_graph_markdown(active: str, outcome: str) -> str:
    """The nodes of eq. A-1 in order, the active one highlighted."""
    lines = []
    for n in NODES:
        lines.append(f"- **▶ {n}**" if n == active else f"- {n}")
    if outcome:
        lines.append(f"\n**ended:** {outcome}")
    return "\n".join(lines)


class TrialOverlays:
    """Scene overlays of a trial: true and estimated board frames, planned path, W at the goal."""

    def __init__(self, scene: viser.SceneApi) -> None:
        self.scene = scene
        self.true = scene.add_frame("/overlays/board_true", axes_length=0.06, axes_radius=0.002)
        self.estimate = scene.add_frame(
            "/overlays/board_estimate", axes_length=0.08, axes_radius=0.001, visible=False
        )
        self._plan_key: tuple | None = None

    def show(self, board: list[float], estimate: list[float] | None, plan: dict | None) -> None:
        _place(self.true, Pose.from_xyzrpy(board))
        self.estimate.visible = estimate is not None
        if estimate is not None:
            _place(self.estimate, Pose.from_xyzrpy(estimate))
        key = None if plan is None else tuple(plan["X_g"])
        if key == self._plan_key:
            return
        self._plan_key = key
        for name in ("/overlays/path", "/overlays/W"):
            self.scene.remove_by_name(name)
        if plan is None:
            return
        path = np.array(plan["path"])
        self.scene.add_line_segments(
            "/overlays/path", np.stack([path[:-1], path[1:]], axis=1), colors=(250, 200, 0)
        )
        X_g = Pose.from_xyzrpy(plan["X_g"])
        self.scene.add_box(
            "/overlays/W",
            color=(60, 160, 255),
            dimensions=tuple(2.0 * np.asarray(plan["W"][:3])),
            wireframe=True,
            position=X_g.p,
            wxyz=X_g.quat,
        )


def _place(frame: viser.FrameHandle, pose: Pose) -> None:
    frame.position = pose.p
    frame.wxyz = pose.quat
