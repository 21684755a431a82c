"""Pure parts of the policy: planner maths (eq. 6, 7), c4, the skill graph, spec validation."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from policy.experiments.evaluation import (
    EvalConfig,
    TrialResult,
    summarize,
    verdict,
    wilson_interval,
)
from policy.skills.coarse_planner import (
    PlannerConfig,
    contact_rich_stiffness,
    contact_rich_trajectory,
    exploration_space,
    min_jerk,
    plan_coarse_operation,
)
from policy.skills.deployment import seated_condition
from policy.skills.skill_graph import Abort, Check, Outcome, SkillGraph
from policy.task.task_spec import SpecError, TaskSpec, builtin_spec_path, load_builtin
from workcell.errors import ConfigError
from workcell.maths.spatial import Pose, rpy_to_matrix
from workcell.task_geometry import TaskKind

DOWN = rpy_to_matrix(np.pi, 0.0, 0.0)


def test_min_jerk_profile() -> None:
    assert min_jerk(0.0) == 0.0 and min_jerk(1.0) == 1.0 and min_jerk(0.5) == pytest.approx(0.5)
    h = 1e-5
    for s in (0.0, 1.0):  # zero velocity and acceleration at both ends
        v = (min_jerk(min(1, s + h)) - min_jerk(max(0, s - h))) / (2 * h)
        assert abs(v) < 1e-3
    assert max(
        min_jerk(s + 1e-3) - min_jerk(s) for s in np.linspace(0, 1, 999)
    ) / 1e-3 == pytest.approx(1.875, rel=1e-3)


def test_exploration_space_and_stiffness_follow_eq_7() -> None:
    X_m = Pose(np.array([0.5, 0.0, 0.08]), DOWN)
    X_g = Pose(np.array([0.5, 0.0, 0.055]), DOWN)
    E_r = np.array([0.002, 0.002, 0.002, 0.005, 0.005, 0.005])
    W = exploration_space(E_r, X_m, X_g)
    np.testing.assert_allclose(W, [0.002, 0.002, 0.027, 0.005, 0.005, 0.005], atol=1e-12)
    K = contact_rich_stiffness(np.array([10, 10, 10, 0.1, 0.1, 0.1]), W)
    np.testing.assert_allclose(K * W, [10, 10, 10, 0.1, 0.1, 0.1])
    with pytest.raises(ConfigError):
        contact_rich_stiffness(np.ones(6), np.zeros(6))


def test_plan_reaches_the_bottleneck_from_above_and_presses_past_the_goal() -> None:
    home = Pose(np.array([0.3, -0.3, 0.3]), DOWN)
    X_m = Pose(np.array([0.5, 0.0, 0.08]), DOWN)
    X_g = Pose(np.array([0.5, 0.0, 0.055]), DOWN)
    cfg = PlannerConfig()
    E_r, F_max = np.array([0.002] * 3 + [0.005] * 3), np.array([10.0] * 3 + [0.1] * 3)
    plan = plan_coarse_operation(home, X_m, X_g, E_r, F_max, 5.0, cfg)
    assert plan.tau_cf.at(0.0).distance(home)[0] < 1e-12
    assert plan.tau_cf.at(plan.tau_cf.duration).distance(X_m)[0] < 1e-12
    via = plan.tau_cf.segments[0].goal
    assert via.p[2] == pytest.approx(X_m.p[2] + cfg.approach_height)
    end = plan.tau_cr.end
    # Held at the goal, the spring K_cr pulls towards the end with seat_margin × F_z^max.
    assert plan.K_cr[2] * (X_g.p[2] - end.p[2]) == pytest.approx(cfg.seat_margin * 5.0)
    peak = max(
        np.linalg.norm(plan.tau_cr.at(t + 0.01).p - plan.tau_cr.at(t).p) / 0.01
        for t in np.arange(0, plan.tau_cr.duration, 0.01)
    )
    assert peak == pytest.approx(cfg.cr_speed, rel=0.01)


def test_an_open_loop_overshoot_is_sized_for_the_stiffness_that_tracks_it() -> None:
    """Baseline 1 tracks with K_cf: its τ_cr presses a seated object with the same
    seat_margin × F_z^max as the base policy's K_cr does, not K_cf / K_cr times more."""
    X_m = Pose(np.array([0.5, 0.0, 0.08]), DOWN)
    X_g = Pose(np.array([0.5, 0.0, 0.055]), DOWN)
    cfg = PlannerConfig()
    for K_z in (cfg.K_cf[2], 450.0):
        end = contact_rich_trajectory(X_m, X_g, K_z, 5.0, cfg).end
        assert K_z * (X_g.p[2] - end.p[2]) == pytest.approx(cfg.seat_margin * 5.0)


