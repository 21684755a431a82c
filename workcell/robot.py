"""The robot boundary: what the skill graph, data collection and evaluation need of a cell.

The paper ran on a real UR5; here :class:`~workcell.workcell.Workcell` (MuJoCo) implements
:class:`Robot`. A hardware backend implements the same members, for a UR5e e.g. through
``ur-rtde``: ``tcp_pose`` from ``RTDEReceiveInterface.getActualTCPPose`` (axis-angle to a
:class:`Pose`), ``joint_positions`` / ``joint_velocities`` from ``getActualQ`` / ``getActualQd``,
``wrench`` from the wrist sensor (``getActualTCPForce`` or an FT-300's stream) zeroed by
``tare`` (``zeroFtSensor``), ``step`` / ``step_policy`` running eq. 1's admittance at 120 Hz and
sending ``speedJ`` (the controller of :mod:`workcell.controller` is hardware-independent),
``set_gripper`` through the 2F-85's URCap, ``render`` / ``camera`` from the two calibrated
cameras, ``time`` from the controller's clock, and ``wrench_watch`` updated at every tick.

What only a simulator can answer stays outside the protocol and is named where it is read:
the board's, object's and seat's true poses (the oracle pose source, the classroom's reward,
the ground-truth verdict of an evaluation), ``slip`` (a real cell would watch the gripper's
object detection and the finger position instead) and ``diverged``.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from workcell.cameras import CameraModel
from workcell.controller import SetpointSource
from workcell.maths.spatial import Pose
from workcell.maths.wrench import WrenchWatch


@runtime_checkable
class Robot(Protocol):
    """A UR-class arm with a wrist F/T sensor, a parallel gripper and two cameras."""

    #: The wrench low-passed at every controller tick, as the safety monitors and c4 read it.
    wrench_watch: WrenchWatch

    @property
    def time(self) -> float:
        """Seconds on the controller's clock."""
        ...

    @property
    def policy_period(self) -> float:
        """Seconds of one policy step."""
        ...

    def tcp_pose(self) -> Pose:
        """``X``: the tool-centre point in the base frame."""
        ...

    def joint_positions(self) -> np.ndarray: ...

    def joint_velocities(self) -> np.ndarray: ...

    def wrench(self) -> np.ndarray:
        """``F``: the zeroed external wrench on the tool, base frame, moment about the TCP."""
        ...

    def tare(self) -> None:
        """Zero the wrist sensor (in free space, at rest)."""
        ...

    def step(self, setpoint: SetpointSource, ticks: int = 1) -> None:
        """Track a compliant setpoint (eq. 1) for ``ticks`` controller periods (120 Hz)."""
        ...

    def step_policy(self, setpoint: SetpointSource) -> None:
        """One policy step (5 Hz) of controller periods."""
        ...

    def set_gripper(self, closed: bool, stroke: float = 1.0) -> None: ...

    def camera(self, name: str) -> CameraModel:
        """Intrinsics and extrinsics of the eye-to-hand or the eye-in-hand camera."""
        ...

    def render(self, name: str, width: int | None = None, height: int | None = None) -> np.ndarray:
        """An RGB image of camera ``name``."""
        ...
