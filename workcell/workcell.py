"""``Workcell``: the one stateful wrapper around the MuJoCo model and data.

It owns the simulation and exposes what a real cell's driver would: reset, place the board,
command the compliance controller (eq. 1) at 120 Hz, step at the policy rate (5 Hz), read the
zeroed wrist wrench and the tool pose, and render either camera. Everything that decides (the
skill graph, planner, residual policy) lives in ``policy/`` and talks to this API only.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import mujoco
import numpy as np

from workcell import scene as sc
from workcell.cameras import CameraModel, CameraRenderer, camera_model
from workcell.controller import ComplianceController, ControllerConfig, Setpoint, SetpointSource
from workcell.errors import ConfigError
from workcell.kinematics import site_jacobian, site_pose, solve_ik
from workcell.maths.spatial import Pose, rpy_to_matrix
from workcell.maths.wrench import Payload, WrenchWatch, WrenchZero, low_pass_gain

TickObserver = Callable[["Workcell", Setpoint], None]

#: Tool pointing straight down (TCP z along −world z), fingers closing along world x (TCP y).
TOOL_DOWN = rpy_to_matrix(np.pi, 0.0, np.pi / 2)

#: MuJoCo's warnings for a state it had to reset (mj_checkPos / mj_checkVel / mj_checkAcc).
DIVERGENCE_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC,
)


@dataclass(frozen=True)
class GraspConfig:
    """Where the slave object sits in the hand: its frame origin (leading face centre) lies
    ``depth`` beyond the TCP (pinch point) along the approach axis."""

    depth: float

    @property
    def object_in_tcp(self) -> Pose:
        """Object frame in the TCP frame: axis opposite to the approach, origin ``depth`` ahead."""
        return Pose(np.array([0.0, 0.0, self.depth]), rpy_to_matrix(np.pi, 0.0, 0.0))


@dataclass(frozen=True)
class WorkcellConfig:
    scene: sc.SceneConfig = field(default_factory=sc.SceneConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    policy_rate_hz: float = 5.0
    home: tuple[float, float, float] = (0.3, -0.33, 0.32)
    grasp: GraspConfig | None = None
    #: Cut-off (Hz) of the first-order low-pass through which the safety monitors and c4 read
    #: the wrench at every controller tick (:class:`WrenchWatch`). A stiff seat rings at about
    #: 14–15 Hz (baseline 1: −4 … 26 N from tick to tick, ``bench/wrench_filter.py``); at 5 Hz
    #: (τ = 32 ms) a force held for one policy step (200 ms) is read to within 0.2 %, and a
    #: 15 Hz ringing at a third of its amplitude.
    wrench_cutoff_hz: float = 5.0

    def __post_init__(self) -> None:
        ratio = self.controller.rate_hz / self.policy_rate_hz
        if abs(ratio - round(ratio)) > 1e-9 or ratio < 1:
            raise ConfigError("controller rate must be an integer multiple of the policy rate")
        sub = 1.0 / (self.controller.rate_hz * self.scene.physics.timestep)
        if abs(sub - round(sub)) > 1e-6 or sub < 1:
            raise ConfigError("physics rate must be an integer multiple of the controller rate")

    @property
    def grasp_config(self) -> GraspConfig:
        return self.grasp or GraspConfig(depth=self.scene.slave.grasp_depth)

    @property
    def substeps(self) -> int:
        return round(1.0 / (self.controller.rate_hz * self.scene.physics.timestep))

    @property
    def ticks_per_policy_step(self) -> int:
        return round(self.controller.rate_hz / self.policy_rate_hz)

    @property
    def home_pose(self) -> Pose:
        return Pose(np.array(self.home), TOOL_DOWN)


@dataclass(frozen=True)
class SettledGrasp:
    """The gripper's closed state on the object, found once and restored at every reset."""

    gripper_qpos_idx: np.ndarray
    gripper_qpos: np.ndarray
    object_in_tcp: Pose


@dataclass(frozen=True)
class SlipState:
    """How far the object has moved in the hand since the grasp settled."""

    offset: float  # m, translation of the object relative to the TCP
    angle: float  # rad
    in_hand: bool  # both fingers still touch the object

    @property
    def slipped_out(self) -> bool:
        return not self.in_hand