def test_wilson_interval_matches_its_closed_form_and_stays_in_zero_one() -> None:
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson_interval(10, 10) == pytest.approx((0.7225, 1.0), abs=1e-4)
    assert wilson_interval(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert wilson_interval(99, 100) == pytest.approx((0.9455, 0.9982), abs=1e-4)
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_a_c4_that_the_truth_contradicts_is_a_false_success() -> None:
    assert verdict("success", "", True, (0.0, 0.0), 0.0) == (True, "success", "")
    ok, outcome, reason = verdict("success", "", False, (0.0012, 0.0001), 0.0003)
    assert (ok, outcome) == (False, "false_success")
    assert "+1.20 mm along" in reason and "0.30 mm moved" in reason
    assert verdict("timeout", "n4", True, (0.0, 0.0), 0.0) == (False, "timeout", "n4")


def _trial(i: int, success: bool, outcome: str, steps: int, force: float) -> TrialResult:
    return TrialResult(
        i, success, outcome, "", steps, steps + 10, 1.0, force, 0.1, (0.5, 0.0, 0.0), 0.0
    )


def test_summary_counts_rates_steps_of_successes_and_failures_by_kind() -> None:
    cfg = EvalConfig(task="peg", trials=4)
    trials = [
        _trial(0, True, "success", 40, 5.0),
        _trial(1, True, "success", 60, 7.0),
        _trial(2, False, "false_success", 30, 9.0),
        _trial(3, False, "timeout", 120, 3.0),
    ]
    s = summarize(cfg, trials)
    assert (s["trials"], s["success_rate"]) == (4, 0.5)
    assert s["success_ci95"] == pytest.approx(list(wilson_interval(2, 4)))
    assert (s["steps_mean"], s["steps_std"]) == (50.0, 10.0)  # successes only
    assert s["peak_force_max"] == 9.0
    assert s["failures"] == {"false_success": 1, "timeout": 1}
    assert summarize(cfg, trials[2:])["steps_mean"] is None


def test_c4_needs_depth_lateral_window_force_and_a_settled_tool() -> None:
    spec = load_builtin(TaskKind.PEG)
    X_m = Pose(np.array([0.5, 0.0, 0.08]), DOWN)
    X_g = Pose(np.array([0.5, 0.0, 0.055]), DOWN)
    plan = plan_coarse_operation(X_m, X_m, X_g, spec.E_r, spec.F_max, spec.fz_seat, PlannerConfig())
    F = np.array([0, 0, 6.0, 0, 0, 0])
    assert seated_condition(X_g, F, plan, spec, last_depth=0.00005).holds
    assert not seated_condition(X_g, F * 0.5, plan, spec, 0.0).holds  # not pressing hard enough
    above = Pose(X_g.p + [0, 0, 0.002], X_g.R)
    assert not seated_condition(above, F, plan, spec, 0.002).holds  # 2 mm short of the goal
    aside = Pose(X_g.p + [0.003, 0, 0], X_g.R)
    assert not seated_condition(aside, F, plan, spec, 0.0).holds  # outside the exploration space
    # Still sliding in (friction lifts F_z within 1 mm of the goal): 0.6 mm since the last step.
    sliding = Pose(X_g.p + [0, 0, -0.0006], X_g.R)  # along the approach axis, which points down
    assert not seated_condition(X_g, F, plan, spec, last_depth=-0.0006).holds
    assert not seated_condition(sliding, F, plan, spec).holds  # n4's first step: no history
    assert seated_condition(X_g, 2.5 * F, plan, spec).holds  # pressing firmly: no need to wait


class FakeNode:
    def __init__(self, name: str, holds_after: int, max_steps: int = 5) -> None:
        self.name, self.condition_name, self.max_steps = name, f"c_{name}", max_steps
        self.holds_after, self.n = holds_after, 0

    def enter(self, ctx) -> None:
        self.n = 0

    def step(self, ctx) -> None:
        self.n += 1

    def condition(self, ctx) -> Check:
        return Check(self.n >= self.holds_after, {"n": self.n})


def test_skill_graph_runs_nodes_in_order_and_emits_events() -> None:
    g = SkillGraph([FakeNode("a", 1), FakeNode("b", 3)])
    seen = []
    g.subscribe(seen.append)
    r = g.run(None, clock=lambda: 0.0)
    assert r.outcome is Outcome.SUCCESS and r.steps == {"a": 1, "b": 3}
    kinds = [(e.kind, e.node) for e in seen]
    assert kinds[0] == ("enter", "a") and ("exit", "a") in kinds and kinds[-1] == ("end", "b")
    assert [e.data["c_b"] for e in seen if e.kind == "condition" and e.node == "b"] == [
        False,
        False,
        True,
    ]
    assert g.edges == [("a", "c_a", "b"), ("b", "c_b", "success")]


def test_skill_graph_timeout_and_monitor_abort() -> None:
    r = SkillGraph([FakeNode("a", 99, max_steps=4)]).run(None, clock=lambda: 0.0)
    assert r.outcome is Outcome.TIMEOUT and r.steps["a"] == 4

    def monitor(ctx):
        raise Abort(Outcome.EXCESSIVE_FORCE, "too hard")

    r = SkillGraph([FakeNode("a", 99)], monitors=[monitor]).run(None, clock=lambda: 0.0)
    assert r.outcome is Outcome.EXCESSIVE_FORCE and r.events[-2].kind == "abort"


def test_builtin_specs_round_trip() -> None:
    for task in TaskKind:
        spec = load_builtin(task)
        again = TaskSpec.from_json(json.loads(json.dumps(spec.to_json())))
        for k, p in spec.key_poses.items():
            assert again.key_poses[k].distance(p)[0] < 1e-8


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda d: d.update(schema="cm4rasse.task/0"), "schema must be"),
        (lambda d: d["key_poses"].pop("goal"), "lacks goal"),
        (lambda d: d["key_poses"]["goal"].update(xyzrpy=[0, 0, 0]), "6 numbers"),
        (lambda d: d["key_poses"]["home"].update(frame="board"), "frame must be 'base'"),
        (lambda d: d["s_uncon"].update(x=[0.7, 0.3]), "lo > hi"),
        (lambda d: d.update(F_max=[10, 10, -1, 0.1, 0.1, 0.1]), "F_max must be 6 positive"),
        (lambda d: d.update(task="screw"), "task must be one of"),
        (lambda d: d.update(fz_seat=50.0), "fz_seat"),
        (lambda d: d.pop("E_r"), "malformed field"),
    ],
)
def test_malformed_spec_is_refused_with_the_field_named(tmp_path, mutate, message) -> None:
    d = json.loads(builtin_spec_path(TaskKind.PEG).read_text())
    mutate(d)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(d))
    with pytest.raises(SpecError, match=message):
        TaskSpec.load(path)


