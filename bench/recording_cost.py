"""Cost of recording: the same deployment trials with and without full-rate MCAP recording.

A recorded sample = the MuJoCo state, the transforms, the wrench and the setpoint; taken at
30 Hz (the default, every 4th controller tick) or at all 120 Hz; plus every skill-graph event.
Images are logged only where the stack renders them anyway, so they are not part of this figure.
Each trial runs under every variant back to back, in an order rotated from trial to trial, and
the overhead is the median of the per-trial ratios: on a loaded machine, load drifts between
trials far more than within one, and the pairing cancels it. Both clocks are reported: wall
time (what a user waits; includes the fsyncs) and this process's CPU time (what recording
costs in work; barely moved by other processes sharing the cores).

    python bench/recording_cost.py [--trials 6] [--task peg]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from policy.evaluation import EvalConfig, _cell, run_trial
from workcell.task_geometry import TaskKind


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=6)
    ap.add_argument("--task", choices=list(map(str, TaskKind)), default="peg")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        variants = {
            "plain": EvalConfig(task=args.task, trials=args.trials),
            "30 Hz": EvalConfig(task=args.task, trials=args.trials, record_dir=f"{tmp}/a"),
            "120 Hz": EvalConfig(
                task=args.task, trials=args.trials, record_dir=f"{tmp}/b", record_every=1
            ),
        }
        cell, spec = _cell(variants["plain"]), variants["plain"].spec()
        per_sim = {k: {"wall": [], "CPU": []} for k in variants}
        names = list(variants)
        for i in range(args.trials):
            for name in names[i % len(names) :] + names[: i % len(names)]:
                cfg = variants[name]
                t0, c0 = time.perf_counter(), time.process_time()
                r = run_trial(cell, spec, cfg, i)
                per_sim[name]["wall"].append((time.perf_counter() - t0) / r.sim_time)
                per_sim[name]["CPU"].append((time.process_time() - c0) / r.sim_time)
        sizes = {k: sum(p.stat().st_size for p in Path(f"{tmp}/{d}").glob("*.mcap")) / args.trials
                 for k, d in (("30 Hz", "a"), ("120 Hz", "b"))}  # fmt: skip
    for clock in ("wall", "CPU"):
        plain = np.array(per_sim["plain"][clock])
        print(f"{args.task}: {clock} time per sim second, median of {args.trials} paired trials")
        for name, v in per_sim.items():
            extra = ""
            if name != "plain":
                ratio = np.array(v[clock]) / plain
                q1, overhead, q3 = 100 * (np.percentile(ratio, [25, 50, 75]) - 1)
                extra = f"  {overhead:+.1f} % (IQR {q1:+.1f} to {q3:+.1f}), "
                extra += f"{sizes[name] / 1e6:.2f} MB per trial"
            print(f"  {name:7} {1000 * np.median(v[clock]):6.1f} ms{extra}")


if __name__ == "__main__":
    main()
