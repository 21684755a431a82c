"""Cost of recording: the same deployment trials with and without full-rate MCAP recording.

Full rate = the MuJoCo state, three transforms, the wrench and the setpoint at every 120 Hz
controller tick, plus every skill-graph event (images are logged only where the stack renders
them anyway, so they are not part of this figure). Trials alternate recorded / not recorded so
that machine noise hits both alike.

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
        plain = EvalConfig(task=args.task, trials=args.trials)
        recorded = EvalConfig(task=args.task, trials=args.trials, record_dir=tmp)
        cell, spec = _cell(plain), plain.spec()
        per_sim = {"plain": [], "recorded": []}
        for i in range(args.trials):
            for name, cfg in (("plain", plain), ("recorded", recorded)):
                t0 = time.perf_counter()
                r = run_trial(cell, spec, cfg, i)
                per_sim[name].append((time.perf_counter() - t0) / r.sim_time)
        size = sum(p.stat().st_size for p in Path(tmp).glob("*.mcap")) / args.trials
    a, b = np.median(per_sim["plain"]), np.median(per_sim["recorded"])
    print(f"{args.task}: wall per sim second {1000 * a:.1f} ms plain, {1000 * b:.1f} ms recorded "
          f"→ recording adds {100 * (b / a - 1):.1f} % (median of {args.trials} trial pairs); "
          f"{size / 1e6:.2f} MB per trial")  # fmt: skip


if __name__ == "__main__":
    main()
