"""What a trained residual does: success and mean |a| per wrench axis at fixed goal errors.

Loads a run directory's final model (or its last checkpoint while it trains) and plays
deterministic classroom episodes at each ``--errors-mm`` range, reporting per range the success
rate, steps and the mean absolute action on every axis the policy sets (in units of F_max).
This is how the torque axes were found saturated (CHANGELOG, ``FORCE_AXES``).

    python bench/residual_actions.py RUN_DIR [--errors-mm 0.5,3] [--episodes 3]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from stable_baselines3 import SAC

from policy.residual.env import WRENCH_AXES, InsertionEnv
from policy.residual.training import TrainConfig


def load(run: Path) -> tuple[SAC, TrainConfig]:
    cfg = json.loads((run / "config.json").read_text())
    model = run / "model.zip"
    if not model.is_file():
        model = run / json.loads((run / "latest.json").read_text())["folder"] / "model.zip"
    axes = tuple(cfg.get("axes", WRENCH_AXES))  # runs from before --axes set all six
    train = TrainConfig(
        cfg["task"],
        cfg["method"],
        max_steps=cfg["max_steps"],
        image_size=cfg["image_size"],
        axes=axes,
    )
    return SAC.load(model, device="cpu"), train


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--errors-mm", default="0.5,3")
    ap.add_argument("--episodes", type=int, default=3)
    args = ap.parse_args()
    model, cfg = load(args.run)
    env = InsertionEnv(cfg.env_config())
    print(f"{args.run}: axes {', '.join(cfg.axes)}")
    for E_r in (0.001 * float(e) for e in args.errors_mm.split(",")):
        wins, steps, mean_abs = 0, [], []
        for seed in range(args.episodes):
            obs, _ = env.reset(seed=seed, options={"E_r": E_r})
            done, actions = False, []
            while not done:
                a, _ = model.predict(obs, deterministic=True)
                actions.append(np.abs(a))
                obs, _, terminated, truncated, info = env.step(a)
                done = terminated or truncated
            wins += info["is_success"]
            steps.append(len(actions))
            mean_abs.append(np.mean(actions, axis=0))
        means = np.mean(mean_abs, axis=0)
        per_axis = ", ".join(f"{n} {v:.2f}" for n, v in zip(cfg.axes, means, strict=True))
        print(
            f"  E_r {1000 * E_r:4.1f} mm: success {wins}/{args.episodes}, "
            f"steps {np.mean(steps):5.1f}, mean |a|: {per_axis}"
        )
    env.close()


if __name__ == "__main__":
    main()
