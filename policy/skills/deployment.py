"""Deployment (Alg. 1): the skill graph's node bodies for running a trial in the cell.

n1 asks a pose source for the board pose ``X_O`` (eq. 4) and checks c1; n2 plans the coarse
operation (eq. 6, 7) from the taught key poses; n3 tracks the stiff contact-free trajectory to
the bottleneck until c3; n4 tracks the compliant contact-rich trajectory with the residual's
desired wrench ``F_d`` on top (eq. 8) until c4. Pose sources and residuals are pluggable: an
oracle and no residual here; the detector and the SAC residual plug into the same slots.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from policy.skills.coarse_planner import CoarsePlan, PlannerConfig, plan_coarse_operation
from policy.skills.skill_graph import Abort, Check, Outcome, RunResult, SkillGraph, Subscriber
from policy.task.task_spec import TaskSpec
from workcell.controller import Setpoint
from workcell.maths.spatial import Pose
from workcell.workcell import Workcell


class PoseSource(Protocol):
    """Global perception: the board pose in the base frame, or None if not found."""

    @property
    def name(self) -> str: ...

    def estimate(self, cell: Workcell, spec: TaskSpec) -> Pose | None: ...


class Residual(Protocol):
    """The residual policy π_θ of eq. 8: desired wrench ``F_d`` from the trial's state."""

    @property
    def name(self) -> str: ...

    def reset(self) -> None: ...

    def act(self, ctx: TrialContext) -> np.ndarray: ...


@dataclass
class OraclePose:
    """The simulator's ground truth, projected on the constrained part (x, y, rz only)."""

    name: str = "oracle"

    def estimate(self, cell: Workcell, spec: TaskSpec) -> Pose:
        x, y, _, _, _, rz = cell.board_pose().to_xyzrpy()
        return spec.board_pose(x, y, rz)


@dataclass
class NoResidual:
    """The base policy alone: ``F_d = 0``."""

    name: str = "none"

    def reset(self) -> None:
        pass

    def act(self, ctx: TrialContext) -> np.ndarray:
        return np.zeros(6)


@dataclass(frozen=True)
class SafetyLimits:
    """Abort conditions checked after every policy step."""

    max_force: float = 40.0  # N, norm of the contact force
    max_torque: float = 4.0  # N·m about the TCP
    max_slip: float = 0.005  # m of object motion in the hand
    cf_steps: int = 60  # policy steps (5 Hz) allowed for n3
    #: c1 takes an estimate this far outside S_uncon (m, rad) as a board at its edge, within
    #: the detector's error (p95 4.1 mm, 1.0°): without it, 4 of 100 semi-structured boards,
    #: all inside, were refused for an rz estimate 0.1–0.6° beyond the limit.
    workspace_margin: tuple[float, float] = (0.005, math.radians(1.0))
    cr_steps: int = 120  # policy steps allowed for n4 (the paper's episode length)


@dataclass
class TrialContext:
    """Everything the nodes share during one trial."""

    cell: Workcell
    spec: TaskSpec
    pose_source: PoseSource
    residual: Residual
    planner: PlannerConfig
    limits: SafetyLimits
    goal_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))  # injected error (m)
    pose_uncertainty: float = 0.0  # m: lateral range of the pose's error the planner is told
    X_O: Pose | None = None
    plan: CoarsePlan | None = None
    node_t0: float = 0.0
    peak_force: float = 0.0
    last_depth: float | None = None  # c4's depth error at the previous step of n4

    @property
    def board_estimate(self) -> Pose:
        """``X_O``, which n1 has estimated (or aborted) before any later node reads it."""
        assert self.X_O is not None, "n1 has not estimated the board pose"
        return self.X_O

    @property
    def coarse_plan(self) -> CoarsePlan:
        """``plan``, which n2 has made before any later node reads it."""
        assert self.plan is not None, "n2 has not made the coarse plan"
        return self.plan


# ---------------------------------------------------------------------- node bodies
class GlobalPerception:
    """n1: estimate ``X_O``; c1: ``X_O ∈ S_uncon``."""

    name, condition_name, max_steps = "n1_global_perception", "c1", 1

    def enter(self, ctx: TrialContext) -> None:
        ctx.X_O = None

    def step(self, ctx: TrialContext) -> None:
        ctx.X_O = ctx.pose_source.estimate(ctx.cell, ctx.spec)

    def condition(self, ctx: TrialContext) -> Check:
        if ctx.X_O is None:
            raise Abort(Outcome.OUT_OF_WORKSPACE, "board not found")
        xyzrpy = ctx.X_O.to_xyzrpy()
        x, y, rz = xyzrpy[0], xyzrpy[1], xyzrpy[5]
        inside = ctx.spec.s_uncon.contains(x, y, rz, ctx.limits.workspace_margin)
        values = {"x": float(x), "y": float(y), "rz": float(rz), "X_O": xyzrpy.tolist()}
        if not inside:
            raise Abort(Outcome.OUT_OF_WORKSPACE, "board outside S_uncon", values)
        return Check(True, values)