class Workcell:
    """The simulated cell. One instance per (task, board mode); reset between trials."""

    def __init__(self, cfg: WorkcellConfig | None = None) -> None:
        self.cfg = cfg or WorkcellConfig()
        self.model = sc.build_model(self.cfg.scene)
        self.data = mujoco.MjData(self.model)
        self.controller = ComplianceController(self.cfg.controller)
        m = self.model
        self._arm_qpos = np.array([m.joint(j).qposadr[0] for j in sc.ARM_JOINTS])
        self._arm_dofs = np.array([m.joint(j).dofadr[0] for j in sc.ARM_JOINTS])
        self._act_servo = np.array([m.actuator(f"{j}_servo").id for j in sc.ARM_JOINTS])
        self._act_grip = m.actuator(sc.GRIPPER_PREFIX + "fingers_actuator").id
        self._tcp = m.site(sc.TCP_SITE).id
        self._ft = m.site(sc.FT_SITE).id
        self._f_adr = m.sensor("ft_force").adr[0]
        self._t_adr = m.sensor("ft_torque").adr[0]
        self._board_site = m.site("board_origin").id
        self._object_site = m.site("object_tip").id
        self._object_body = m.body("object").id
        #: The sites of the frames a recording logs at every sample: TCP, object, board.
        self.frame_sites = np.array([self._tcp, self._object_site, self._board_site])
        self._board_body = m.body("board").id
        self._pad_bodies = {m.body(sc.GRIPPER_PREFIX + f"{s}_pad").id for s in ("left", "right")}
        self._gripper_bodies = self._subtree(m.body(sc.GRIPPER_PREFIX + "base_mount").id)
        self._renderers: dict[tuple[int, int], CameraRenderer] = {}
        #: Applied to every rendered image (e.g. a scene's camera noise); None: images as drawn.
        self.image_filter: Callable[[np.ndarray], np.ndarray] | None = None
        self._jac = np.empty((6, m.nv))
        #: Called after every controller tick with the setpoint that was tracked: viewers,
        #: recorders and real-time pacing subscribe here.
        self.observers: list[TickObserver] = []
        self._raw_wrench = np.zeros(6)
        self._zero: WrenchZero | None = None
        #: What the safety monitors and c4 read: the wrench low-passed at every tick.
        self.wrench_watch = WrenchWatch(
            low_pass_gain(self.cfg.wrench_cutoff_hz, self.cfg.controller.rate_hz)
        )
        self._home_q = solve_ik(
            m,
            self._tcp,
            self.cfg.home_pose,
            np.array([0.0, -1.9, 1.9, -1.57, -1.57, 0.0]),
            self._arm_qpos,
            self._arm_dofs,
        )
        self._home_q = self._central_branch(self._home_q)
        self._grasp = self._settle_grasp()
        self._grasp_ref = self._grasp.object_in_tcp
        self.reset()

    # ------------------------------------------------------------------ set-up
    def _central_branch(self, q: np.ndarray) -> np.ndarray:
        """The same arm pose with each joint wrapped by 2π towards the middle of its range, so
        that any later rotation of up to π stays inside the limits (the UR5e joints turn ±2π)."""
        lo, hi = self.model.jnt_range[self.model.dof_jntid[self._arm_dofs]].T
        mid: np.ndarray = (lo + hi) / 2
        wrapped = q - 2 * np.pi * np.round((q - mid) / (2 * np.pi))
        return np.clip(wrapped, lo, hi)

    def _subtree(self, root: int) -> set[int]:
        ids = {root}
        for b in range(self.model.nbody):
            parent = b
            while parent > 0 and parent not in ids:
                parent = self.model.body_parentid[parent]
            if parent in ids:
                ids.add(b)
        return ids

    def _set_arm(self, q: np.ndarray) -> None:
        self.data.qpos[self._arm_qpos] = q
        self.data.qvel[self._arm_dofs] = 0.0
        self.data.act[self.model.actuator_actadr[self._act_servo]] = q

    def set_object_pose(self, pose: Pose) -> None:
        """Teleport the slave object (at rest), e.g. to put it aside on the table."""
        self._set_object_pose(pose)
        mujoco.mj_forward(self.model, self.data)

    def _set_object_pose(self, pose: Pose) -> None:
        adr = self.model.joint("object_free").qposadr[0]
        vadr = self.model.joint("object_free").dofadr[0]
        self.data.qpos[adr : adr + 3] = pose.p
        self.data.qpos[adr + 3 : adr + 7] = pose.quat
        self.data.qvel[vadr : vadr + 6] = 0.0

    def _hold_still(self, seconds: float) -> None:
        self.data.ctrl[self._act_servo] = 0.0
        mujoco.mj_step(
            self.model, self.data, nstep=max(1, round(seconds / self.model.opt.timestep))
        )

    def _settle_grasp(self) -> SettledGrasp:
        """Close the real gripper on the object once (gravity off while the fingers close),
        let it settle under gravity, and keep the resulting state to restore at every reset."""
        mujoco.mj_resetData(self.model, self.data)
        self._set_arm(self._home_q)
        mujoco.mj_forward(self.model, self.data)
        self._set_object_pose(self.tcp_pose() @ self.cfg.grasp_config.object_in_tcp)
        gravity = self.model.opt.gravity.copy()
        self.model.opt.gravity[:] = 0.0
        self.data.ctrl[self._act_grip] = 255.0
        self._hold_still(0.6)
        self.model.opt.gravity[:] = gravity
        self._hold_still(0.4)
        mujoco.mj_forward(self.model, self.data)
        grip = np.array(sorted(self._gripper_qpos_indices()))
        return SettledGrasp(
            grip, self.data.qpos[grip].copy(), self.tcp_pose().inverse() @ self.object_pose()
        )

    def _gripper_qpos_indices(self) -> list[int]:
        m = self.model
        return [m.jnt_qposadr[j] for j in range(m.njnt) if m.jnt_bodyid[j] in self._gripper_bodies]

    # ------------------------------------------------------------------ episode control
    def reset(self, board_xyrz: tuple[float, float, float] | None = None) -> None:
        """Arm at home holding the object in its settled grasp; board at ``board_xyrz``."""
        mujoco.mj_resetData(self.model, self.data)
        self._set_arm(self._home_q)
        self.data.qpos[self._grasp.gripper_qpos_idx] = self._grasp.gripper_qpos
        self.data.ctrl[self._act_grip] = 255.0
        self.place_board(*(board_xyrz or self.cfg.scene.board_xyrz))
        mujoco.mj_forward(self.model, self.data)
        self._set_object_pose(self.tcp_pose() @ self._grasp.object_in_tcp)
        self._hold_still(0.25)
        self.controller.reset()
        self._raw_wrench = self._read_raw()
        self.reference_grasp()
        self.tare()

    def place_board(self, x: float, y: float, rz: float) -> None:
        """Put the board's frame O at ``(x, y, z_con, 0, 0, rz)`` (teleport; the robot's own
        pick-and-place lives in the collection skill)."""
        pose = Pose(
            np.array([x, y, self.cfg.scene.resolved_board.z_con]), rpy_to_matrix(0.0, 0.0, rz)
        )
        if self.cfg.scene.board_mode is sc.BoardMode.FREE:
            j = self.model.joint("board_free")
            self.data.qpos[j.qposadr[0] : j.qposadr[0] + 3] = pose.p
            self.data.qpos[j.qposadr[0] + 3 : j.qposadr[0] + 7] = pose.quat
            self.data.qvel[j.dofadr[0] : j.dofadr[0] + 6] = 0.0
        else:
            self.model.body_pos[self._board_body] = pose.p
            self.model.body_quat[self._board_body] = pose.quat
        mujoco.mj_forward(self.model, self.data)

    def set_gripper(self, closed: bool, stroke: float = 1.0) -> None:
        """Close the fingers, or open them by ``stroke`` of their full 85 mm stroke (like a
        2F-85's position command: 0.42 leaves about 36 mm between the pads)."""
        if not 0.0 < stroke <= 1.0:
            raise ConfigError("gripper stroke must be in (0, 1]")
        self.data.ctrl[self._act_grip] = 255.0 if closed else 255.0 * (1.0 - stroke)

    # ------------------------------------------------------------------ stepping
    @property
    def time(self) -> float:
        return float(self.data.time)

    @property
    def policy_period(self) -> float:
        """Seconds of one policy step (5 Hz: 0.2 s)."""
        return self.cfg.ticks_per_policy_step / self.cfg.controller.rate_hz

    def _read_raw(self, sensordata: np.ndarray | None = None) -> np.ndarray:
        s = self.data.sensordata if sensordata is None else sensordata
        return np.concatenate([s[self._f_adr : self._f_adr + 3], s[self._t_adr : self._t_adr + 3]])

    def step(self, setpoint: SetpointSource, ticks: int = 1) -> None:
        """Run ``ticks`` controller periods (120 Hz); the wrench is averaged over each period,
        as a sensor sampling at the physics rate would deliver it to the controller."""
        n = self.cfg.substeps
        for _ in range(ticks):
            sp = setpoint(self.time) if callable(setpoint) else setpoint
            J = site_jacobian(self.model, self.data, self._tcp, self._arm_dofs, self._jac)
            qdot = self.controller.step(self.tcp_pose(), J, self.wrench(), sp)
            self.data.ctrl[self._act_servo] = qdot
            acc = np.zeros(self.model.nsensordata)
            for _ in range(n):
                mujoco.mj_step(self.model, self.data)
                acc += self.data.sensordata
            # A substep that diverged (MuJoCo then resets the state) leaves NaN in the sum:
            # the reading of the reset state stands in, so no NaN reaches a policy or a plot.
            finite = np.isfinite(acc).all()
            self._raw_wrench = self._read_raw(acc / n if finite else None)
            self.wrench_watch.update(self.wrench())
            for observer in self.observers:
                observer(self, sp)

    def step_policy(self, setpoint: SetpointSource) -> None:
        """One policy step (5 Hz): the controller runs underneath at 120 Hz."""
        self.step(setpoint, self.cfg.ticks_per_policy_step)

    # ------------------------------------------------------------------ sensing
    def tcp_pose(self) -> Pose:
        """``X``: the tool-centre-point (gripper pinch point) pose in the base frame."""
        return site_pose(self.data, self._tcp)

    def object_pose(self) -> Pose:
        return site_pose(self.data, self._object_site)

    def board_pose(self) -> Pose:
        """True pose of the board frame O (the simulator's ground truth)."""
        return site_pose(self.data, self._board_site)

    def fit_frames(self) -> tuple[Pose, Pose]:
        """True entry and seat frames of the fit (where the object frame is at the entrance and
        when fully inserted), oriented like the board."""
        return (
            site_pose(self.data, self.model.site("entry").id),
            site_pose(self.data, self.model.site("seat").id),
        )

    def tcp_for_object(self, object_pose: Pose) -> Pose:
        """The TCP pose that puts the held object at ``object_pose``, given the current grasp."""
        return object_pose @ (self.tcp_pose().inverse() @ self.object_pose()).inverse()

    def teleport_tcp(self, pose: Pose) -> None:
        """Put the arm (and the object, if in its hand) at a TCP pose by IK, at rest. For setting
        up scenes and snapshots in free space; motion that matters goes through :meth:`step`."""
        held = self._touches_both_pads()
        grasp = self.tcp_pose().inverse() @ self.object_pose()
        q = solve_ik(
            self.model, self._tcp, pose, self.joint_positions(), self._arm_qpos, self._arm_dofs
        )
        self._set_arm(q)
        mujoco.mj_forward(self.model, self.data)
        if held:
            self._set_object_pose(self.tcp_pose() @ grasp)
            mujoco.mj_forward(self.model, self.data)
        self.controller.reset()

    def joint_positions(self) -> np.ndarray:
        return self.data.qpos[self._arm_qpos].copy()

    def joint_velocities(self) -> np.ndarray:
        return self.data.qvel[self._arm_dofs].copy()

    def arm_jacobian(self) -> np.ndarray:
        return site_jacobian(self.model, self.data, self._tcp, self._arm_dofs)

    def payload(self) -> Payload:
        """Mass and centre of mass below the sensor: gripper links plus the object if held."""
        bodies = set(self._gripper_bodies)
        if self._touches_both_pads():
            bodies.add(self._object_body)
        masses = self.model.body_mass[list(bodies)]
        coms = self.data.xipos[list(bodies)]
        com_world = masses @ coms / masses.sum()
        R = self.data.site_xmat[self._ft].reshape(3, 3)
        return Payload(float(masses.sum()), R.T @ (com_world - self.data.site_xpos[self._ft]))

    def tare(self) -> None:
        """Zero the wrist sensor (call in free space, at rest), like a UR's 'zero F/T sensor'."""
        R = self.data.site_xmat[self._ft].reshape(3, 3)
        self._zero = WrenchZero.tare(self._raw_wrench, self.payload(), R)
        self.wrench_watch.reset()

    def wrench(self) -> np.ndarray:
        """``F``: external wrench on the tool, base frame, moment about the TCP (zeroed)."""
        R = self.data.site_xmat[self._ft].reshape(3, 3)
        assert self._zero is not None, "reset() tares the sensor"
        return self._zero.external_at(
            self._raw_wrench, R, self.data.site_xpos[self._ft], self.data.site_xpos[self._tcp]
        )

    def reference_grasp(self) -> None:
        """Take the object's present pose in the hand as the grasp :meth:`slip` measures from:
        at reset, and after the robot has put the object down and grasped it again."""
        self._grasp_ref = self.tcp_pose().inverse() @ self.object_pose()

    def diverged(self) -> bool:
        """Whether the physics blew up since the last reset: MuJoCo then warns (NaN, Inf or a
        huge value in qpos, qvel or qacc) and resets the state itself, so what follows would
        no longer be the trial that was running."""
        return any(self.data.warning[w].number > 0 for w in DIVERGENCE_WARNINGS)

    def slip(self) -> SlipState:
        """Object motion in the hand since the grasp was referenced; whether both fingers
        still hold it."""
        rel = self.tcp_pose().inverse() @ self.object_pose()
        offset, angle = self._grasp_ref.distance(rel)
        return SlipState(offset, angle, self._touches_both_pads())

    def contact_force_on_tool(self) -> np.ndarray:
        """Ground truth from MuJoCo's contact solver: the total force (world frame) that the rest
        of the world exerts on the tool (gripper and held object) through contacts."""
        tool = self._gripper_bodies | {self._object_body}
        body = self.model.geom_bodyid
        total = np.zeros(3)
        f6 = np.zeros(6)
        for i in range(self.data.ncon):
            c = self.data.contact[i]
            in1, in2 = body[c.geom1] in tool, body[c.geom2] in tool
            if in1 == in2:
                continue
            mujoco.mj_contactForce(self.model, self.data, i, f6)
            f_world = c.frame.reshape(3, 3).T @ f6[:3]  # force of geom1 on geom2
            total += f_world if in2 else -f_world
        return total

    def holds(self, body: str) -> bool:
        """Whether both finger pads touch the body named ``body`` (``object``, ``board``)."""
        return self._touches_both_pads(self.model.body(body).id)

    def _touches_both_pads(self, held: int | None = None) -> bool:
        held = self._object_body if held is None else held
        bodies = self.model.geom_bodyid[self.data.contact.geom[: self.data.ncon]]  # (ncon, 2)
        with_held = bodies[(bodies == held).any(axis=1)]
        return self._pad_bodies <= set(with_held.ravel().tolist())

    # ------------------------------------------------------------------ cameras
    def camera(self, name: str) -> CameraModel:
        cc = self.cfg.scene.eye_to_hand if name == sc.EYE_TO_HAND else self.cfg.scene.eye_in_hand
        return camera_model(self.model, self.data, name, cc.width, cc.height)

    def render(self, name: str, width: int | None = None, height: int | None = None) -> np.ndarray:
        """RGB image ``(H, W, 3)`` uint8 of ``eye_to_hand`` or ``eye_in_hand``."""
        cam = self.camera(name)
        size = (width or cam.width, height or cam.height)
        if size not in self._renderers:
            self._renderers[size] = CameraRenderer(self.model, *size)
        image = self._renderers[size].render(self.data, name, sc.CAMERA_GEOM_GROUPS[name])
        return image if self.image_filter is None else self.image_filter(image)

    def close(self) -> None:
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()

    def __enter__(self) -> Workcell:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
