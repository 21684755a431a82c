"""The cost of one SAC gradient update of the residual (issue 5's 45-minute budget: 200 of them
follow every episode), ours against Stable-Baselines3's own critic, side by side.

Each method's observation (``ours``: the 64 × 64 attention crop, ``b4``: no image, ``b5``: the
raw image downsized), its SAC as ``make_sac`` builds it (fused Adam in both arms), a replay
buffer of random transitions, batch 64. ``sb3 critic`` swaps the forward of the critic and
its target back to SB3's, which builds the graph of the critic's feature extractor for the
actor's loss and for the target (under ``no_grad``) too; nothing else differs. Rounds
alternate the two, since this machine is noisy; the median of the rounds is reported.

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


def sac_for(method_name: str):
    space = Observer(ObservationConfig(image=method(method_name).image)).space()

    class Random(gym.Env):
        observation_space, action_space = space, gym.spaces.Box(-1, 1, (3,), np.float32)

        def reset(self, seed=None, options=None):
            return space.sample(), {}

        def step(self, action):
            return space.sample(), 0.0, False, False, {}

    model = make_sac(DummyVecEnv([Random]), AgentConfig(), seed=0)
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--methods", default="ours,b4")
    ap.add_argument("--updates", type=int, default=30)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    forwards = {"ours": TdFeatureCritic.forward, "sb3 critic": ContinuousCritic.forward}
    result = {
        "machine": platform.processor() or platform.machine(),
        "threads": a.threads,
        "updates": a.updates,
        "methods": {},
    }
    for name in a.methods.split(","):
        model = sac_for(name)
        model.train(gradient_steps=5, batch_size=model.batch_size)  # warm-up
        rounds: dict[str, list[float]] = {k: [] for k in forwards}
        for _ in range(a.rounds):
            for label, forward in forwards.items():
                TdFeatureCritic.forward = forward
                rounds[label].append(ms_per_update(model, a.updates))
        TdFeatureCritic.forward = forwards["ours"]
        med = {k: float(np.median(v)) for k, v in rounds.items()}
        result["methods"][name] = {
            "ms_per_update": med,
            "rounds": rounds,
            "saving": 1 - med["ours"] / med["sb3 critic"],
        }
        print(
            f"{name}: ours {med['ours']:.1f} ms, sb3 critic {med['sb3 critic']:.1f} ms per "
            f"update (rounds {[round(x, 1) for x in rounds['ours']]} / "
            f"{[round(x, 1) for x in rounds['sb3 critic']]})"
        )
    if a.json:
        with open(a.json, "w") as f:
            json.dump(result, f, indent=2)


if __name__ == "__main__":
    main()