def test_unreadable_spec_files(tmp_path) -> None:
    with pytest.raises(SpecError, match="no such task spec"):
        TaskSpec.load(tmp_path / "missing.json")
    (tmp_path / "trunc.json").write_text('{"schema": "cm4rasse.task/1", "name"')
    with pytest.raises(SpecError, match="not valid JSON"):
        TaskSpec.load(tmp_path / "trunc.json")


def test_image_shift_moves_whole_images_of_sampled_batches_only() -> None:
    import gymnasium as gym
    import torch

    from policy.residual.actor_critic import ResidualFeatures
    from policy.residual.sac_updates import ShiftedReplayBuffer, random_shift

    np.random.seed(0)
    images = np.random.randint(0, 256, (16, 3, 12, 12), dtype=np.uint8)
    shifted = random_shift(images, 2)
    padded = np.pad(images, ((0, 0), (0, 0), (2, 2), (2, 2)), mode="edge")
    for img, pad in zip(shifted, padded, strict=True):  # each is one window of its padded self
        windows = [pad[:, y : y + 12, x : x + 12] for y in range(5) for x in range(5)]
        assert any(np.array_equal(img, w) for w in windows)
    assert not np.array_equal(shifted, images)  # 16 draws of 25 shifts: not all zero

    space = gym.spaces.Dict(
        {
            "image": gym.spaces.Box(0, 255, (3, 16, 16), np.uint8),
            "wrench": gym.spaces.Box(-1, 1, (4, 6), np.float32),
            "relative_pose": gym.spaces.Box(-1, 1, (6,), np.float32),
        }
    )
    buffer = ShiftedReplayBuffer(8, space, gym.spaces.Box(-1, 1, (3,)), image_shift=3)
    for _ in range(8):
        o = {k: v[None] for k, v in space.sample().items()}
        buffer.add(o, o, np.zeros((1, 3)), np.zeros(1), np.zeros(1), [{}])
    stored = buffer.observations["image"].copy()
    batch = buffer.sample(64)
    assert batch.observations["image"].dtype == torch.uint8
    moved = [
        not any(np.array_equal(b, s) for s in stored[:, 0])
        for b in batch.observations["image"].numpy()
    ]
    assert any(moved)  # most of 64 draws are shifted, and the buffer keeps the originals
    np.testing.assert_array_equal(buffer.observations["image"], stored)

    net = ResidualFeatures(space)
    obs = {k: torch.rand(8, *s.shape) for k, s in space.spaces.items()}
    net.train()  # no augmentation inside the network: acting and updates see the same
    assert torch.equal(net(obs), net(obs))


