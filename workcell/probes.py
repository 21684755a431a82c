"""Scripted probing motions for measuring the cell (tests and bench/): straight smoothstep moves,
force-controlled pushes, depth readings, and the clearance probe of the fit's free play. Not a
planner: the coarse-operation planner of eq. 6-7 lives in policy/."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import mujoco
import numpy as np

from workcell.controller import Setpoint
from workcell.errors import ConfigError
from workcell.maths.spatial import Pose, rotvec_to_matrix
from workcell.scene import ROBOT, BoardMode, SceneConfig, build_spec, fit_bore, spec_geoms
from workcell.task_geometry import AxisPolygon, TaskKind
from workcell.workcell import Workcell

#: Height of the held object above the fit's entry at the bottleneck pose (taught and nominal).
BOTTLENECK_CLEARANCE = 0.005

XY = tuple[float, float]
K_STIFF = np.array([3000.0, 3000.0, 3000.0, 80.0, 80.0, 80.0])
B_CONTACT = np.array([1000.0, 1000.0, 1000.0, 5.0, 5.0, 5.0])


def smoothstep_to(
    w: Workcell, goal: Pose, duration: float, K: np.ndarray = K_STIFF, settle: float = 0.5
) -> None:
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


def object_above(frame: Pose, height: float, lateral: XY = (0.0, 0.0)) -> Pose:
    """Object frame ``height`` above ``frame``, shifted laterally in the board frame."""
    return frame @ Pose(np.array([lateral[0], lateral[1], height]), np.eye(3))


def go_above_entry(
    w: Workcell, height: float = 0.005, lateral: XY = (0.0, 0.0), frame: Pose | None = None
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
    xs: list[float] = []
    for _ in range(ticks):
        w.step(sp)
        xs.append(w.tcp_pose().p[0] - X0.p[0])
    return np.array(xs)


def free_motion_peak_force(
    w: Workcell, turn: tuple[float, float, float] = (0.0, 0.0, 0.0)
) -> tuple[float, float]:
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


#: The clearance probe's push (N): the stiff contact yields < 0.3 µm under it. A push of 1 N
#: moves the 30 g part 30 µm in one 1/600 s step and rings against the wall; so does a strong
#: joint damping, which the implicit integrator leaves out of the contact solve.
PROBE_FORCE = 0.05
#: How long (s) each push lasts: the part meets the wall within 10 ms and rests well before.
PROBE_SECONDS = 0.25
PROBE_JOINT = "clearance_probe"


@dataclass(frozen=True)
class PlayProfile:
    """Free travel (m) of the centred part along ``angles`` (rad, in the frame of the bore; an
    even number, evenly spaced over a turn) and the deepest contact penetration (m) at rest
    after a push (0 where the profile is analytic)."""

    angles: np.ndarray
    travel: np.ndarray
    penetration: float = 0.0

    @property
    def play(self) -> np.ndarray:
        """Diametral free play along the first half of ``angles``: travel(θ) + travel(θ + π)."""
        half = len(self.travel) // 2
        return self.travel[:half] + self.travel[half:]

    def to_json(self) -> dict[str, Any]:
        """The profile in mm and degrees, with its largest and smallest play."""
        return {
            "angles_deg": np.degrees(self.angles).round(3).tolist(),
            "travel_mm": (1e3 * self.travel).round(6).tolist(),
            "play_mm": (1e3 * self.play).round(6).tolist(),
            "max_play_mm": round(1e3 * float(self.play.max()), 6),
            "min_play_mm": round(1e3 * float(self.play.min()), 6),
            "penetration_um": round(1e6 * self.penetration, 4),
        }


def probe_angles(directions: int) -> np.ndarray:
    """``directions`` push angles (rad) evenly spaced over a turn, from 0 (the bore's x)."""
    if directions < 16 or directions % 2:
        raise ConfigError(f"directions = {directions}: the probe needs an even number ≥ 16")
    return 2.0 * math.pi * np.arange(directions) / directions


def fit_axis_polygon(cfg: SceneConfig) -> AxisPolygon:
    """Where the peg's or the gear's axis can be in the fit that ``cfg``'s scene builds."""
    return AxisPolygon.of(fit_bore(cfg).walls, cfg.slave.fit.support)


def analytic_play(cfg: SceneConfig, directions: int = 16) -> PlayProfile:
    """The probe's profile computed from the bore's primitives (:class:`AxisPolygon`)."""
    polygon, angles = fit_axis_polygon(cfg), probe_angles(directions)
    return PlayProfile(angles, np.array([polygon.travel(a) for a in angles]))


def _probe_model(cfg: SceneConfig, depth: float) -> mujoco.MjModel:
    """``cfg``'s scene with the board fixtured, gravity and the robot's collisions off, and the
    object on one slide joint (``PROBE_JOINT``), centred on the fit's axis and ``depth`` into
    it, turned as the board is (so that the joint's local axis is in the bore's frame)."""
    spec = build_spec(replace(cfg, board_mode=BoardMode.FIXTURED))
    spec.delete(spec.joint("object_free"))
    spec.body("object").add_joint(name=PROBE_JOINT, type=mujoco.mjtJoint.mjJNT_SLIDE)
    spec.option.gravity = np.zeros(3)
    for g in spec_geoms(spec):
        if g.contype == ROBOT:
            g.contype = g.conaffinity = 0
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    entry, body = data.site("entry"), model.body("object")
    body.pos = entry.xpos - entry.xmat.reshape(3, 3)[:, 2] * depth
    mujoco.mju_mat2Quat(body.quat, entry.xmat)
    return model


def _push(
    model: mujoco.MjModel, data: mujoco.MjData, angle: float, force: float
) -> tuple[float, float]:
    """From the centre, push the part with ``force`` along ``angle`` for ``PROBE_SECONDS``: its
    travel (m) and the deepest penetration (m) of its contacts at rest."""
    joint = model.joint(PROBE_JOINT)
    model.jnt_axis[joint.id] = (math.cos(angle), math.sin(angle), 0.0)
    mujoco.mj_resetData(model, data)
    data.qfrc_applied[joint.dofadr[0]] = force
    mujoco.mj_step(model, data, nstep=round(PROBE_SECONDS / model.opt.timestep))
    part = model.body("object").id
    depths = [
        -c.dist
        for c in data.contact[: data.ncon]
        if part in (model.geom_bodyid[c.geom1], model.geom_bodyid[c.geom2])
    ]
    if not depths:
        raise ConfigError(f"the part met no wall along {math.degrees(angle):.1f}°")
    return float(data.qpos[joint.qposadr[0]]), max(depths)


def probe_play(
    cfg: SceneConfig, directions: int = 16, force: float = PROBE_FORCE, depth: float | None = None
) -> PlayProfile:
    """The clearance probe in the MuJoCo scene of ``cfg``: the part (peg or gear), held
    axis-aligned on one slide joint ``depth`` (default: half the fit's depth) into its fit,
    centred, is pushed with ``force`` along each of ``directions`` angles in turn; where it
    comes to rest against the wall is its free travel along that angle."""
    depth = cfg.slave.fit.depth / 2.0 if depth is None else depth
    model, angles = _probe_model(cfg, depth), probe_angles(directions)
    data = mujoco.MjData(model)
    pushes = np.array([_push(model, data, a, force) for a in angles])
    return PlayProfile(angles, pushes[:, 0], float(pushes[:, 1].max()))
