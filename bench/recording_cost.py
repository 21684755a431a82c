"""Cost of recording: the same deployment trials with and without MCAP recording.

A recorded sample = the MuJoCo state, the transforms, the wrench and the setpoint; taken at
30 Hz (the default, every 4th controller tick) or at all 120 Hz (full rate); plus every
skill-graph event. Two stacks:

- ``base``: the base policy with the oracle pose, nothing rendered: physics, controller and
  skill graph only, the cheapest step there is, so the worst case for the overhead;
- ``ours``: the deployed method: the residual network on the attention crop of the
  eye-in-hand image, rendered at every 5 Hz policy step, on a classroom trial with a 5 mm goal
  error. The network is a 1-episode training run made here (a trained one costs the same).
  Recording also logs the residual's actions and the images it saw (crop and eye-in-hand), as
  ``cm4rasse policy evaluate --record`` does; no camera is rendered for the recording alone.

Each trial runs under every variant back to back, in an order rotated from trial to trial, and
the overhead is the median of the per-trial ratios: on a loaded machine, load drifts between
trials far more than within one, and the pairing cancels it. Both clocks are reported: wall
time (what a user waits; includes the fsyncs) and CPU time, this process's and its
recordings' writer process's (what recording costs in work, on whichever core it runs; barely
moved by other processes sharing the cores).

    python bench/recording_cost.py [--trials 6] [--task peg] [--stack base,ours]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from policy.experiments.evaluation import EvalConfig, _cell, _residual, run_trial
from recordings.recorder import WriterProcess
from workcell.task_geometry import TaskKind


def variants(stack: str, task: str, trials: int, tmp: str) -> dict[str, EvalConfig]:
    """Plain, 30 Hz and 120 Hz recording of one stack's trials."""
    extra = {}
    if stack == "ours":
        extra = {
            "method": "ours",
            "model": _tiny_model(task, tmp),
            "cell": "classroom",
            "error_mm": 5.0,
        }
    return {
        "plain": EvalConfig(task=task, trials=trials, **extra),
        "30 Hz": EvalConfig(task=task, trials=trials, record_dir=f"{tmp}/{stack}30", **extra),
        "120 Hz": EvalConfig(
            task=task, trials=trials, record_dir=f"{tmp}/{stack}120", record_every=1, **extra
        ),
    }


def _tiny_model(task: str, tmp: str) -> str:
    from policy.residual.agent import AgentConfig
    from policy.residual.training import TrainConfig, train

    agent = AgentConfig(gradient_steps=2, learning_starts=4, batch_size=4)
    train(TrainConfig(task=task, episodes=1, max_steps=4, agent=agent), Path(tmp) / "model")
    return str(Path(tmp) / "model")


def cpu_time() -> float:
    """This process's CPU time and its recordings' writer process's (read from /proc, in
    clock ticks of 10 ms: figures per trial are that coarse, their medians less so)."""
    writer = WriterProcess._current
    if writer is None:
        return time.process_time()
    stat = Path(f"/proc/{writer.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
    ticks = int(stat[11]) + int(stat[12])  # utime, stime (fields 14, 15 of proc(5))
    return time.process_time() + ticks / os.sysconf("SC_CLK_TCK")


def measure(stack: str, task: str, trials: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        cfgs = variants(stack, task, trials, tmp)
        plain = cfgs["plain"]
        cell, spec, residual = _cell(plain), plain.spec(), _residual(plain)
        recorded = replace(cfgs["120 Hz"], record_dir=f"{tmp}/warm-up")  # not in the sizes
        for warm in (plain, recorded):  # warm-up: renderer, torch, the writer process
            run_trial(cell, spec, warm, trials, residual=residual)
        per_sim = {k: {"wall": [], "CPU": []} for k in cfgs}
        names = list(cfgs)
        for i in range(trials):
            for name in names[i % len(names) :] + names[: i % len(names)]:
                t0, c0 = time.perf_counter(), cpu_time()
                r = run_trial(cell, spec, cfgs[name], i, residual=residual)
                per_sim[name]["wall"].append((time.perf_counter() - t0) / r.sim_time)
                per_sim[name]["CPU"].append((cpu_time() - c0) / r.sim_time)
        sizes = {
            k: sum(p.stat().st_size for p in Path(c.record_dir).glob("*.mcap")) / trials
            for k, c in cfgs.items()
            if c.record_dir
        }
    for clock in ("wall", "CPU"):
        base = np.array(per_sim["plain"][clock])
        print(f"{task}, stack {stack}: {clock} time per sim second, median of {trials} trials")
        for name, v in per_sim.items():
            extra = ""
            if name != "plain":
                ratio = np.array(v[clock]) / base
                q1, overhead, q3 = 100 * (np.percentile(ratio, [25, 50, 75]) - 1)
                extra = f"  {overhead:+.1f} % (IQR {q1:+.1f} to {q3:+.1f}), "
                extra += f"{sizes[name] / 1e6:.2f} MB per trial"
            print(f"  {name:7} {1000 * np.median(v[clock]):6.1f} ms{extra}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=6)
    ap.add_argument("--task", choices=list(map(str, TaskKind)), default="peg")
    ap.add_argument("--stack", default="base,ours", help="comma-separated: base, ours")
    args = ap.parse_args()
    for stack in args.stack.split(","):
        if stack not in ("base", "ours"):
            raise SystemExit(f"unknown stack {stack!r}: use base, ours")
        measure(stack, args.task, args.trials)


if __name__ == "__main__":
    main()