def test_planner_is_told_the_wider_of_the_error_range_and_the_trained_range() -> None:
    from types import SimpleNamespace

    from policy.skills.deployment import NoResidual, planner_uncertainty

    assert planner_uncertainty(0.01, NoResidual()) == 0.01
    trained = SimpleNamespace(trained_range=0.02)
    assert planner_uncertainty(0.01, trained) == 0.02 and planner_uncertainty(0.03, trained) == 0.03


def test_residual_actions_map_onto_the_chosen_wrench_axes() -> None:
    from policy.residual.env import EnvConfig, full_action

    np.testing.assert_array_equal(
        full_action(np.array([0.5, -2.0, 1.0]), ("x", "y", "z")), [0.5, -1.0, 1.0, 0, 0, 0]
    )
    np.testing.assert_array_equal(full_action(np.array([0.3]), ("rz",)), [0, 0, 0, 0, 0, 0.3])
    for bad in (("x", "q"), ("x", "x"), ()):
        with pytest.raises(ConfigError, match="residual axes"):
            EnvConfig(axes=bad)


def test_actor_loss_builds_no_graph_through_the_critics_features_and_learns_the_same() -> None:
    import types

    import torch
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.policies import ContinuousCritic
    from stable_baselines3.common.vec_env import DummyVecEnv

    from policy.residual.actor_critic import TdFeatureCritic
    from policy.residual.agent import AgentConfig, make_sac

    Still = _random_env()
    space = Still.observation_space
    policy = make_sac(DummyVecEnv([Still]), AgentConfig(image_shift=0), seed=0).policy
    obs = {
        "image": torch.rand(5, 3, 16, 16),
        "wrench": torch.rand(5, 4, 6),
        "relative_pose": torch.rand(5, 6),
    }

    def actor_loss_grads(critic_forward) -> tuple[list, list]:
        policy.zero_grad(set_to_none=True)
        torch.manual_seed(0)  # the same sampled action both times
        q = critic_forward(policy.critic, obs, policy.actor(obs))
        torch.cat(q, dim=1).min(dim=1).values.mean().backward()
        grads = [p.grad.clone() for p in policy.actor.parameters() if p.grad is not None]
        extractor = policy.critic.features_extractor.parameters()
        return grads, [p for p in extractor if p.grad is not None]

    ours, ours_extractor = actor_loss_grads(type(policy.critic).forward)
    sb3, sb3_extractor = actor_loss_grads(ContinuousCritic.forward)
    assert ours and len(ours) == len(sb3)
    assert all(torch.allclose(a, b) for a, b in zip(ours, sb3, strict=True))  # same learning
    assert not ours_extractor and sb3_extractor  # …without SB3's wasted backward pass
    # The TD loss (the replay's actions, no gradient) still trains the critic's features.
    policy.zero_grad(set_to_none=True)
    q = policy.critic(obs, torch.rand(5, 3))
    torch.cat(q, dim=1).sum().backward()
    assert all(p.grad is not None for p in policy.critic.features_extractor.parameters())

    # Whole SAC updates (TD loss, actor loss, α, target networks) move every parameter alike.
    def trained(critic_forward) -> list[torch.Tensor]:
        model = make_sac(DummyVecEnv([Still]), AgentConfig(), seed=0)
        model.set_logger(Logger(None, []))
        for critic in (model.critic, model.critic_target):
            critic.forward = types.MethodType(critic_forward, critic)
        _fill(model.replay_buffer, space)
        np.random.seed(0)
        torch.manual_seed(0)
        model.train(gradient_steps=3, batch_size=8)
        return [p.detach().clone() for p in model.policy.parameters()]

    ours, sb3 = trained(TdFeatureCritic.forward), trained(ContinuousCritic.forward)
    assert len(ours) == len(sb3)
    assert all(torch.allclose(a, b, atol=1e-6) for a, b in zip(ours, sb3, strict=True))


