"""Scripted probing motions for measuring the cell (tests and bench/): straight smoothstep moves,
force-controlled pushes, depth readings. Not a planner: the coarse-operation planner of eq. 6-7
lives in policy/."""

from __future__ import annotations

import numpy as np

from workcell.controller import Setpoint
from workcell.maths.spatial import Pose, rotvec_to_matrix
from workcell.task_geometry import TaskKind
from workcell.workcell import Workcell

#: Height of the held object above the fit's entry at the bottleneck pose (taught and nominal).
BOTTLENECK_CLEARANCE = 0.005

K_STIFF = np.array([3000.0, 3000.0, 3000.0, 80.0, 80.0, 80.0])
B_CONTACT = np.array([1000.0, 1000.0, 1000.0, 5.0, 5.0, 5.0])


def smoothstep_to(w: Workcell, goal: Pose, duration: float, K=K_STIFF, settle: float = 0.5) -> None:
    """Move the TCP to ``goal`` along a straight smoothstep path, then hold for ``settle`` s."""
    start, t0 = w.tcp_pose(), w.time

    def setpoint(t: float) -> Setpoint:
        s = min(1.0, (t - t0) / duration)
        s = s * s * (3.0 - 2.0 * s)
        return Setpoint(Pose(start.p + (goal.p - start.p) * s, goal.R), K=K)

    w.step(setpoint, ticks=round(120 * (duration + settle)))


def plate_face(w: Workcell) -> Pose:
    """The frame of the fit at the plate's top face (hole entrance, or foot of the shaft)."""
    entry, seat = w.fit_frames()
    return entry if w.cfg.scene.task is TaskKind.PEG else seat


def object_above(frame: Pose, height: float, lateral=(0.0, 0.0)) -> Pose:
    """Object frame ``height`` above ``frame``, shifted laterally in the board frame."""
    return frame @ Pose(np.array([lateral[0], lateral[1], height]), np.eye(3))


def go_above_entry(
    w: Workcell, height: float = 0.005, lateral=(0.0, 0.0), frame: Pose | None = None
) -> None:
    """Teleport near the entry (or ``frame``), then servo precisely onto the aligned pose."""
    frame = frame or w.fit_frames()[0]
    target = object_above(frame, height, lateral)
    w.teleport_tcp(w.tcp_for_object(object_above(frame, height + 0.03, lateral)))
    smoothstep_to(w, w.tcp_for_object(target), duration=1.0)
    # Close the remaining tracking error against the measured object position.
    for _ in range(3):
        w.step(Setpoint(w.tcp_for_object(target), K=K_STIFF), ticks=60)


def push_down(
    w: Workcell, force: float, K_lateral: float, seconds: float, K_rot: float = 3.0
) -> None:
    """Push along −z of the board with ``force`` (force control in z, springs elsewhere)."""
    X0 = w.tcp_pose()
    sp = Setpoint(
        X0,
        F_d=np.array([0.0, 0.0, force, 0.0, 0.0, 0.0]),
        K=np.array([K_lateral, K_lateral, 0.0, K_rot, K_rot, K_rot]),
        B=B_CONTACT,
    )
    w.step(sp, ticks=round(120 * seconds))


def depth_below_entry(w: Workcell) -> float:
    entry, _ = w.fit_frames()
    return float(entry.p[2] - w.object_pose().p[2])


def object_board_penetration(w: Workcell) -> float:
    """Deepest interpenetration (m) of the held object into the board (MuJoCo contacts)."""
    m, d = w.model, w.data
    pair = {m.body("object").id, m.body("board").id}
    depths = [
        -c.dist
        for c in d.contact[: d.ncon]
        if {m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]} == pair
    ]
    return max(depths, default=0.0)


def step_response(w: Workcell, step: float, K: float, ticks: int = 360) -> np.ndarray:
    """From reset, a step of ``step`` m along x in X_d with stiffness ``K`` in free space: the
    TCP's x displacement after each tick."""
    w.reset()
    X0 = w.tcp_pose()
    sp = Setpoint(Pose(X0.p + np.array([step, 0.0, 0.0]), X0.R), K=np.array([K] * 3 + [80.0] * 3))
    xs = []
    for _ in range(ticks):
        w.step(sp)
        xs.append(w.tcp_pose().p[0] - X0.p[0])
    return np.array(xs)


def free_motion_peak_force(w: Workcell, turn=(0.0, 0.0, 0.0)) -> tuple[float, float]:
    """From reset, a 150 mm smoothstep move in 3 s (then 0.5 s held) while the tool turns by
    the rotation vector ``turn``: the zeroed sensor's peak |force| (N), and how far (rad) the
    tool ends from the turned goal orientation."""
    w.reset()
    X0, t0, peak = w.tcp_pose(), w.time, 0.0
    goal = X0.p + np.array([0.12, 0.08, -0.05])
    R_goal = rotvec_to_matrix(np.asarray(turn, float)) @ X0.R
    for _ in range(3 * 120 + 60):
        s = min(1.0, (w.time - t0) / 3.0)
        s = s * s * (3 - 2 * s)
        R = rotvec_to_matrix(s * np.asarray(turn, float)) @ X0.R
        w.step(Setpoint(Pose(X0.p + (goal - X0.p) * s, R), K=K_STIFF))
        peak = max(peak, float(np.linalg.norm(w.wrench()[:3])))
    return peak, w.tcp_pose().distance(Pose(goal, R_goal))[1]
