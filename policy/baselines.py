"""The paper's model-based baselines for node n4 (§V-A), on the same skill graph as ours.

- Baseline 1, open-loop insertion: the planned contact-rich trajectory tracked with the stiff
  contact-free gains, no residual, no force adaptation. It succeeds only when the pose is
  right to within the chamfers' lead-in.
- Baseline 2's search: an Archimedean spiral of the lateral setpoint under the compliant
  contact-rich gains, the classical answer to a hole that is not where it was planned.

Both plug into :func:`policy.deployment.deploy` (an n4 node, a residual).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from policy.deployment import ContactRich, TrialContext
from workcell.controller import Setpoint


class OpenLoopInsertion(ContactRich):
    """n4 of baseline 1: the same trajectory as the base policy, tracked stiffly (``K_cf``)."""

    def step(self, ctx: TrialContext) -> None:
        plan, t0 = ctx.plan, ctx.node_t0
        ctx.cell.step_policy(lambda t: Setpoint(plan.tau_cr.at(t - t0), K=plan.K_cf))


@dataclass
class SpiralSearch:
    """Baseline 2's search as a residual: ``F_d = −K_cr · δ(t)`` moves the compliant tool by
    ``δ(t) = (p θ / 2π)(cos θ, sin θ)``, a spiral of pitch ``p`` swept at ``speed`` along its
    arc, out to the exploration space W (where ``|F_d|`` reaches ``F_max``)."""

    pitch: float = 0.0008  # m between turns: under the 1.26 mm lead-in, so no hole is skipped
    speed: float = 0.004  # m/s along the spiral
    name: str = "b2"

    def __post_init__(self) -> None:
        self._steps = 0

    def reset(self) -> None:
        self._steps = 0

    def act(self, ctx: TrialContext) -> np.ndarray:
        dt = ctx.cell.cfg.ticks_per_policy_step / ctx.cell.cfg.controller.rate_hz
        s = self.speed * dt * self._steps  # arc length so far
        self._steps += 1
        theta = math.sqrt(4.0 * math.pi * s / self.pitch)  # arc of r = pθ/2π is ≈ pθ²/4π
        r = min(self.pitch * theta / (2.0 * math.pi), float(np.min(ctx.plan.W[:2])))
        F_d = np.zeros(6)
        F_d[:2] = -ctx.plan.K_cr[:2] * r * np.array([math.cos(theta), math.sin(theta)])
        return F_d