def test_channels_last_convolutions_learn_what_nchw_ones_learn(tmp_path) -> None:
    """The image branch's weights are channels-last (oneDNN's faster layout on this CPU): SAC
    updates move every parameter as with the NCHW layout, to rounding; the layout survives the
    updates and a save and load."""
    import torch
    from stable_baselines3 import SAC
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.vec_env import DummyVecEnv

    from policy.residual.agent import AgentConfig, make_sac

    Still = _random_env()
    space = Still.observation_space

    def convolutions(model) -> list[torch.Tensor]:
        return [p for p in model.policy.parameters() if p.dim() == 4]

    def trained(layout: torch.memory_format):
        model = make_sac(DummyVecEnv([Still]), AgentConfig(), seed=0)
        model.policy.to(memory_format=layout)
        model.set_logger(Logger(None, []))
        _fill(model.replay_buffer, space)
        np.random.seed(0)
        torch.manual_seed(0)
        model.train(gradient_steps=3, batch_size=8)
        return model

    ours = trained(torch.channels_last)
    nchw = trained(torch.contiguous_format)
    weights = convolutions(ours)
    assert len(weights) == 6  # two convolutions in each of the actor's, critic's, target's CNN
    assert all(w.is_contiguous(memory_format=torch.channels_last) for w in weights)
    assert not any(w.is_contiguous(memory_format=torch.channels_last) for w in convolutions(nchw))
    pairs = zip(ours.policy.parameters(), nchw.policy.parameters(), strict=True)
    assert all(torch.allclose(a, b, atol=1e-5) for a, b in pairs)
    ours.save(tmp_path / "m.zip")
    nchw.save(tmp_path / "old.zip")  # as a model saved before the change
    for saved in ("m.zip", "old.zip"):
        loaded = SAC.load(tmp_path / saved, device="cpu")
        assert all(w.is_contiguous(memory_format=torch.channels_last) for w in convolutions(loaded))


