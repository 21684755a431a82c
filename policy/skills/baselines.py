"""The paper's model-based baselines for node n4 (§V-A), on the same skill graph as ours.

- Baseline 1, open-loop insertion: the coarse plan to the goal tracked with the stiff
  contact-free gains, no residual, no force adaptation. It succeeds only when the pose is
  right to within the chamfers' lead-in.
- Baseline 2's search: an Archimedean spiral of the lateral setpoint under the compliant
  contact-rich gains, the classical answer to a hole that is not where it was planned.

Both plug into :func:`policy.skills.deployment.deploy` (an n4 node, a residual).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from policy.skills.coarse_planner import contact_rich_trajectory
from policy.skills.deployment import ContactRich, TrialContext
from workcell.controller import Setpoint


class OpenLoopInsertion(ContactRich):
    """n4 of baseline 1: the coarse plan from the bottleneck to the goal tracked stiffly
    (``K_cf``), its overshoot past the goal sized for that stiffness, so that a seated object
    is pressed with the same ``seat_margin × F_z^max`` as under the base policy's ``K_cr``."""

    def enter(self, ctx: TrialContext) -> None:
        super().enter(ctx)
        plan = ctx.plan
        K_z = float(plan.K_cf[2])
        self.tau = contact_rich_trajectory(plan.X_m, plan.X_g, K_z, ctx.spec.fz_seat, ctx.planner)

    def step(self, ctx: TrialContext) -> None:
        tau, K, t0 = self.tau, ctx.plan.K_cf, ctx.node_t0
        ctx.cell.step_policy(lambda t: Setpoint(tau.at(t - t0), K=K))


@dataclass
class SpiralSearch:
    """Baseline 2's search as a residual: ``F_d = −K_cr · δ(t)`` moves the compliant tool by
    ``δ(t) = (p θ / 2π)(cos θ, sin θ)``, a spiral of pitch ``p`` swept at ``speed`` along its
    arc, out to the exploration space W (where ``|F_d|`` reaches ``F_max``). Once the tool has
    dropped ``entered`` below the fit's entrance, the hole is found: the setpoint is moved to
    where the tool is, and held."""

    pitch: float = 0.0008  # m between turns: under the 1.26 mm lead-in, so no hole is skipped
    speed: float = 0.008  # m/s along the spiral
    entered: float = 0.002  # m below the entrance that counts as found
    name: str = "b2"

    def __post_init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self._steps, self._held = 0, None

    def act(self, ctx: TrialContext) -> np.ndarray:
        if self._held is None and _below_entrance(ctx) > self.entered:
            # Found: hold the tool where it is (no lateral spring force against the walls).
            self._held = (ctx.cell.tcp_pose().p - ctx.plan.X_g.p)[:2]
        delta = self._held if self._held is not None else self._offset(ctx, self._steps)
        self._steps += 1
        F_d = np.zeros(6)
        F_d[:2] = -ctx.plan.K_cr[:2] * delta
        return F_d

    def _offset(self, ctx: TrialContext, step: int) -> np.ndarray:
        dt = ctx.cell.policy_period
        s = self.speed * dt * step  # arc length so far
        theta = math.sqrt(4.0 * math.pi * s / self.pitch)  # arc of r = pθ/2π is ≈ pθ²/4π
        r = min(self.pitch * theta / (2.0 * math.pi), float(np.min(ctx.plan.W[:2])))
        return r * np.array([math.cos(theta), math.sin(theta)])


def _below_entrance(ctx: TrialContext) -> float:
    """How far (m) the tool is below the planned entrance of the fit, along its axis."""
    axis = ctx.plan.X_g.R[:, 2]
    height_above_goal = -float(axis @ (ctx.cell.tcp_pose().p - ctx.plan.X_g.p))
    return ctx.spec.fit.depth - height_above_goal
