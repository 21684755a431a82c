"""The same semi-structured trials under different MuJoCo solver options: outcomes and blow-ups.

A *blow-up* is one physics step in which the held object moves in the hand by more than
``JUMP_M`` or turns by more than ``JUMP_RAD``: no grasp slips that fast (1.5 mm in 1.7 ms is
0.9 m/s), so it is the solver, not the grip. Each variant sets fields of ``MjModel.opt``
(``ls_iterations``, ``ls_tolerance``, ``noslip_iterations``, ``impratio``, ``iterations``) on
the evaluation cell, after the cell was built and its grasp settled with ``PhysicsConfig``'s
values; the trials, detector and residual are the same for every variant.

    python bench/solver_options.py --task gear --method ours --model DIR --detector MODEL
        --calibration FILE --attention-detector MODEL --trials 40
        --variants ls_iterations=20 ls_iterations=100 [--json OUT]
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import dataclasses
import json
import time

import mujoco

from policy.experiments.evaluation import EvalConfig, _run, _slots
from workcell.errors import ConfigError

#: Motion of the object in the hand within one physics step that no slip reaches.
JUMP_M, JUMP_RAD = 0.0015, 0.05
OPTIONS = {
    "ls_iterations": int,
    "ls_tolerance": float,
    "noslip_iterations": int,
    "impratio": float,
    "iterations": int,
}


def parse_variant(text: str) -> dict:
    """``"ls_iterations=100,ls_tolerance=0.001"`` → ``{"ls_iterations": 100, ...}``."""
    out = {}
    for item in filter(None, text.split(",")):
        name, _, value = item.partition("=")
        try:
            out[name] = OPTIONS[name](value)
        except (KeyError, ValueError):
            names = ", ".join(OPTIONS)
            raise ValueError(f"variant {text!r}: use NAME=VALUE, NAME one of {names}") from None
    return out


class BlowupCounter:
    """Counts the physics steps of one cell in which the object jumped in the hand, by
    wrapping ``mujoco.mj_step`` while used as a context manager. :meth:`start` begins a trial
    (after the cell's reset has taken the new grasp)."""

    def __init__(self, cell) -> None:
        self.cell, self.count, self._last = cell, 0, None

    def start(self) -> None:
        self.count, self._last = 0, None

    def _step(self, m, d, *args, **kwargs) -> None:
        self._plain(m, d, *args, **kwargs)
        if m is not self.cell.model or args or kwargs:  # not the reset's settling steps
            return
        rel = self.cell.tcp_pose().inverse() @ self.cell.object_pose()
        if self._last is not None:
            moved, turned = self._last.distance(rel)
            self.count += moved > JUMP_M or turned > JUMP_RAD
        self._last = rel

    def __enter__(self) -> BlowupCounter:
        self._plain, mujoco.mj_step = mujoco.mj_step, self._step
        return self

    def __exit__(self, *exc) -> None:
        mujoco.mj_step = self._plain


def run_variant(cfg: EvalConfig, options: dict) -> dict:
    """Every trial of ``cfg`` on a cell of its own whose solver options are ``options``."""
    slots = _slots(cfg)
    cell, outcomes, with_blowup = slots["cell"], collections.Counter(), 0
    t0 = time.monotonic()
    with contextlib.closing(cell), BlowupCounter(cell) as blowups:
        for name, value in options.items():
            setattr(cell.model.opt, name, value)
        for i in range(cfg.trials):
            blowups.start()
            outcomes[_run(slots, i).outcome] += 1
            with_blowup += blowups.count > 0
    return {
        "options": options,
        "outcomes": dict(outcomes),
        "trials": cfg.trials,
        "trials_with_blowup": with_blowup,
        "wall_s": time.monotonic() - t0,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="gear")
    ap.add_argument("--method", default="ours")
    ap.add_argument("--model", default=None, help="run directory of the residual (not for base)")
    ap.add_argument("--detector", required=True)
    ap.add_argument("--calibration", required=True)
    ap.add_argument("--attention-detector", default=None)
    ap.add_argument("--trials", type=int, default=40)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--variants", nargs="+", default=["ls_iterations=20", "ls_iterations=100"])
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    try:
        variants = [(text, parse_variant(text)) for text in args.variants]  # all checked first
        cfg = EvalConfig(
            task=args.task,
            method=args.method,
            model=args.model,
            pose_source="detector",
            detector=args.detector,
            calibration=args.calibration,
            attention_detector=args.attention_detector,
            trials=args.trials,
            seed=args.seed,
            scene="semi_structured",
        )
    except (ValueError, ConfigError) as e:
        ap.error(str(e))
    rows = []
    for text, options in variants:
        row = run_variant(cfg, options)
        rows.append(row)
        print(
            f"{text:40} {row['outcomes']}  blow-ups in {row['trials_with_blowup']} trials "
            f"({row['wall_s']:.0f} s)",
            flush=True,
        )
    if args.json:
        config = dataclasses.asdict(cfg) | {"task": str(cfg.task)}
        with open(args.json, "w") as f:
            json.dump({"config": config, "rows": rows}, f, indent=2)


if __name__ == "__main__":
    main()