def test_a_shared_encoder_is_trained_by_the_td_loss_alone_and_run_three_times_an_update(
    tmp_path,
) -> None:
    """DrQ's arrangement: one extractor for the actor and the critics, stepped by the
    critic's optimizer only (the actor's loss reaches the actor's heads, not it), run on
    s with gradients and on s' twice (itself and the target's) per update; saved and loaded,
    it stays shared."""
    import torch
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.vec_env import DummyVecEnv

    from policy.residual.agent import AgentConfig, make_sac
    from policy.residual.sac_updates import ResidualSAC

    Still = _random_env()
    space = Still.observation_space
    model = make_sac(DummyVecEnv([Still]), AgentConfig(shared_encoder=True), seed=0)
    model.set_logger(Logger(None, []))
    policy = model.policy
    encoder = policy.critic.features_extractor
    assert policy.actor.features_extractor is encoder
    assert policy.critic_target.features_extractor is not encoder
    stepped = {id(p) for g in policy.actor.optimizer.param_groups for p in g["params"]}
    assert not stepped & {id(p) for p in encoder.parameters()}
    critic_params = {id(p) for g in policy.critic.optimizer.param_groups for p in g["params"]}
    assert {id(p) for p in encoder.parameters()} <= critic_params
    _fill(model.replay_buffer, space)
    runs = {"encoder": 0, "target": 0}
    encoder.cnn.register_forward_hook(lambda *_: runs.__setitem__("encoder", runs["encoder"] + 1))
    target_cnn = policy.critic_target.features_extractor.cnn
    target_cnn.register_forward_hook(lambda *_: runs.__setitem__("target", runs["target"] + 1))
    before = [p.detach().clone() for p in encoder.parameters()]
    heads = [p.detach().clone() for p in policy.actor.mu.parameters()]
    for group in policy.critic.optimizer.param_groups:  # the critic's step moves nothing now
        group["lr"] = 0.0
    model._update_learning_rate = lambda optimizers: None  # keep the rates set here
    model.train(gradient_steps=2, batch_size=8)
    assert runs == {"encoder": 4, "target": 2}  # φ(s), φ(s') and φ̄(s') per update
    assert all(torch.equal(a, b) for a, b in zip(before, encoder.parameters(), strict=True))
    assert not all(
        torch.equal(a, b) for a, b in zip(heads, policy.actor.mu.parameters(), strict=True)
    )
    for group in policy.critic.optimizer.param_groups:
        group["lr"] = 3e-4
    model.train(gradient_steps=2, batch_size=8)
    assert not all(torch.equal(a, b) for a, b in zip(before, encoder.parameters(), strict=True))
    model.save(tmp_path / "m.zip")
    loaded = ResidualSAC.load(tmp_path / "m.zip", device="cpu").policy
    assert loaded.actor.features_extractor is loaded.critic.features_extractor


@pytest.mark.parametrize("shared_encoder", [False, True])
def test_pipelined_updates_run_in_a_learner_process_beside_the_next_episode(
    tmp_path, monkeypatch, shared_encoder
) -> None:
    """A round of updates runs in the learner process while the next episode plays here: that
    episode is acted by the actor as it was, its transitions wait until the round's networks
    come back, and nothing is lost, nor left behind in the temporary directory."""
    import tempfile

    import torch
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.vec_env import DummyVecEnv

    from policy.residual.agent import AgentConfig, make_sac

    agent = AgentConfig(learning_starts=4, gradient_steps=3, batch_size=4, buffer_size=100)
    agent = replace(agent, shared_encoder=shared_encoder)
    model = make_sac(DummyVecEnv([_random_env(steps=5)]), agent, seed=0, pipelined=True)
    model.set_logger(Logger(None, []))  # as training sets its own
    monkeypatch.setenv("TMPDIR", str(tmp_path))  # the learner's, a new process
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # this process's
    seen = []

    class Watch(BaseCallback):
        def _on_step(self) -> bool:
            actor = sum(float(p.detach().sum()) for p in self.model.actor.parameters())
            seen.append((self.model._in_flight, self.model.replay_buffer.pos, actor))
            return True

    try:
        model.learn(total_timesteps=15, callback=Watch())
    finally:
        model.stop_learner()
    in_flight, pos, actor = zip(*seen, strict=True)
    assert in_flight == (False,) * 5 + (True,) * 10  # a round beside episodes 2 and 3
    assert pos[5:10] == (5,) * 5 and pos[10:] == (10,) * 5  # stored when the round is back
    assert len(set(actor[:10])) == 1 and actor[10] != actor[9]  # round 1's actor from step 11
    assert model.replay_buffer.pos == 15 and model._n_updates == 9
    assert torch.isfinite(model.log_ent_coef).all()
    assert not list(tmp_path.iterdir())  # e.g. SB3's logger makes /tmp/SB3-… unless told not to