def planner_uncertainty(error_range: float, residual: Residual) -> float:
    """The lateral pose uncertainty the planner is told (m): the known error range, or the
    range a trained residual was trained to correct (its ``trained_range``) if that is wider,
    so that W — and the residual's observation ``R_p``, scaled by W — are what it was trained
    on."""
    return max(error_range, getattr(residual, "trained_range", 0.0))


def planning_error_range(spec: TaskSpec, pose_uncertainty: float) -> np.ndarray:
    """Eq. 7's ``E_r`` for this trial: the taught range, widened laterally (x, y) to the known
    uncertainty of the board pose, so that ``W`` and ``K_cr = F_max·diag(W)⁻¹`` let the residual's
    ``F_d ≤ F_max`` move the tool across the whole error range."""
    E_r = np.array(spec.E_r, dtype=float)
    E_r[:2] = np.maximum(E_r[:2], pose_uncertainty)
    return E_r


def plan_from(ctx: TrialContext, X_O: Pose) -> CoarsePlan:
    """Eq. 6–7's coarse operation from the tool's pose now to the bottleneck and goal of a
    board at ``X_O`` (plus any injected goal error)."""
    shifted = Pose(X_O.p + ctx.goal_offset, X_O.R)
    return plan_coarse_operation(
        ctx.cell.tcp_pose(),
        ctx.spec.in_base("bottleneck", shifted),
        ctx.spec.in_base("goal", shifted),
        planning_error_range(ctx.spec, ctx.pose_uncertainty),
        ctx.spec.F_max,
        ctx.spec.fz_seat,
        ctx.planner,
    )


class Plan:
    """n2: bottleneck and goal in B from the estimate (plus any injected goal error); c2: done."""

    name, condition_name, max_steps = "n2_plan", "c2", 1

    def enter(self, ctx: TrialContext) -> None:
        ctx.plan = None

    def step(self, ctx: TrialContext) -> None:
        ctx.plan = plan_from(ctx, ctx.board_estimate)

    def condition(self, ctx: TrialContext) -> Check:
        plan = ctx.coarse_plan
        return Check(True, {"W": plan.W.tolist(), "K_cr": plan.K_cr.tolist()})


class ContactFree:
    """n3: stiff min-jerk motion to the bottleneck (eq. 6); c3: ``|X − X_E^m| ∈ E_th``."""

    name, condition_name = "n3_contact_free", "c3"

    def __init__(self, max_steps: int) -> None:
        self.max_steps = max_steps

    def enter(self, ctx: TrialContext) -> None:
        ctx.node_t0 = ctx.cell.time

    def step(self, ctx: TrialContext) -> None:
        plan, t0 = ctx.coarse_plan, ctx.node_t0
        ctx.cell.step_policy(lambda t: Setpoint(plan.tau_cf.at(t - t0), K=plan.K_cf))

    def condition(self, ctx: TrialContext) -> Check:
        dp, dr = ctx.cell.tcp_pose().distance(ctx.coarse_plan.X_m)
        done = ctx.cell.time - ctx.node_t0 >= ctx.coarse_plan.tau_cf.duration
        holds = done and dp <= ctx.spec.E_th[0] and dr <= ctx.spec.E_th[1]
        return Check(holds, {"dp": dp, "dr": dr})


class ContactRich:
    """n4: compliant slow motion bottleneck → goal (eq. 7) plus the residual's ``F_d`` (eq. 8);
    c4: at the goal depth within E_th, laterally within W, and ``F_z > F_z^max``.

    ``base=False`` is the paper's baseline 3 (pure RL in the contact region): the compliant
    spring stays anchored at the bottleneck and the residual alone must move the tool."""

    name, condition_name = "n4_contact_rich", "c4"

    def __init__(self, max_steps: int, base: bool = True) -> None:
        self.max_steps = max_steps
        self.base = base

    def enter(self, ctx: TrialContext) -> None:
        ctx.node_t0, ctx.last_depth = ctx.cell.time, None
        ctx.residual.reset()

    def step(self, ctx: TrialContext) -> None:
        plan, t0 = ctx.coarse_plan, ctx.node_t0
        F_d = np.clip(ctx.residual.act(ctx), -ctx.spec.F_max, ctx.spec.F_max)

        def setpoint(t: float) -> Setpoint:
            X_d = plan.tau_cr.at(t - t0) if self.base else plan.X_m
            return Setpoint(X_d, F_d=F_d, K=plan.K_cr, B=plan.B_cr)

        ctx.cell.step_policy(setpoint)

    def condition(self, ctx: TrialContext) -> Check:
        check = seated_condition(
            ctx.cell.tcp_pose(),
            ctx.cell.wrench_watch.filtered,
            ctx.coarse_plan,
            ctx.spec,
            ctx.last_depth,
        )
        ctx.last_depth = check.values["depth_error"]
        return check


