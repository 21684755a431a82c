"""The n4 Gymnasium environment: API conformance, and episodes that behave as the physics says."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from policy.experiments.evaluation import ground_truth_seated
from policy.residual.env import EnvConfig, InsertionEnv, register
from policy.skills.skill_graph import Outcome, RunResult
from workcell.task_geometry import TaskKind

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def env():
    e = InsertionEnv(EnvConfig(task=TaskKind.PEG, E_r=0.0, max_steps=80))
    yield e
    e.close()


def test_zero_residual_without_error_seats_and_is_a_success(env) -> None:
    obs, info = env.reset(seed=1)
    assert obs["image"].shape == (64, 64, 3) and obs["wrench"].shape == (8, 6)
    total, done = 0.0, False
    while not done:
        obs, r, terminated, truncated, info = env.step(np.zeros(3, np.float32))
        total += r
        done = terminated or truncated
    assert terminated and info["is_success"] and r >= 90.0  # the bonus of eq. 13
    assert env.steps <= 80


def test_large_goal_error_is_truncated_without_success(env) -> None:
    env.reset(seed=2, options={"E_r": 0.006})
    for _ in range(80):
        *_, terminated, truncated, info = env.step(np.zeros(3, np.float32))
        if terminated or truncated:
            break
    assert truncated and not info["is_success"]


def test_a_diverged_step_ends_the_episode_scored_zero_and_the_clock_runs_on(env) -> None:
    env.reset(seed=3)
    env.step(np.zeros(3, np.float32))
    before = env.clock
    env.cell.data.qvel[0] = np.inf  # MuJoCo warns at the next step and resets the state
    _, r, terminated, _, info = env.step(np.zeros(3, np.float32))
    assert terminated and info["abort"] == "physics_diverged" and r == 0.0
    assert env.clock > before  # though the cell's own clock restarted at 0
    env.reset(seed=4)
    assert not env.cell.diverged() and env.clock > before


def test_a_failed_approach_is_tried_again_with_a_fresh_offset(env, monkeypatch) -> None:
    """As when a large gear offset puts the gear down on a feature: the episode starts anyway."""
    real, calls = env._approach.run, []

    def first_times_out(ctx, clock):
        calls.append(ctx.goal_offset.copy())
        if len(calls) == 1:
            return RunResult(Outcome.TIMEOUT, "c3 not reached in 60 steps", {}, [])
        return real(ctx, clock)

    monkeypatch.setattr(env._approach, "run", first_times_out)
    _, info = env.reset(seed=5, options={"E_r": 0.004})
    assert info["approaches"] == 2 and len(calls) == 2
    assert not np.allclose(calls[0], calls[1]) and np.allclose(info["goal_offset"], calls[1])
    monkeypatch.setattr(
        env._approach,
        "run",
        lambda ctx, clock: RunResult(Outcome.TIMEOUT, "c3 not reached in 60 steps", {}, []),
    )
    with pytest.raises(RuntimeError, match="in 5 tries"):
        env.reset(seed=6)


def test_every_registered_env_makes_resets_steps_and_passes_the_checker() -> None:
    register()
    ids = sorted(i for i in gym.registry if i.startswith("cm4rasse/"))
    assert ids == ["cm4rasse/GearInsertion-v1", "cm4rasse/PegInsertion-v1"]
    for env_id in ids:
        env = gym.make(env_id, max_steps=5)
        try:
            check_env(env.unwrapped, skip_render_check=True)
            env.reset(seed=0)
            *_, info = env.step(env.action_space.sample())
            assert "is_success" in info, env_id
        finally:
            env.close()


def _episode(env: InsertionEnv, action: np.ndarray, seed: int, E_r: float) -> dict:
    env.reset(seed=seed, options={"E_r": E_r})
    for _ in range(env.cfg.max_steps):
        *_, terminated, truncated, info = env.step(action.astype(np.float32))
        if terminated or truncated:
            return info
    return info


def test_the_right_residual_wrench_compensates_an_18_mm_goal_error(env) -> None:
    """The planner is told the error range (W = E_r laterally), so F_d ≤ F_max can carry the
    tool across it: F_d = K_cr · offset, i.e. a = offset / E_r, seats the peg; no residual fails."""
    E_r, seed = 0.02, 1
    _, info = env.reset(seed=seed, options={"E_r": E_r})
    offset = np.array(info["goal_offset"])
    assert np.linalg.norm(offset) > 0.015 and np.allclose(env.ctx.plan.W[:2], E_r, atol=1e-3)
    action = np.zeros(3)  # forces only (FORCE_AXES)
    action[:2] = offset[:2] / E_r
    info = _episode(env, action, seed, E_r)
    assert info["is_success"] and ground_truth_seated(env.cell)
    # Eq. 13's guidance is measured to the true goal (known in the classroom): ~0 when seated,
    # although the planned goal is 18 mm away.
    assert info["reward_terms"]["guide"] < 0.1
    assert not _episode(env, np.zeros(3), seed, E_r)["is_success"]


def test_semi_structured_mode_plans_from_its_pose_source() -> None:
    """On the free board the env takes X_O from the pose source it is given (perception, as
    deployed): a source 3 mm off in x moves the plan's goal by those 3 mm, and the board lies
    wherever S_uncon put it."""
    from dataclasses import dataclass

    from policy.skills.deployment import OraclePose
    from workcell.maths.spatial import Pose

    @dataclass
    class Biased:
        name: str = "biased"
        calls: int = 0

        def estimate(self, cell, spec):
            self.calls += 1
            X = OraclePose().estimate(cell, spec)
            return Pose(X.p + np.array([0.003, 0.0, 0.0]), X.R)

    pose = Biased()
    env = InsertionEnv(EnvConfig(task=TaskKind.PEG, mode="semi_structured", E_r=0.0), pose=pose)
    try:
        env.reset(seed=3)
        true_X = OraclePose().estimate(env.cell, env.spec_task)
        assert pose.calls >= 1 and env.ctx.pose_source is pose
        np.testing.assert_allclose(env.ctx.X_O.p - true_X.p, [0.003, 0.0, 0.0], atol=1e-9)
        assert env.cell.cfg.scene.board_mode.value == "free"
    finally:
        env.close()
