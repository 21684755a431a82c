"""The same semi-structured trials under different MuJoCo solver options: outcomes and blow-ups.

A *blow-up* is one physics step in which the held object moves more than ``JUMP`` in the
hand: no grasp slips that fast, so it is the solver, not the grip. Each variant sets fields
of ``MjModel.opt`` (``ls_iterations``, ``ls_tolerance``, ``noslip_iterations``, ``impratio``,
``iterations``) on the evaluation cell, which everything else leaves as ``PhysicsConfig`` makes
it; the trials, detector and residual are the same for every variant.

    python bench/solver_options.py --task gear --method ours --model DIR --detector MODEL
        --calibration FILE --attention-detector MODEL --trials 40
        --variants "ls_iterations=20" "ls_iterations=100" [--json OUT]
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import json
import time

import mujoco

from policy.evaluation import EvalConfig, _run, _slots

#: Object motion in the hand within one physics step (m) that no slip reaches.
JUMP = 0.0015
OPTIONS = {"ls_iterations": int, "ls_tolerance": float, "noslip_iterations": int,
           "impratio": float, "iterations": int}  # fmt: skip


def parse_variant(text: str) -> dict:
    """``"ls_iterations=100,ls_tolerance=0.001"`` → ``{"ls_iterations": 100, ...}``."""
    out = {}
    for item in filter(None, text.split(",")):
        name, _, value = item.partition("=")
        if name not in OPTIONS or not value:
            names = ", ".join(OPTIONS)
            raise SystemExit(f"variant {text!r}: use NAME=VALUE with NAME one of {names}")
        out[name] = OPTIONS[name](value)
    return out


@contextlib.contextmanager
def blowup_counter(cell):
    """Wrap ``mujoco.mj_step`` while in the block: the yielded list's one number counts the
    physics steps of ``cell`` in which the object jumped more than ``JUMP`` in the hand."""
    plain, seen, last = mujoco.mj_step, [0], [0.0]

    def step(m, d, *args, **kwargs):
        plain(m, d, *args, **kwargs)
        if m is cell.model and not args and not kwargs:  # not the reset's settling steps
            offset = cell.slip().offset
            seen[0] += offset - last[0] > JUMP
            last[0] = offset

    mujoco.mj_step = step
    try:
        yield seen
    finally:
        mujoco.mj_step = plain


def run_variant(cfg: EvalConfig, options: dict) -> dict:
    slots = _slots(cfg)
    for name, value in options.items():
        setattr(slots["cell"].model.opt, name, value)
    outcomes, with_blowup, t0 = collections.Counter(), 0, time.monotonic()
    with blowup_counter(slots["cell"]) as blowups:
        for i in range(cfg.trials):
            blowups[0] = 0
            outcomes[_run(slots, i).outcome] += 1
            with_blowup += blowups[0] > 0
    return {"options": options, "outcomes": dict(outcomes), "trials": cfg.trials,
            "trials_with_blowup": with_blowup, "wall_s": time.monotonic() - t0}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="gear")
    ap.add_argument("--method", default="ours")
    ap.add_argument("--model", default=None)
    ap.add_argument("--detector", required=True)
    ap.add_argument("--calibration", required=True)
    ap.add_argument("--attention-detector", default=None)
    ap.add_argument("--trials", type=int, default=40)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--variants", nargs="+", default=["ls_iterations=20", "ls_iterations=100"])
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    cfg = EvalConfig(task=args.task, method=args.method, model=args.model, pose_source="detector",
                     detector=args.detector, calibration=args.calibration,
                     attention_detector=args.attention_detector, trials=args.trials,
                     seed=args.seed, scene="semi_structured")  # fmt: skip
    variants = {text: parse_variant(text) for text in args.variants}  # all checked first
    rows = []
    for text, options in variants.items():
        row = run_variant(cfg, options)
        rows.append(row)
        print(f"{text:40} {row['outcomes']}  blow-ups in {row['trials_with_blowup']} trials "
              f"({row['wall_s']:.0f} s)", flush=True)  # fmt: skip
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"config": cfg.__dict__ | {"task": str(cfg.task)}, "rows": rows}, f, indent=2)


if __name__ == "__main__":
    main()
