"""Teaching in the live view: jog the tool (gizmo or buttons), open/close the gripper, record the
key poses (home, grasp, bottleneck, goal) and save them as a new task spec in the workspace.

The poses are recorded by the simulation process from the robot's own kinematics and converted
into the board frame there (:class:`policy.task.teaching.Teacher`); this panel only sends commands
and shows what the last frame says was recorded.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import viser

from policy.task.task_spec import KEY_POSES
from server.live.protocol import Frame
from workcell.maths.spatial import Pose, quat_to_matrix

STEPS_MM = ("1", "5", "20")
AXES = {
    "+X": (1, 0, 0),
    "−X": (-1, 0, 0),
    "+Y": (0, 1, 0),
    "−Y": (0, -1, 0),
    "+Z": (0, 0, 1),
    "−Z": (0, 0, -1),
}


class TeachPanel:
    def __init__(self, gui: viser.GuiApi, send: Callable[..., None]) -> None:
        self.send = send
        self.tcp: Pose | None = None
        self.target: Pose | None = None  # the last jog target
        self.gizmo: viser.TransformControlsHandle | None = None
        self.use_gizmo = gui.add_checkbox("Jog with the gizmo", initial_value=False)
        self.use_gizmo.on_update(lambda _: self._show_gizmo())
        self.step = gui.add_dropdown("Jog step (mm)", STEPS_MM, initial_value="5")
        jog = gui.add_button_group("Jog", tuple(AXES))
        jog.on_click(lambda e: self._jog(AXES[e.target.value]))
        grip = gui.add_button_group("Gripper", ("open", "close"))
        grip.on_click(lambda e: send("gripper", closed=e.target.value == "close"))
        record = gui.add_button_group("Record", KEY_POSES)
        record.on_click(lambda e: send("record", name=e.target.value))
        self.name = gui.add_text("New task name", initial_value="my_task")
        gui.add_button("Save task spec").on_click(lambda _: send("save_spec", name=self.name.value))
        self.status = gui.add_markdown("")

    def attach(self, scene: viser.SceneApi) -> None:
        """(Re)create the gizmo in a fresh scene (after a task switch resets it)."""
        self.gizmo = scene.add_transform_controls("/teach/gizmo", scale=0.12, visible=False)
        self.gizmo.on_update(lambda _: self._on_drag())
        self._show_gizmo()

    def show(self, f: Frame) -> None:
        self.tcp = Pose.from_xyzrpy(f.tcp)
        marks = " · ".join(f"{'✓' if k in f.taught else '○'} {k}" for k in KEY_POSES)
        self.status.content = marks + (f"  \n{f.message}" if f.message else "")

    def _show_gizmo(self) -> None:
        """Show the gizmo at the tool when jogging with it starts; it stays where it is dragged."""
        if self.gizmo is None:
            return
        self.gizmo.visible = bool(self.use_gizmo.value)
        if self.gizmo.visible and self.tcp is not None:
            self.gizmo.position, self.gizmo.wxyz = self.tcp.p, self.tcp.quat

    def _on_drag(self) -> None:
        if self.use_gizmo.value:
            gizmo = self.gizmo
            assert gizmo is not None, "the gizmo's own drag callback"
            R = quat_to_matrix(np.asarray(gizmo.wxyz))
            self._send_target(Pose(np.asarray(gizmo.position), R))

    def _jog(self, axis: tuple[int, int, int]) -> None:
        """Step the last jog target (or the tool, if it went elsewhere since) along ``axis``."""
        if self.tcp is None:
            return
        base = self.target
        if base is None or base.distance(self.tcp)[0] > 0.03:
            base = self.tcp
        dp = 0.001 * float(self.step.value) * np.asarray(axis, dtype=float)
        self._send_target(Pose(base.p + dp, base.R))

    def _send_target(self, target: Pose) -> None:
        self.target = target
        self.send("jog", pose=target.to_xyzrpy().tolist())
