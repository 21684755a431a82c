"""Teaching a task by demonstration: record key poses from the robot, in the task frame.

A user jogs the robot (the dashboard's gizmo or buttons) to each key pose and records it; the
pose is read from the robot (forward kinematics), not from the command, and converted into the
board frame O with the board's known pose in the fixture (Object-Embodiment-Centric geometry).
``teach_scripted`` is the same procedure scripted for any part file: it is how the shipped specs
were made (``cm4rasse teach --builtin``), and how ``cm4rasse teach --part FILE`` teaches a new one.
"""

from __future__ import annotations

import numpy as np

from policy.task.task_spec import KEY_POSES, Range, SpecError, TaskSpec, Unconstrained
from workcell.controller import Setpoint
from workcell.maths.spatial import Pose, rpy_to_matrix
from workcell.parts import Part
from workcell.probes import BOTTLENECK_CLEARANCE, go_above_entry, push_down
from workcell.scene import BoardMode, SceneConfig
from workcell.workcell import Workcell, WorkcellConfig

#: Paper's limits: F_max 10 N and 0.1 N·m; E_r starts at 2 mm (curriculum); E_th 1 mm / 1°.
DEFAULT_LIMITS = {
    "F_max": np.array([10.0, 10.0, 10.0, 0.1, 0.1, 0.1]),
    "E_r": np.array([0.002, 0.002, 0.002, 0.005, 0.005, 0.005]),
    "E_th": (0.001, np.radians(1.0)),
    "fz_seat": 5.0,
}
#: The grasp on the board's handle, in the board frame: tool down, the fingers closing across
#: the handle's thickness (board y), so that the weight's moment about the handle (the plate's
#: centre of mass lies 30 mm off it, along y) bears on the pads' faces. Closing along the
#: handle's length instead puts that moment about the pads' normal, where only friction holds
#: it: the 2 kg board then turns some 20° in the hand (bench/collection.py).
HANDLE_GRASP = rpy_to_matrix(np.pi, 0.0, 0.0)


class Teacher:
    """Collects key poses from a workcell whose board pose is known (fixtured)."""

    def __init__(self, cell: Workcell) -> None:
        self.cell = cell
        self.poses: dict[str, Pose] = {}

    def record(self, name: str) -> Pose:
        """Store the robot's current TCP pose as key pose ``name`` (home in B, others in O)."""
        if name not in KEY_POSES:
            raise SpecError(f"unknown key pose {name!r}; expected one of {', '.join(KEY_POSES)}")
        X = self.cell.tcp_pose()
        pose = X if name == "home" else self.cell.board_pose().inverse() @ X
        self.poses[name] = pose
        return pose

    def spec(self, name: str, limits: dict | None = None) -> TaskSpec:
        """The taught task, with the board constraints and workspace of this cell."""
        missing = [k for k in KEY_POSES if k not in self.poses]
        if missing:
            raise SpecError(f"teach {', '.join(missing)} first")
        scene, lim = self.cell.cfg.scene, {**DEFAULT_LIMITS, **(limits or {})}
        board = self.cell.board_pose().to_xyzrpy()
        (cx, cy), h = scene.workspace.centre, scene.workspace.size / 2
        return TaskSpec(
            name=name,
            task=scene.task,
            key_poses=dict(self.poses),
            z_con=float(board[2]),
            rx_con=float(board[3]),
            ry_con=float(board[4]),
            s_uncon=Unconstrained(
                Range(cx - h, cx + h), Range(cy - h, cy + h), Range(-np.pi / 6, np.pi / 6)
            ),
            part=scene.part,
            **lim,
        )


def _settle_seated(cell: Workcell) -> None:
    """Push the object home, then relax to a light preload so the hand is not strained."""
    push_down(cell, 10.0, K_lateral=300.0, seconds=4.0)
    push_down(cell, 2.0, K_lateral=300.0, seconds=1.0)


def teach_scripted(part: Part, board_xyrz=(0.5, 0.0, 0.0)) -> TaskSpec:
    """Demonstrate ``part``'s task on a fixtured board: home, bottleneck, goal, grasp."""
    cfg = WorkcellConfig(
        scene=SceneConfig(part=part, board_mode=BoardMode.FIXTURED, board_xyrz=board_xyrz)
    )
    with Workcell(cfg) as cell:
        teacher = Teacher(cell)
        teacher.record("home")
        go_above_entry(cell, BOTTLENECK_CLEARANCE)
        teacher.record("bottleneck")
        _settle_seated(cell)
        teacher.record("goal")
        # The board's handle is grasped with an empty hand: put the object aside first.
        cell.set_gripper(closed=False)
        cell.step(Setpoint(cell.tcp_pose()), ticks=60)
        cell.set_object_pose(Pose(np.array([0.1, 0.35, 0.01]), np.eye(3)))
        cell.teleport_tcp(cell.board_pose() @ Pose(np.zeros(3), HANDLE_GRASP))
        teacher.record("grasp")
        return teacher.spec(part.name)
