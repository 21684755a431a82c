"""Pick-and-place node bodies for the skill graph (eq. A-1), as embodied data collection runs it.

Four motions, each a node whose ``step`` is one policy step (5 Hz) with the compliance controller
(eq. 1) underneath and whose condition says when it is done:

- :class:`Move`: contact-free, stiff minimum-jerk segments (eq. 6) — up from where the tool is,
  across, down onto the target — until the TCP is within tolerance of it;
- :class:`GuardedDescent`: down at a slow speed until the wrist feels the contact (``F_z`` rises
  by a threshold), checked at the controller's rate, so that where it stops does not depend on
  knowing exactly how far down the support is;
- :class:`Grip`: close or open the fingers with the tool held still, until they hold (or have let
  go of) the body;
- :class:`Tare`: re-zero the wrist sensor at rest in free space after the payload changed.

The nodes share a context with ``cell``, ``motion`` (:class:`MotionConfig`), ``holding`` (the
body in the hand: ``object``, ``board`` or None), ``grip_ref`` (its pose in the hand at the
grip), ``contacts`` (the TCP pose where each guarded descent felt the contact, by node name)
and, for the monitors (:func:`held_monitor`, deployment's force monitor), ``limits`` and
``peak_force``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from policy.skills.coarse_planner import Segment, Trajectory, interpolate, min_jerk_duration
from policy.skills.skill_graph import Abort, Check, Outcome
from workcell.controller import Setpoint
from workcell.errors import ConfigError
from workcell.maths.spatial import Pose

Vec6 = tuple[float, float, float, float, float, float]
UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class MotionConfig:
    """Speeds, heights, thresholds and gains of the pick-and-place motions."""

    speed: float = 0.25  # m/s, peak of a contact-free move (empty hand, or the object)
    carry_speed: float = 0.2  # m/s, peak with the board in the hand
    turn_rate: float = 1.0  # rad/s, peak rotation of a move
    lift: float = 0.08  # m: rise above a pick, place or park pose before moving across
    hover: float = 0.015  # m above the expected contact where a guarded descent starts
    descent_speed: float = 0.01  # m/s
    descent_margin: float = 0.015  # m past the expected contact a guarded descent gives up
    contact_rise: float = 5.0  # N of F_z rise that ends a guarded descent …
    contact_ticks: int = 3  # … held for this many controller ticks (25 ms)
    grip_time: float = 0.6  # s for the fingers to close or open
    open_stroke: float = 0.42  # of the 85 mm: ~36 mm between the pads, clear of the gear's shaft
    regrip_tolerance: float = 0.0002  # m the closing fingers may push the tool up the object
    reach: tuple[float, float] = (0.001, math.radians(1.0))  # precise moves: E_th
    loose: tuple[float, float] = (0.01, math.radians(3.0))  # before the sensor is re-zeroed
    rest_speed: float = 0.002  # rad/s: the arm's joints are at rest below this
    K: Vec6 = (3000.0, 3000.0, 3000.0, 80.0, 80.0, 80.0)  # K_cf of eq. 6
    #: A guarded descent: soft along z; ``guided`` (into a sleeve or onto a post) also soft
    #: and lightly damped laterally, so that a chamfer can move the object sideways before
    #: the vertical force reaches the contact threshold; otherwise (the board onto the table)
    #: as stiff laterally as a move, so that the table's friction does not push it aside.
    K_descent: Vec6 = (3000.0, 3000.0, 1000.0, 80.0, 80.0, 80.0)
    K_guided: Vec6 = (1000.0, 1000.0, 1000.0, 80.0, 80.0, 80.0)
    B_guided: Vec6 = (150.0, 150.0, 1000.0, 5.0, 5.0, 5.0)
    #: Admittance damping B while the hand touches something: the fingers closing on a board
    #: that rests on the table make a stiff contact chain, against which the 120 Hz force loop
    #: rings (tens of newtons) with the default B (``workcell.controller.Setpoint``).
    B_contact: Vec6 = (1000.0, 1000.0, 1000.0, 5.0, 5.0, 5.0)

    def __post_init__(self) -> None:
        speeds = (self.speed, self.carry_speed, self.turn_rate, self.descent_speed)
        if min(speeds) <= 0 or self.contact_rise <= 0 or self.grip_time <= 0:
            raise ConfigError("motion: speeds, contact rise and grip time must be positive")
        if self.hover <= 0 or self.descent_margin <= 0:
            raise ConfigError("motion: a descent must start above its contact and reach past it")


def raised(pose: Pose, height: float) -> Pose:
    return Pose(pose.p + height * UP, pose.R)


def transit(
    start: Pose, goal: Pose, lift: float, approach: float, cfg: MotionConfig, speed: float
) -> Trajectory:
    """``start`` → up by ``lift`` → above ``goal`` by ``approach`` → ``goal``: minimum-jerk
    segments (eq. 6), the vertical ones at a third of the speed, as the coarse planner's final
    approach; segments of no length are left out."""
    via = [start, raised(start, lift), raised(goal, approach), goal]
    peaks = (speed / 3, speed, speed / 3)
    segments = []
    for a, b, peak in zip(via, via[1:], peaks, strict=False):
        dp, dr = a.distance(b)
        if dp > 1e-6 or dr > 1e-6:
            duration = max(min_jerk_duration(a, b, peak, 0.3), 1.875 * dr / cfg.turn_rate)
            segments.append(Segment(a, b, duration))
    return Trajectory(tuple(segments) or (Segment(start, goal, 0.3),))


def _at_rest(ctx: Any) -> bool:
    return float(np.max(np.abs(ctx.cell.joint_velocities()))) < ctx.motion.rest_speed


class Move:
    """Contact-free motion to ``target(ctx)`` (:func:`transit`) at the motion's speed (``carry``:
    the speed with the board; ``slow``: a third of it, as for a straight lift out of a sleeve,
    where a fast pull would turn the object in the hand); condition: the trajectory has run out
    and the TCP is within tolerance (``precise``: E_th; else the looser one a move right after
    a change of payload needs, before the sensor is re-zeroed)."""

    condition_name = "reached"

    def __init__(
        self,
        name: str,
        target: Callable[[Any], Pose],
        lift: float = 0.0,
        approach: float = 0.0,
        precise: bool = True,
        carry: bool = False,
        slow: bool = False,
    ) -> None:
        self.name, self.target, self.lift, self.approach = name, target, lift, approach
        self.precise, self.carry, self.slow = precise, carry, slow
        self.max_steps = 100

    def enter(self, ctx: Any) -> None:
        m = ctx.motion
        speed = (m.carry_speed if self.carry else m.speed) / (3.0 if self.slow else 1.0)
        start = ctx.cell.tcp_pose()
        self.tau = transit(start, self.target(ctx), self.lift, self.approach, m, speed)
        self.t0 = ctx.cell.time
        self.max_steps = math.ceil(5 * self.tau.duration) + 25

    def step(self, ctx: Any) -> None:
        tau, t0, K = self.tau, self.t0, ctx.motion.K
        ctx.cell.step_policy(lambda t: Setpoint(tau.at(t - t0), K=K))

    def condition(self, ctx: Any) -> Check:
        dp, dr = ctx.cell.tcp_pose().distance(self.tau.end)
        tol = ctx.motion.reach if self.precise else ctx.motion.loose
        over = ctx.cell.time - self.t0 >= self.tau.duration
        return Check(over and dp <= tol[0] and dr <= tol[1], {"dp": dp, "dr": dr})


class GuardedDescent:
    """Straight down at the constant descent speed until ``F_z`` has stayed risen by the
    contact threshold over its value at the start for ``contact_ticks`` controller ticks (a
    touch on a chamfer that then guides the object aside is not the contact); the tool then
    holds where it felt the contact (kept in ``ctx.contacts``). The contact is expected
    ``hover`` below the start, give or take the descent margin: none by then, the node times
    out; one sooner, something is in the way (a peg on the rim of its sleeve) and the run
    aborts. Condition: contact."""

    condition_name = "contact"

    def __init__(self, name: str, hover: float, guided: bool = False) -> None:
        self.name, self.hover, self.guided, self.max_steps = name, hover, guided, 1

    def enter(self, ctx: Any) -> None:
        m, cell = ctx.motion, ctx.cell
        self.start, depth = cell.tcp_pose(), self.hover + m.descent_margin
        self.end, self.duration = raised(self.start, -depth), depth / m.descent_speed
        self.t0, self.f0, self.contact, self.rise = cell.time, float(cell.wrench()[2]), None, 0.0
        self.pressed = 0
        self.max_steps = math.ceil(5 * self.duration) + 2

    def step(self, ctx: Any) -> None:
        cell, m = ctx.cell, ctx.motion
        K, B = (m.K_guided, m.B_guided) if self.guided else (m.K_descent, m.B_contact)
        for _ in range(cell.cfg.ticks_per_policy_step):
            s = (cell.time - self.t0) / self.duration
            X_d = self.contact or interpolate(self.start, self.end, min(1.0, s))
            cell.step(Setpoint(X_d, K=K, B=B))
            rise = float(cell.wrench()[2]) - self.f0
            self.pressed = self.pressed + 1 if rise > m.contact_rise else 0
            if self.contact is None and self.pressed >= m.contact_ticks:
                self.contact = ctx.contacts[self.name] = cell.tcp_pose()
                self.rise = rise

    def condition(self, ctx: Any) -> Check:
        travel = float(self.start.p[2] - ctx.cell.tcp_pose().p[2])
        if self.contact is not None and travel < self.hover - ctx.motion.descent_margin:
            early = 1e3 * (self.hover - travel)
            raise Abort(Outcome.BLOCKED, f"contact {early:.1f} mm above where it was expected")
        return Check(self.contact is not None, {"F_z_rise": self.rise, "travel": travel})


class Grip:
    """Close (``closed``) or open the fingers on ``body`` with the tool held where it is.

    Closing on an object that stands on a support pushes the tool up along it (the 2F-85's pads
    travel towards the fingertips as they close); with ``settle`` the robot, which feels that
    rise in its own pose, opens and closes again that much lower, so that the object sits in the
    hand as deep as before it was put down. Condition: the fingers have had their time and hold
    (or have let go of) ``body``; if they do not, the run aborts. A closed grip becomes the
    reference that :func:`held_monitor` (and the cell's slip, for the object) measure from.
    """

    condition_name = "gripped"

    def __init__(self, name: str, closed: bool, body: str, settle: bool = False) -> None:
        self.name, self.closed, self.body, self.settle = name, closed, body, settle
        self.max_steps = 40

    def enter(self, ctx: Any) -> None:
        self.X = ctx.cell.tcp_pose()
        if not self.closed:
            ctx.holding = None
        self._actuate(ctx, "close" if self.closed else "open")

    def _actuate(self, ctx: Any, phase: str) -> None:
        if phase != "done":
            ctx.cell.set_gripper(phase.endswith("close"), ctx.motion.open_stroke)
        self.phase, self.t0 = phase, ctx.cell.time

    def step(self, ctx: Any) -> None:
        cell = ctx.cell
        cell.step_policy(Setpoint(self.X, K=ctx.motion.K, B=ctx.motion.B_contact))
        if cell.time - self.t0 < ctx.motion.grip_time:
            return
        rise = float(cell.tcp_pose().p[2] - self.X.p[2])
        if self.phase == "close" and self.settle and rise > ctx.motion.regrip_tolerance:
            self.X = raised(self.X, -rise)
            self._actuate(ctx, "reopen")
        elif self.phase == "reopen":
            self._actuate(ctx, "reclose")
        else:
            self._actuate(ctx, "done")

    def condition(self, ctx: Any) -> Check:
        cell = ctx.cell
        holds = cell.holds(self.body)
        done = self.phase == "done"
        if done and holds != self.closed:
            verb = "grasp" if self.closed else "let go of"
            raise Abort(Outcome.SLIP, f"the fingers did not {verb} the {self.body}")
        if done and self.closed:
            ctx.holding, ctx.grip_ref = self.body, _in_hand(ctx, self.body)
            if self.body == "object":
                cell.reference_grasp()
        return Check(done, {"holds": holds, "phase": self.phase})


class Tare:
    """Hold still and re-zero the wrist sensor once the arm is at rest (a UR's 'zero F/T
    sensor' after a payload change); condition: zeroed."""

    condition_name = "zeroed"

    def __init__(self, name: str) -> None:
        self.name, self.max_steps = name, 10

    def enter(self, ctx: Any) -> None:
        self.X, self.zeroed = ctx.cell.tcp_pose(), False

    def step(self, ctx: Any) -> None:
        ctx.cell.step_policy(Setpoint(self.X, K=ctx.motion.K))
        if _at_rest(ctx):
            ctx.cell.tare()
            self.zeroed = True

    def condition(self, ctx: Any) -> Check:
        return Check(self.zeroed, {"F": float(np.linalg.norm(ctx.cell.wrench()[:3]))})


def _in_hand(ctx: Any, body: str) -> Pose:
    """The simulator's pose of ``body`` in the TCP frame (for the monitor, not the robot)."""
    cell = ctx.cell
    pose = cell.board_pose() if body == "board" else cell.object_pose()
    return cell.tcp_pose().inverse() @ pose


def held_monitor(ctx: Any) -> None:
    """Abort when what the hand should hold has moved more than ``limits.max_slip`` in it since
    the grip (the object: also when it is no longer between both fingers; the board's pinch
    on the pads' lower edges loses a pad's contact now and then as it touches the table)."""
    if ctx.holding is None:
        return
    if ctx.holding == "object":
        slip = ctx.cell.slip()
        moved, lost = slip.offset, slip.slipped_out
    else:
        moved, lost = ctx.grip_ref.distance(_in_hand(ctx, "board"))[0], False
    if lost or moved > ctx.limits.max_slip:
        what = "left the hand" if lost else f"moved {1000 * moved:.1f} mm in the hand"
        raise Abort(Outcome.SLIP, f"the {ctx.holding} {what}", {"slip": moved})
