"""The residual-learning environment of node n4 (Gymnasium), classroom or semi-structured.

Each episode runs n1–n3 of the skill graph (pose source, plan with a random goal error of range
``E_r`` injected and the planner told that range, contact-free motion to the bottleneck), then
hands node n4 to the agent: one
``step`` is one 5 Hz policy step of the contact-rich trajectory through the compliance
controller, with the agent's action as the residual desired wrench ``F_d = a ⊙ F_max``
(eq. 8) on the axes it is given (forces only by default, ``FORCE_AXES``). Observation: eq. 8's
inputs, built by :class:`policy.residual.observation.Observer`. Reward and termination: eq. 13 and
c4; ``info["is_success"]`` is c4. The guidance term of eq. 13 measures the distance to the *true*
goal, which the classroom knows (the simulator's board pose); the observation ``R_p`` is
relative to the *planned* goal, which is all the robot knows. Guiding toward the planned goal
would penalise exactly the correction the residual must learn.

Classroom: the board fixtured at the taught pose. Semi-structured: a free board placed at random
in ``S_uncon``, its pose from the env's pose source (perception, for evaluation as deployed;
the simulator's by default). ``base=False`` removes the base policy's motion (the paper's
baseline 3).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from policy.residual.observation import AttentionSource, ObservationConfig, Observer
from policy.residual.reward import PAPER_WEIGHTS, RewardTerms, RewardWeights, reward
from policy.skills.coarse_planner import PlannerConfig
from policy.skills.deployment import (
    MONITORS,
    ContactFree,
    ContactRich,
    GlobalPerception,
    NoResidual,
    OraclePose,
    Plan,
    PoseSource,
    SafetyLimits,
    TrialContext,
)
from policy.skills.event_log import log_residual, log_scalars
from policy.skills.skill_graph import Abort, Outcome, SkillGraph
from policy.task.task_spec import load_builtin
from recordings import Recorder
from workcell.errors import ConfigError
from workcell.recording.telemetry import CellTelemetry, SessionClock
from workcell.scene import EYE_IN_HAND, BoardMode, SceneConfig
from workcell.task_geometry import TaskKind
from workcell.workcell import Workcell, WorkcellConfig

#: The six axes of a wrench, in ``F_d``'s order.
WRENCH_AXES = ("x", "y", "z", "rx", "ry", "rz")
#: The axes the residual pushes along by default: forces only. With torques too, a 275-episode
#: force-only-observation run (b4) held them at 0.5–0.85 of the 0.1 N·m bound in every
#: episode, 0.5 mm error or 3 mm (``bench/residual_actions.py``): three more dimensions to
#: explore that an axisymmetric peg does not need; the compliance controller keeps it aligned.
FORCE_AXES = ("x", "y", "z")
#: Approaches to the bottleneck tried in ``reset``, each with a fresh goal offset (and board
#: pose, when the board is free), when one fails: the simulation diverged on the way, or
#: (gear, E_r ≳ 25 mm: 1 of 40 resets at 27.5 mm) the offset bottleneck put the gear down on
#: a feature structure.
APPROACH_TRIES = 5


def axis_indices(axes: tuple[str, ...]) -> list[int]:
    """Indices of ``axes`` in ``WRENCH_AXES``; refuses unknown or repeated names."""
    if not axes or len(set(axes)) != len(axes) or not set(axes) <= set(WRENCH_AXES):
        raise ConfigError(f"residual axes must be distinct names from {WRENCH_AXES}, got {axes}")
    return [WRENCH_AXES.index(a) for a in axes]


def full_action(action: np.ndarray, axes: tuple[str, ...]) -> np.ndarray:
    """The 6-vector ``a`` of eq. 8 from the policy's output on ``axes`` (zero elsewhere)."""
    full = np.zeros(6)
    full[axis_indices(axes)] = np.clip(np.asarray(action, dtype=float), -1.0, 1.0)
    return full


@dataclass(frozen=True)
class EnvConfig:
    task: TaskKind = TaskKind.PEG
    mode: str = "classroom"  # or "semi_structured"
    E_r: float = 0.002  # m, range of the injected goal error (the curriculum moves it)
    observation: ObservationConfig = field(default_factory=ObservationConfig)
    base: bool = True  # the base policy's contact-rich motion underneath (False: baseline 3)
    max_steps: int = 120
    weights: RewardWeights = PAPER_WEIGHTS
    axes: tuple[str, ...] = FORCE_AXES  # the components of F_d the agent sets (eq. 8)

    def __post_init__(self) -> None:
        object.__setattr__(self, "task", TaskKind(self.task))
        object.__setattr__(self, "axes", tuple(self.axes))
        axis_indices(self.axes)
        if self.mode not in ("classroom", "semi_structured"):
            raise ConfigError("mode must be 'classroom' or 'semi_structured'")
        if self.E_r < 0 or self.max_steps < 1:
            raise ConfigError("E_r must be ≥ 0 and max_steps ≥ 1")


