"""The residual-learning environment of node n4 (Gymnasium), classroom or semi-structured.

Each episode runs n1–n3 of the skill graph (pose source, plan with a random goal error of range
``E_r`` injected, contact-free motion to the bottleneck), then hands node n4 to the agent: one
``step`` is one 5 Hz policy step of the contact-rich trajectory through the compliance
controller, with the agent's action as the residual desired wrench ``F_d = a ⊙ F_max``
(eq. 8). Observation (eq. 8's inputs): the attention crop ``I_atten`` of the eye-in-hand image
(eq. 5), the recent wrench history ``F`` and the relative pose ``R_p = X − X_E^g``. Reward and
termination: eq. 13 and c4; ``info["is_success"]`` is c4.

Classroom: the board fixtured at the taught pose. Semi-structured: a free board placed at random
in ``S_uncon``. The attention box comes from an ``AttentionSource``: the simulator's projection of
the fit (oracle) until the attention detector exists, behind the same interface.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any, Protocol

import cv2
import gymnasium as gym
import numpy as np

from policy.coarse_planner import PlannerConfig
from policy.deployment import (
    ContactFree,
    ContactRich,
    GlobalPerception,
    NoResidual,
    OraclePose,
    Plan,
    SafetyLimits,
    TrialContext,
    force_monitor,
    seated_condition,
    slip_monitor,
)
from policy.reward import PAPER_WEIGHTS, RewardWeights, reward
from policy.skill_graph import Abort, Outcome, SkillGraph
from policy.task_spec import load_builtin
from workcell.errors import ConfigError
from workcell.scene import EYE_IN_HAND, BoardMode, SceneConfig
from workcell.task_geometry import TaskKind
from workcell.workcell import Workcell, WorkcellConfig


class AttentionSource(Protocol):
    """Local attention (eq. 5): the ROI box ``(u0, v0, u1, v1)`` in the eye-in-hand image."""

    def roi(self, cell: Workcell, image: np.ndarray) -> tuple[int, int, int, int]: ...


@dataclass(frozen=True)
class OracleAttention:
    """The fit's entry region (``half`` m around its centre) projected by the camera model."""

    half: float = 0.012

    def roi(self, cell: Workcell, image: np.ndarray) -> tuple[int, int, int, int]:
        entry, _ = cell.fit_frames()
        h = self.half
        corners = entry.apply(np.array([[x, y, 0.0] for x in (-h, h) for y in (-h, h)]))
        uv = cell.camera(EYE_IN_HAND).project(corners)
        H, W = image.shape[:2]
        u0, v0 = np.clip(np.floor(np.nanmin(uv, axis=0)), 0, [W - 2, H - 2]).astype(int)
        u1, v1 = np.clip(np.ceil(np.nanmax(uv, axis=0)), [u0 + 2, v0 + 2], [W, H]).astype(int)
        return int(u0), int(v0), int(u1), int(v1)


def attention_crop(image: np.ndarray, box: tuple[int, int, int, int], size: int) -> np.ndarray:
    """Eq. 5: ``I_atten = crop(box, I_eih)``, resized to ``size × size``."""
    u0, v0, u1, v1 = box
    return cv2.resize(image[v0:v1, u0:u1], (size, size), interpolation=cv2.INTER_AREA)


@dataclass(frozen=True)
class EnvConfig:
    task: TaskKind = TaskKind.PEG
    mode: str = "classroom"  # or "semi_structured"
    E_r: float = 0.002  # m, range of the injected goal error (the curriculum moves it)
    crop_size: int = 64
    history: int = 8  # policy steps of wrench history
    max_steps: int = 120
    weights: RewardWeights = PAPER_WEIGHTS

    def __post_init__(self) -> None:
        object.__setattr__(self, "task", TaskKind(self.task))
        if self.mode not in ("classroom", "semi_structured"):
            raise ConfigError("mode must be 'classroom' or 'semi_structured'")
        if self.E_r < 0 or self.crop_size < 16 or self.history < 1 or self.max_steps < 1:
            raise ConfigError("E_r ≥ 0, crop_size ≥ 16, history ≥ 1, max_steps ≥ 1")


WRENCH_BOUND = 10.0  # observations in units of F_max, clipped (the safety limit is 4 F_max)
POSE_BOUND = 50.0  # relative pose in units of the exploration space W, clipped


