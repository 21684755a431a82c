"""Does the residual earn its place? Base policy alone vs. base + trained residual, side by side
at a fixed injected goal error in the classroom (issue 5).

    python bench/residual_vs_base.py --task gear [--model HOME/policies/gear_ours_s0]
                                     [--error-mm 10[,3,...]] [--trials 100] [--workers 2]
                                     [--out bench/results]

Both arms play the same trials (same seed: same error directions) at each error. Writes
``residual_vs_base_TASK_METHOD.json`` with both summaries per error.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from policy.experiments.evaluation import EvalConfig, evaluate
from policy.residual.agent import PolicyCard


def arm(task: str, method: str, model: Path | None, error_mm: float, a) -> dict:
    cfg = EvalConfig(
        task=task,
        method=method,
        model=str(model) if model else None,
        error_mm=error_mm,
        trials=a.trials,
        seed=a.seed,
        cell="classroom",
    )
    t0 = time.perf_counter()
    s = evaluate(cfg, workers=a.workers)["summary"]
    s["wall_s"] = round(time.perf_counter() - t0, 1)
    steps = f"{s['steps_mean']:.1f} ± {s['steps_std']:.1f}" if s["steps_mean"] else "—"
    print(
        f"{task} {method:5} {error_mm} mm: success {s['success_rate']:.2f} "
        f"[{s['success_ci95'][0]:.2f}, {s['success_ci95'][1]:.2f}] steps {steps} "
        f"failures {s['failures']} ({s['wall_s']} s)",
        flush=True,
    )
    return s


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="gear")
    p.add_argument("--model", type=Path, default=None)
    p.add_argument("--error-mm", default="10", help="comma-separated goal errors (mm)")
    p.add_argument("--trials", type=int, default=100)
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", type=Path, default=Path("bench/results"))
    a = p.parse_args()
    model = a.model or Path("cm4rasse-home/policies") / f"{a.task}_ours_s0"
    card = PolicyCard.load(model)
    errors = [float(e) for e in a.error_mm.split(",")]
    result = {
        "task": a.task,
        "model": {"dir": str(model), **card.__dict__},
        "by_error_mm": {
            str(e): {
                "base": arm(a.task, "base", None, e, a),
                card.method: arm(a.task, card.method, model, e, a),
            }
            for e in errors
        },
    }
    a.out.mkdir(parents=True, exist_ok=True)
    path = a.out / f"residual_vs_base_{a.task}_{card.method}.json"
    path.write_text(json.dumps(result, indent=2) + "\n")
    print(path)


if __name__ == "__main__":
    main()