def _fill(buffer, space, n: int = 32) -> None:
    """``n`` transitions of seeded random observations of ``space`` into a replay buffer."""
    space.seed(0)
    for _ in range(n):
        o = {k: v[None] for k, v in space.sample().items()}
        o["image"] = o["image"].transpose(0, 3, 1, 2)  # SB3 stores images channel-first
        buffer.add(o, o, np.full((1, 3), 0.1), np.ones(1), np.zeros(1), [{}])


def _random_env(steps: int | None = None) -> type:
    """A Gymnasium env class with the residual's observation space (a 16 px image) whose
    observations are random; it truncates after ``steps`` steps (never, if None)."""
    import gymnasium as gym

    space = gym.spaces.Dict(
        {
            "image": gym.spaces.Box(0, 255, (16, 16, 3), np.uint8),
            "wrench": gym.spaces.Box(-1, 1, (4, 6), np.float32),
            "relative_pose": gym.spaces.Box(-1, 1, (6,), np.float32),
        }
    )

    class RandomObservations(gym.Env):
        observation_space, action_space = space, gym.spaces.Box(-1, 1, (3,), np.float32)

        def reset(self, seed=None, options=None):
            self.t = 0
            return space.sample(), {}

        def step(self, action):
            self.t += 1
            return space.sample(), 0.0, False, self.t == steps, {}

    return RandomObservations


def test_a_checkpointed_buffer_keeps_its_transitions_and_not_its_empty_rows(tmp_path) -> None:
    import gymnasium as gym
    from stable_baselines3.common.save_util import load_from_pkl, save_to_pkl

    from policy.residual.sac_updates import ShiftedReplayBuffer, expand, save_filled

    space = _random_env().observation_space
    space["image"] = gym.spaces.Box(0, 255, (3, 16, 16), np.uint8)  # stored channel-first
    buffer = ShiftedReplayBuffer(400, space, space["relative_pose"], image_shift=2)
    for _ in range(30):
        o = {k: v[None] for k, v in space.sample().items()}
        buffer.add(o, o, np.ones((1, 6)), np.ones(1), np.zeros(1), [{}])
    save_filled(buffer, tmp_path / "filled.pkl")
    save_to_pkl(tmp_path / "whole.pkl", buffer)
    filled, whole = (
        (tmp_path / "filled.pkl").stat().st_size,
        (tmp_path / "whole.pkl").stat().st_size,
    )
    assert filled < whole / 5
    back = expand(load_from_pkl(tmp_path / "filled.pkl"))
    assert back.pos == 30 and back.image_shift == 2 and not back.full
    for key, a in buffer.observations.items():
        np.testing.assert_array_equal(back.observations[key], a)  # whole again: 400 rows
    np.testing.assert_array_equal(back.actions, buffer.actions)
    assert back.sample(8).observations["image"].shape == (8, 3, 16, 16)


def test_a_model_saved_before_the_move_of_its_classes_is_refused_with_what_to_do(
    tmp_path, monkeypatch
) -> None:
    import sys

    from stable_baselines3.common.vec_env import DummyVecEnv

    from policy.residual import actor_critic
    from policy.residual.agent import AgentConfig, load_model, make_sac

    model = make_sac(DummyVecEnv([_random_env()]), AgentConfig(), seed=0)
    model.save(tmp_path / "new.zip")
    assert load_model(tmp_path / "new.zip").policy is not None
    with monkeypatch.context() as m:  # saved as 0.3 did: its classes in policy.residual_agent
        m.setitem(sys.modules, "policy.residual_agent", actor_critic)
        for cls in (actor_critic.ResidualPolicy, actor_critic.ResidualFeatures):
            m.setattr(cls, "__module__", "policy.residual_agent")
        model.save(tmp_path / "old.zip")
    with pytest.raises(ConfigError, match="older cm4rasse"):
        load_model(tmp_path / "old.zip")
