"""The cost of one SAC gradient update of the residual (issue 5's 45-minute budget, issue 25's
15 minutes: 200 of them follow every episode), ours against what it replaced, side by side.

Each method's observation (``ours``: the 64 × 64 attention crop, ``b4``: no image, ``b5``: the
raw image downsized), its SAC as ``make_sac`` builds it (fused Adam in every arm), a replay
buffer of random transitions, batch 64. The arms differ in one thing each from ``ours``:
``shared encoder`` is DrQ's arrangement (``AgentConfig.shared_encoder``: one extractor, run
three times per update instead of five); ``NCHW convolutions`` turns the image branch's
weights back to the contiguous (NCHW) layout that oneDNN ran before they became channels-last;
``SB3 critic`` swaps the forward of the
critic and its target back to SB3's, which builds the graph of the critic's feature extractor
for the actor's loss and for the target (under ``no_grad``) too. Rounds alternate the arms,
since this machine is noisy; the median of the rounds is reported.

    python bench/sac_update.py [--methods ours,b4] [--updates 30] [--rounds 5] [--threads 1]
                               [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.vec_env import DummyVecEnv

from policy.residual.actor_critic import TdFeatureCritic
from policy.residual.agent import AgentConfig, make_sac
from policy.residual.methods import method
from policy.residual.observation import ObservationConfig, Observer

BATCH_FILL = 1000  # transitions in the replay buffer


def sac_for(method_name: str, agent: AgentConfig):
    space = Observer(ObservationConfig(image=method(method_name).image)).space()

    class Random(gym.Env):
        observation_space, action_space = space, gym.spaces.Box(-1, 1, (3,), np.float32)

        def reset(self, seed=None, options=None):
            return space.sample(), {}

        def step(self, action):
            return space.sample(), 0.0, False, False, {}

    model = make_sac(DummyVecEnv([Random]), agent, seed=0)
    model.set_logger(Logger(None, []))
    for _ in range(BATCH_FILL):
        o = {k: v[None] for k, v in space.sample().items()}
        if "image" in o:
            o["image"] = o["image"].transpose(0, 3, 1, 2)  # SB3 stores images channel-first
        model.replay_buffer.add(o, o, np.zeros((1, 3)), np.zeros(1), np.zeros(1), [{}])
    return model


def ms_per_update(model, updates: int) -> float:
    t = time.perf_counter()
    model.train(gradient_steps=updates, batch_size=model.batch_size)
    return 1e3 * (time.perf_counter() - t) / updates


def nchw(model) -> None:
    """The model's convolution weights back in the contiguous layout (before any update, so
    that the optimizer's state is made in it too)."""
    model.policy.to(memory_format=torch.contiguous_format)


#: arm → (its agent, what is done to its model once, the critic's forward)
ARMS = {
    "ours": (AgentConfig(), None, TdFeatureCritic.forward),
    "shared encoder": (AgentConfig(shared_encoder=True), None, TdFeatureCritic.forward),
    "NCHW convolutions": (AgentConfig(), nchw, TdFeatureCritic.forward),
    "SB3 critic": (AgentConfig(), None, ContinuousCritic.forward),
}


def measure(name: str, updates: int, rounds: int) -> dict:
    """One method's arms, each on a model of its own, rounds alternating."""
    models = {}
    for arm, (agent, prepare, forward) in ARMS.items():
        models[arm] = model = sac_for(name, agent)
        if prepare is not None:
            prepare(model)
        TdFeatureCritic.forward = forward
        model.train(gradient_steps=5, batch_size=model.batch_size)  # warm-up
    times: dict[str, list[float]] = {arm: [] for arm in ARMS}
    for _ in range(rounds):
        for arm, (_, _, forward) in ARMS.items():
            TdFeatureCritic.forward = forward
            times[arm].append(ms_per_update(models[arm], updates))
    TdFeatureCritic.forward = ARMS["ours"][2]
    med = {arm: float(np.median(v)) for arm, v in times.items()}
    return {
        "ms_per_update": med,
        "rounds": times,
        "saving": {arm: 1 - med["ours"] / med[arm] for arm in ARMS if arm != "ours"},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--methods", default="ours,b4")
    ap.add_argument("--updates", type=int, default=30)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    result = {
        "machine": platform.processor() or platform.machine(),
        "torch": torch.__version__,
        "threads": a.threads,
        "updates": a.updates,
        "methods": {},
    }
    for name in a.methods.split(","):
        result["methods"][name] = found = measure(name, a.updates, a.rounds)
        line = ", ".join(f"{arm} {ms:.1f}" for arm, ms in found["ms_per_update"].items())
        print(f"{name}: ms per update: {line}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(result, f, indent=2)


if __name__ == "__main__":
    main()
