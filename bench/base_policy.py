"""Base policy (coarse operation alone) with the oracle pose: success at zero injected goal
error, and the sweep of injected error that shows where it breaks down (issue 3).

    python bench/base_policy.py [--trials 100] [--sweep-trials 50] [--workers 2]
                                [--out bench/results]

Writes ``base_policy.json`` (all summaries) and ``base_policy_sweep.png`` to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from policy.experiments.evaluation import EvalConfig, evaluate  # noqa: E402
from workcell.task_geometry import TaskKind  # noqa: E402

SWEEP_MM = (0.0, 0.25, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0)


def run(task: TaskKind, error_mm: float, trials: int, seed: int, workers: int) -> dict:
    t0 = time.perf_counter()
    s = evaluate(EvalConfig(task=task, error_mm=error_mm, trials=trials, seed=seed), workers)[
        "summary"
    ]
    s["wall_s"] = time.perf_counter() - t0
    print(
        f"{task} {error_mm:5.2f} mm: success {s['success_rate']:.3f} "
        f"[{s['success_ci95'][0]:.3f}, {s['success_ci95'][1]:.3f}] "
        f"steps {s['steps_mean'] or float('nan'):.1f} ± {s['steps_std'] or float('nan'):.1f} "
        f"failures {s['failures']} ({s['wall_s']:.0f} s)",
        flush=True,
    )
    return s


def plot(sweep: dict[str, list[dict]], path: Path) -> None:
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for task, rows in sweep.items():
        x = [r["config"]["error_mm"] for r in rows]
        y = [r["success_rate"] for r in rows]
        lo = [r["success_rate"] - r["success_ci95"][0] for r in rows]
        hi = [r["success_ci95"][1] - r["success_rate"] for r in rows]
        ax.errorbar([max(v, 0.1) for v in x], y, yerr=[lo, hi], marker="o", capsize=3, label=task)
    ax.set_xscale("log")
    ax.set_xticks(
        [0.1, 0.25, 0.5, 1, 2, 5, 10, 20], ["0", "0.25", "0.5", "1", "2", "5", "10", "20"]
    )
    ax.set_xlabel("injected goal error (mm)")
    ax.set_ylabel("success rate (95 % CI)")
    ax.set_ylim(-0.03, 1.03)
    ax.set_title("Base policy alone (oracle pose, free board)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--sweep-trials", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("bench/results"))
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    result = {"zero_error": {}, "sweep": {}, "date": time.strftime("%Y-%m-%d")}
    for task in TaskKind:
        result["zero_error"][str(task)] = run(task, 0.0, args.trials, args.seed, args.workers)
    for task in TaskKind:
        result["sweep"][str(task)] = [
            run(task, e, args.sweep_trials, args.seed + 1, args.workers) for e in SWEEP_MM
        ]
        (args.out / "base_policy.json").write_text(json.dumps(result, indent=2) + "\n")
    plot(result["sweep"], args.out / "base_policy_sweep.png")


if __name__ == "__main__":
    main()