class InsertionEnv(gym.Env):
    """Node n4 as a Gymnasium environment (see the module docstring)."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(
        self,
        cfg: EnvConfig | None = None,
        attention: AttentionSource | None = None,
        recorder: Recorder | None = None,
        pose: PoseSource | None = None,
        **kwargs,
    ) -> None:
        self.cfg = cfg or EnvConfig(**kwargs)
        #: Where n1 takes the board pose from: the simulator's (the default), or perception,
        #: e.g. a ``perception.localisation.DetectorPose`` on the free board, as deployed.
        self.pose = pose or OraclePose()
        self.recorder = recorder  # residual actions and rewards, on the session clock
        self.observer = Observer(self.cfg.observation, attention)
        self.spec_task = load_builtin(self.cfg.task)
        mode = BoardMode.FIXTURED if self.cfg.mode == "classroom" else BoardMode.FREE
        self.cell = Workcell(WorkcellConfig(scene=SceneConfig(task=self.cfg.task, board_mode=mode)))
        self.session = SessionClock(self.cell)  # the recording's clock, over all episodes
        self.limits = SafetyLimits(cr_steps=self.cfg.max_steps)
        self.observation_space = self.observer.space()
        self.action_space = gym.spaces.Box(-1.0, 1.0, (len(self.cfg.axes),), np.float32)
        if recorder is not None:  # the cell's state at the policy rate: enough to replay
            every = self.cell.cfg.ticks_per_policy_step
            self.cell.observers.append(CellTelemetry(recorder, every, clock=lambda _: self.clock))
        self._monitors = list(MONITORS)
        self._approach = SkillGraph(
            [GlobalPerception(), Plan(), ContactFree(self.limits.cf_steps)], self._monitors
        )
        self._n4 = ContactRich(self.cfg.max_steps, self.cfg.base)
        self._action = np.zeros(6)
        self.ctx: TrialContext | None = None
        self.steps = 0

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        spec = self.spec_task
        E_r = float((options or {}).get("E_r", self.cfg.E_r))
        for tries in range(1, APPROACH_TRIES + 1):  # noqa: B007 - a failed approach: afresh
            self.session.before_reset()
            if self.cfg.mode == "classroom":
                self.cell.reset()
            else:
                self.cell.reset(spec.s_uncon.sample(rng))
            offset = np.append(rng.uniform(-E_r, E_r, size=2), 0.0)
            self.ctx = TrialContext(
                self.cell,
                spec,
                self.pose,
                _ActionResidual(self),
                PlannerConfig(),
                self.limits,
                offset,
                pose_uncertainty=E_r,
            )
            run = self._approach.run(self.ctx, clock=lambda: self.cell.time)
            if run.outcome is Outcome.SUCCESS:
                break
        else:
            raise RuntimeError(
                f"could not reach the bottleneck in {APPROACH_TRIES} tries, the "
                f"last: {run.outcome} ({run.reason})"
            )
        self._n4.enter(self.ctx)
        self.observer.reset()
        self._action = np.zeros(6)
        self.steps = 0
        self._last_obs = self._observation()  # what a diverged step hands back again
        return self._last_obs, {"E_r": E_r, "goal_offset": offset.tolist(), "approaches": tries}

    def step(self, action: np.ndarray):
        self._action = full_action(action, self.cfg.axes)
        self._n4.step(self.trial)
        self.steps += 1
        aborted = None
        try:
            for monitor in self._monitors:  # as the skill graph does after every step
                monitor(self.trial)
        except Abort as a:
            aborted = a.outcome
        if aborted is Outcome.DIVERGED:  # MuJoCo's reset state says nothing of this action
            r, seated = RewardTerms(0.0, 0.0, 0.0, 0.0, True), False
        else:
            cell, plan, spec = self.cell, self.trial.coarse_plan, self.trial.spec
            X, F = cell.tcp_pose(), cell.wrench()
            seated = aborted is None and self._n4.condition(self.trial).holds
            X_g_true = spec.in_base("goal", OraclePose().estimate(cell, spec))
            r = reward(X, X_g_true, plan.W, F, spec.F_max, seated, self.cfg.weights)
            self._last_obs = self._observation()
        terminated = seated or aborted is not None
        truncated = not terminated and self.steps >= self.cfg.max_steps
        info = {
            "is_success": bool(seated),
            "abort": None if aborted is None else str(aborted),
            "reward_terms": {"guide": r.guide, "force": r.force, "success": r.success},
        }
        if self.recorder is not None:
            self._record(self.recorder, r)
        return self._last_obs, float(r.total), terminated, truncated, info

    @property
    def trial(self) -> TrialContext:
        """The episode's trial context, which ``reset`` makes before any step."""
        assert self.ctx is not None, "reset() before step()"
        return self.ctx

    @property
    def clock(self) -> float:
        """Sim time since the first episode began: monotonic across resets."""
        return self.session.now()

    def _record(self, recorder: Recorder, r: RewardTerms) -> None:
        t, F_max = self.clock, self.trial.spec.F_max
        log_residual(recorder, t, "agent", self._action, self._action * F_max)
        log_scalars(
            recorder,
            "/reward",
            t,
            {
                "guide": r.guide,
                "force": r.force,
                "success": r.success,
                "total": r.total,
            },
        )

    def render(self) -> np.ndarray:
        return self.cell.render(EYE_IN_HAND)

    def close(self) -> None:
        self.cell.close()

    def _observation(self) -> dict[str, np.ndarray]:
        return self.observer.observe(self.cell, self.trial.spec, self.trial.coarse_plan)


class _ActionResidual(NoResidual):
    """Feeds the agent's latest action into node n4 as ``F_d`` (eq. 8)."""

    def __init__(self, env: InsertionEnv) -> None:
        super().__init__(name="agent")
        self.env = env

    def act(self, ctx: TrialContext) -> np.ndarray:
        return self.env._action * ctx.spec.F_max


def register() -> None:
    """Register ``cm4rasse/PegInsertion-v1`` and ``cm4rasse/GearInsertion-v1``: v1 since c4 and
    the force abort read the low-passed wrench of every controller tick (``WrenchWatch``)
    instead of one sample per step; v0's episodes ended by the phase of a ringing contact."""
    for task, name in ((TaskKind.PEG, "PegInsertion"), (TaskKind.GEAR, "GearInsertion")):
        env_id = f"cm4rasse/{name}-v1"
        if env_id not in gym.registry:
            gym.register(
                env_id,
                entry_point="policy.residual.env:InsertionEnv",
                kwargs={"task": task},
                max_episode_steps=None,
            )
