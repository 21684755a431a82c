"""The paper's model-based baselines for node n4 (§V-A), on the same skill graph as ours.

- Baseline 1, open-loop insertion: the coarse plan to the goal tracked with the stiff
  contact-free gains, no residual, no force adaptation. It succeeds only when the pose is
  right to within the chamfers' lead-in.
- Baseline 2 (after Zhang et al. 2023, Mou et al. 2022): the board's global pose taught once
  (:class:`TaughtPose`, no detector), at the bottleneck an eye-in-hand classifier's estimate
  of the tool's offset from the true bottleneck corrects the plan (:class:`CorrectedInsertion`),
  then an Archimedean spiral of the lateral setpoint under the compliant contact-rich gains
  (:class:`SpiralSearch`) finds the hole.
- ``spiral`` (not the paper's): the global detector's pose and the same spiral, without the
  eye-in-hand correction.

They plug into :func:`policy.skills.deployment.deploy` (an n4 node, a residual).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from policy.skills.coarse_planner import contact_rich_trajectory
from policy.skills.deployment import ContactRich, TrialContext, plan_from
from policy.task.task_spec import TaskSpec
from workcell.controller import Setpoint
from workcell.maths.spatial import Pose
from workcell.scene import EYE_IN_HAND
from workcell.workcell import Workcell


class OpenLoopInsertion(ContactRich):
    """n4 of baseline 1: the coarse plan from the bottleneck to the goal tracked stiffly
    (``K_cf``), its overshoot past the goal sized for that stiffness, so that a seated object
    is pressed with the same ``seat_margin × F_z^max`` as under the base policy's ``K_cr``."""

    def enter(self, ctx: TrialContext) -> None:
        super().enter(ctx)
        plan = ctx.coarse_plan
        K_z = float(plan.K_cf[2])
        self.tau = contact_rich_trajectory(plan.X_m, plan.X_g, K_z, ctx.spec.fz_seat, ctx.planner)

    def step(self, ctx: TrialContext) -> None:
        tau, K, t0 = self.tau, ctx.coarse_plan.K_cf, ctx.node_t0
        ctx.cell.step_policy(lambda t: Setpoint(tau.at(t - t0), K=K))


@dataclass
class TaughtPose:
    """Baseline 2's global pose: the board where it was when the task was taught (the centre
    of ``S_uncon``, rz included), whatever the cell holds now."""

    name: str = "taught"

    def estimate(self, cell: Workcell, spec: TaskSpec) -> Pose:
        s = spec.s_uncon
        return spec.board_pose(s.x.centre, s.y.centre, s.rz.centre)


class OffsetEstimate(Protocol):
    """An eye-in-hand offset classifier (``perception.offset_classifier``)."""

    def predict(self, image: np.ndarray) -> np.ndarray: ...


class CorrectedInsertion(ContactRich):
    """n4 of baseline 2: at the bottleneck, the classifier's offset ``R_P`` of the tool from
    the true bottleneck (board frame) moves the board estimate by ``−R_P`` and the coarse plan
    is made again from it; the tool moves stiffly to the corrected bottleneck (eq. 6), then
    the compliant motion (eq. 7) runs with the spiral search as its residual. The correction is
    in the estimate's frame: a board turned from its taught rz is corrected in the wrong
    directions, as the paper's baseline would be."""

    def __init__(self, max_steps: int, classifier: OffsetEstimate) -> None:
        super().__init__(max_steps)
        self.classifier = classifier
        self.correction = np.zeros(2)
        self.moving = False

    def enter(self, ctx: TrialContext) -> None:
        self.correction = self.classifier.predict(ctx.cell.render(EYE_IN_HAND))[:2]
        X_O = ctx.board_estimate
        shift = X_O.R @ np.array([*self.correction, 0.0])
        ctx.X_O = Pose(X_O.p - shift, X_O.R)
        ctx.plan = plan_from(ctx, ctx.X_O)
        super().enter(ctx)
        self.moving = True

    def step(self, ctx: TrialContext) -> None:
        if not self.moving:
            return super().step(ctx)
        plan, t0 = ctx.coarse_plan, ctx.node_t0
        ctx.cell.step_policy(lambda t: Setpoint(plan.tau_cf.at(t - t0), K=plan.K_cf))
        if ctx.cell.time - t0 >= plan.tau_cf.duration:
            self.moving, ctx.node_t0 = False, ctx.cell.time  # eq. 7's motion starts here


@dataclass
class SpiralSearch:
    """Baseline 2's search as a residual: ``F_d = −K_cr · δ(t)`` moves the compliant tool by
    ``δ(t) = (p θ / 2π)(cos θ, sin θ)``, a spiral of pitch ``p`` swept at ``speed`` along its
    arc, out to the exploration space W (where ``|F_d|`` reaches ``F_max``). The spiral starts
    at the first contact (the low-passed ``F_z`` over ``contact``), as the classical search
    does: before it, the tool descends on the plan, so a hole where it was planned is entered
    without searching. Once the tool has dropped ``entered`` below the fit's entrance, the hole
    is found: the setpoint is moved to where the tool is, and held."""

    pitch: float = 0.0008  # m between turns: under the 1.26 mm lead-in, so no hole is skipped
    speed: float = 0.008  # m/s along the spiral
    entered: float = 0.002  # m below the entrance that counts as found
    contact: float = 2.0  # N of F_z that starts the spiral
    name: str = "spiral"
    #: baseline 2's eye-in-hand offset classifier, which its n4 reads before the search
    classifier: OffsetEstimate | None = None

    def __post_init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self._steps, self._held = 0, None

    def act(self, ctx: TrialContext) -> np.ndarray:
        if self._held is None and _below_entrance(ctx) > self.entered:
            # Found: hold the tool where it is (no lateral spring force against the walls).
            self._held = (ctx.cell.tcp_pose().p - ctx.coarse_plan.X_g.p)[:2]
        delta = self._held if self._held is not None else self._offset(ctx, self._steps)
        touching = ctx.cell.wrench_watch.filtered[2] > self.contact
        self._steps += 1 if self._steps or touching else 0
        F_d = np.zeros(6)
        F_d[:2] = -ctx.coarse_plan.K_cr[:2] * delta
        return F_d

    def _offset(self, ctx: TrialContext, step: int) -> np.ndarray:
        dt = ctx.cell.policy_period
        s = self.speed * dt * step  # arc length so far
        theta = math.sqrt(4.0 * math.pi * s / self.pitch)  # arc of r = pθ/2π is ≈ pθ²/4π
        r = min(self.pitch * theta / (2.0 * math.pi), float(np.min(ctx.coarse_plan.W[:2])))
        return r * np.array([math.cos(theta), math.sin(theta)])


def _below_entrance(ctx: TrialContext) -> float:
    """How far (m) the tool is below the planned entrance of the fit, along its axis."""
    axis = ctx.coarse_plan.X_g.R[:, 2]
    height_above_goal = -float(axis @ (ctx.cell.tcp_pose().p - ctx.coarse_plan.X_g.p))
    return ctx.spec.fit.depth - height_above_goal