#: c4's settle test (m per policy step): the tool moved less than this along the axis since
#: the previous step. Friction while the peg still slides in lifts F_z past F_z^max within
#: 1 mm of the goal: without the test, 6 of 100 trials (classroom, 10 mm) ended 0.5–1.0 mm
#: short of the seat; one more step of pushing seated each of the two looked at.
SETTLED = 0.0001
#: Pressing with this × F_z^max needs no settling: a stiff open-loop push (baseline 1) bottoms
#: out and passes the force limit within one step, while sliding friction stays near F_z^max.
FIRM = 2.0


def seated_condition(
    X: Pose, F: np.ndarray, plan: CoarsePlan, spec: TaskSpec, last_depth: float | None = None
) -> Check:
    """c4 as a pure function: along the approach axis within E_th of the goal, laterally inside
    the exploration space, pressing with more than F_z^max (the paper's three), and, beyond the
    paper, pressing firmly (``FIRM``) or settled: ``last_depth`` (the previous step's
    ``depth_error``; None on the first step of n4) within ``SETTLED`` of this one."""
    axis = plan.X_g.R[:, 2]
    d = X.p - plan.X_g.p
    along = float(axis @ d)
    lateral = float(np.linalg.norm(d - along * axis))
    settled = last_depth is not None and abs(along - last_depth) <= SETTLED
    holds = (
        abs(along) <= spec.E_th[0]
        and lateral <= float(np.max(plan.W[:2]))
        and F[2] > spec.fz_seat
        and (settled or F[2] > FIRM * spec.fz_seat)
    )
    values = {"depth_error": along, "lateral": lateral, "F_z": float(F[2]), "settled": settled}
    return Check(holds, values)


# ---------------------------------------------------------------------- safety monitors
def force_monitor(ctx: TrialContext) -> None:
    """Excessive force: the largest low-passed ``|f|`` or ``|τ|`` of any controller tick since
    the last policy step (the cell's ``wrench_watch``) past its limit."""
    f, tau = ctx.cell.wrench_watch.take_peak()
    ctx.peak_force = max(ctx.peak_force, f)
    if f > ctx.limits.max_force or tau > ctx.limits.max_torque:
        raise Abort(
            Outcome.EXCESSIVE_FORCE,
            f"|F| {f:.1f} N, |τ| {tau:.2f} N·m",
            {"force": f, "torque": tau},
        )


def slip_monitor(ctx: TrialContext) -> None:
    s = ctx.cell.slip()
    if s.slipped_out or s.offset > ctx.limits.max_slip:
        raise Abort(
            Outcome.SLIP, f"object moved {1000 * s.offset:.1f} mm in the hand", {"slip": s.offset}
        )


def physics_monitor(ctx: TrialContext) -> None:
    """Ends a trial whose simulation diverged: it would go on from MuJoCo's reset state."""
    if ctx.cell.diverged():
        raise Abort(Outcome.DIVERGED, "the simulation diverged and MuJoCo reset its state")


#: Checked after every policy step, by the skill graph and the training environment alike.
MONITORS = (physics_monitor, force_monitor, slip_monitor)


def deployment_graph(limits: SafetyLimits, n4: ContactRich | None = None) -> SkillGraph:
    """Eq. A-1 with the deployment node bodies and the safety monitors; ``n4`` replaces the
    contact-rich node (a baseline's)."""
    n4 = n4 or ContactRich(limits.cr_steps)
    nodes = [GlobalPerception(), Plan(), ContactFree(limits.cf_steps), n4]
    return SkillGraph(nodes, monitors=list(MONITORS))


def deploy(
    ctx: TrialContext, subscribers: Sequence[Subscriber] = (), n4: ContactRich | None = None
) -> RunResult:
    """Alg. 1: run the deployment graph once from the cell's current state."""
    graph = deployment_graph(ctx.limits, n4)
    for s in subscribers:
        graph.subscribe(s)
    return graph.run(ctx, clock=lambda: ctx.cell.time)