class InsertionEnv(gym.Env):
    """Node n4 as a Gymnasium environment (see the module docstring)."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(
        self, cfg: EnvConfig | None = None, attention: AttentionSource | None = None, **kwargs
    ) -> None:
        self.cfg = cfg or EnvConfig(**kwargs)
        self.attention = attention or OracleAttention()
        self.spec_task = load_builtin(self.cfg.task)
        mode = BoardMode.FIXTURED if self.cfg.mode == "classroom" else BoardMode.FREE
        self.cell = Workcell(WorkcellConfig(scene=SceneConfig(task=self.cfg.task, board_mode=mode)))
        self.limits = SafetyLimits(cr_steps=self.cfg.max_steps)
        c = self.cfg.crop_size
        self.observation_space = gym.spaces.Dict(
            {
                "image": gym.spaces.Box(0, 255, (c, c, 3), np.uint8),
                "wrench": gym.spaces.Box(
                    -WRENCH_BOUND, WRENCH_BOUND, (self.cfg.history, 6), np.float32
                ),
                "relative_pose": gym.spaces.Box(-POSE_BOUND, POSE_BOUND, (6,), np.float32),
            }
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (6,), np.float32)
        self._monitors = [force_monitor, slip_monitor]
        self._approach = SkillGraph(
            [GlobalPerception(), Plan(), ContactFree(self.limits.cf_steps)], self._monitors
        )
        self._n4 = ContactRich(self.cfg.max_steps)
        self._action = np.zeros(6)
        self._wrenches: deque[np.ndarray] = deque(maxlen=self.cfg.history)
        self.ctx: TrialContext | None = None
        self.steps = 0

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        spec = self.spec_task
        E_r = float((options or {}).get("E_r", self.cfg.E_r))
        if self.cfg.mode == "classroom":
            self.cell.reset()
        else:
            self.cell.reset(spec.s_uncon.sample(rng))
        offset = np.append(rng.uniform(-E_r, E_r, size=2), 0.0)
        self.ctx = TrialContext(
            self.cell,
            spec,
            OraclePose(),
            _ActionResidual(self),
            PlannerConfig(),
            self.limits,
            offset,
        )
        run = self._approach.run(self.ctx, clock=lambda: self.cell.time)
        if run.outcome is not Outcome.SUCCESS:
            raise RuntimeError(f"could not reach the bottleneck: {run.outcome} ({run.reason})")
        self._n4.enter(self.ctx)
        self._wrenches.clear()
        self._action = np.zeros(6)
        self.steps = 0
        return self._observation(), {"E_r": E_r, "goal_offset": offset.tolist()}

    def step(self, action: np.ndarray):
        self._action = np.clip(np.asarray(action, dtype=float), -1.0, 1.0)
        self._n4.step(self.ctx)
        self.steps += 1
        aborted = None
        try:
            for monitor in self._monitors:  # as the skill graph does after every step
                monitor(self.ctx)
        except Abort as a:
            aborted = a.outcome
        cell, plan, spec = self.cell, self.ctx.plan, self.ctx.spec
        X, F = cell.tcp_pose(), cell.wrench()
        seated = aborted is None and seated_condition(X, F, plan, spec).holds
        r = reward(X, plan.X_g, plan.W, F, spec.F_max, seated, self.cfg.weights)
        terminated = seated or aborted is not None
        truncated = not terminated and self.steps >= self.cfg.max_steps
        info = {
            "is_success": bool(seated),
            "abort": None if aborted is None else str(aborted),
            "reward_terms": {"guide": r.guide, "force": r.force, "success": r.success},
        }
        return self._observation(), float(r.total), terminated, truncated, info

    def render(self) -> np.ndarray:
        return self.cell.render(EYE_IN_HAND)

    def close(self) -> None:
        self.cell.close()

    # ------------------------------------------------------------------ observation
    def _observation(self) -> dict[str, np.ndarray]:
        cell, spec, plan = self.cell, self.ctx.spec, self.ctx.plan
        F = cell.wrench()
        self._wrenches.append(F / spec.F_max)
        history = np.zeros((self.cfg.history, 6))
        if self._wrenches:
            history[-len(self._wrenches) :] = np.array(self._wrenches)
        image = cell.render(EYE_IN_HAND)
        crop = attention_crop(image, self.attention.roi(cell, image), self.cfg.crop_size)
        R_p = plan.X_g.error_to(cell.tcp_pose()) / plan.W
        return {
            "image": crop.astype(np.uint8),
            "wrench": np.clip(history, -WRENCH_BOUND, WRENCH_BOUND).astype(np.float32),
            "relative_pose": np.clip(R_p, -POSE_BOUND, POSE_BOUND).astype(np.float32),
        }


class _ActionResidual(NoResidual):
    """Feeds the agent's latest action into node n4 as ``F_d`` (eq. 8)."""

    def __init__(self, env: InsertionEnv) -> None:
        super().__init__(name="agent")
        self.env = env

    def act(self, ctx: TrialContext) -> np.ndarray:
        return self.env._action * ctx.spec.F_max


def register() -> None:
    """Register ``cm4rasse/PegInsertion-v0`` and ``cm4rasse/GearInsertion-v0``."""
    for task, name in ((TaskKind.PEG, "PegInsertion"), (TaskKind.GEAR, "GearInsertion")):
        env_id = f"cm4rasse/{name}-v0"
        if env_id not in gym.registry:
            gym.register(
                env_id,
                entry_point="policy.residual_env:InsertionEnv",
                kwargs={"task": task},
                max_episode_steps=None,
            )
