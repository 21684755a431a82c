"""Table III of the paper (issue 6): every method in the semi-structured cell on the same
trials, the board pose from the global detector, next to the paper's figures.

    python bench/table3.py --task peg --detector HOME/models/D-global \
        --calibration HOME/datasets/D/calibration.json --attention-detector HOME/models/D-attention
        [--methods base,b1,spiral,b2,b4,b5,ours] [--classifier DIR]
        [--policies cm4rasse-home/policies] [--run-seed 0]
        [--trials 100] [--seed report|dev|N] [--beside dev|N] [--scene semi_structured]
        [--localisation joint|eq34] [--workers 2] [--out bench/results]

b2 starts from the taught pose and corrects it with ``--classifier`` (``cm4rasse
train-offset-classifier``); spiral is the detector's pose and b2's search without it. The
residual methods (b4, b5, ours) use the trained run ``POLICIES/TASK_METHOD_sRUNSEED``; ours
crops with the attention detector. Each method's summary is written to
``table3_TASK_seedS.json`` as soon as it is done, and a method already there with the same
settings is not run again, so an interrupted table continues where it stopped.
``table3_TASK_seedS.md`` holds the table, with the success rates of seed ``--beside`` (the
development seed by default) in a column of their own where that seed's file has them: a
table's figures are measured on the release's report seed (the default) and the development
figure stands beside them (:mod:`policy.experiments.report_seeds`).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict
from pathlib import Path

from policy.experiments.evaluation import EvalConfig, evaluate
from policy.experiments.report import table3
from policy.experiments.report_seeds import DEVELOPMENT_SEED, REPORT_SEED, parse_seed
from policy.experiments.reproduce import PAPER
from server.cli import add_stack_options, stack_config

RESIDUAL = ("b4", "b5", "ours")


def method_config(a: argparse.Namespace, method: str) -> EvalConfig:
    """One method's trials: the detector's pose, but b2's taught pose and classifier."""
    stack = stack_config(a)
    pose = {"pose_source": "detector", "detector": stack["detector"]}
    pose["calibration"] = stack["calibration"]
    extra = {}
    if method in RESIDUAL:
        extra["model"] = str(a.policies / f"{a.task}_{method}_s{a.run_seed}")
    if method == "ours":
        extra["attention_detector"] = stack["attention_detector"]
    if method == "b2":
        pose = {"pose_source": "taught"}
        extra["model"] = a.classifier
    return EvalConfig(
        task=a.task,
        method=method,
        trials=a.trials,
        seed=a.seed,
        scene=a.scene,
        localisation=a.localisation,
        **pose,
        **extra,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="peg")
    ap.add_argument("--methods", default="base,b1,spiral,b2,b4,b5,ours")
    ap.add_argument("--classifier", default=None, help="b2's offset classifier (its model dir)")
    add_stack_options(ap)  # the residuals by method: --policies and --run-seed
    ap.add_argument("--policies", type=Path, default=Path("cm4rasse-home/policies"))
    ap.add_argument("--run-seed", type=int, default=0, help="training seed of the residual runs")
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--seed", type=parse_seed, default=REPORT_SEED, help="report, dev or N")
    ap.add_argument("--beside", type=parse_seed, default=DEVELOPMENT_SEED, help="dev or N")
    ap.add_argument("--scene", default="semi_structured")
    ap.add_argument("--localisation", choices=["joint", "eq34"], default="joint")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("bench/results"))
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    suffix = "" if a.localisation == "joint" else f"_{a.localisation}"
    path = a.out / f"table3_{a.task}{suffix}_seed{a.seed}.json"
    done = json.loads(path.read_text())["methods"] if path.is_file() else {}
    for method in a.methods.split(","):
        cfg = method_config(a, method)
        settings = json.loads(json.dumps(asdict(cfg), default=str))
        if done.get(method, {}).get("config") == settings:
            print(f"{method}: already in {path}", flush=True)
            continue
        t0 = time.monotonic()
        summary = evaluate(cfg, a.workers)["summary"]
        wall = round(time.monotonic() - t0, 1)
        done[method] = {
            "config": settings,
            "summary": summary,
            "wall_s": wall,
            "workers": a.workers,
        }
        path.write_text(json.dumps({"task": a.task, "methods": done}, indent=1) + "\n")
        print(
            f"{method}: success {summary['success_rate']:.2f} {summary['success_ci95']} steps "
            f"{summary['steps_mean']} failures {summary['failures']}",
            flush=True,
        )
    beside = a.out / f"table3_{a.task}{suffix}_seed{a.beside}.json"
    other = json.loads(beside.read_text())["methods"] if beside.is_file() else {}
    rows = table3(
        {m: r["summary"] for m, r in done.items()},
        PAPER["table3"],
        {m: r["summary"] for m, r in other.items()} if a.beside != a.seed else {},
    )
    path.with_suffix(".md").write_text("\n".join(rows) + "\n")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
