"""Robustness sweeps of issue 6: success vs. distractor count, board rz range and light level.

Each sweep changes one field of the built-in semi-structured scene file and keeps the rest;
every point is a ``cm4rasse policy evaluate`` run of each method with the board pose from the global
detector (``--detector``, ``--calibration``), on the same trials (same seed). Writes
``robustness_TASK.json`` (every summary) and ``robustness_TASK.png`` (success rate with its
95 % Wilson interval, one panel per sweep).

    python bench/robustness.py --task peg --detector HOME/models/D-global \
        --calibration HOME/datasets/D/calibration.json [--methods base,b1,spiral]
        [--policy RUN --attention-detector M]   # adds ours
        [--trials 30] [--workers 2] [--quick] [--out bench/results]
"""

from __future__ import annotations

import argparse
import json
import tempfile
from dataclasses import replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from policy.experiments.evaluation import EvalConfig, evaluate  # noqa: E402
from policy.experiments.report_seeds import REPORT_SEED, parse_seed
from policy.task.scene_file import SceneFile, load_scene  # noqa: E402
from server.cli import add_stack_options, stack_config  # noqa: E402

#: sweep → (values, axis label). The rz range stays inside the task spec's ±30°: beyond it,
#: c1 refuses the board whatever perception does.
SWEEPS = {
    "distractors": ([0, 3, 6, 12, 24], "distractor count"),
    "rz_deg": ([0, 10, 20, 30], "board rz range ± (°)"),
    "light": ([0.3, 0.6, 1.0, 1.5, 2.5], "light level (× nominal)"),
}
QUICK_VALUES = {"distractors": [0, 12], "rz_deg": [0, 30], "light": [0.3, 2.5]}


def scene_at(base: SceneFile, sweep: str, value: float) -> SceneFile:
    """The base scene with one field set: a fixed light level, a distractor count, an rz."""
    if sweep == "rz_deg":
        return replace(base, name=f"{base.name}-rz{value}", rz_deg=float(value))
    v = base.variation
    if sweep == "distractors":
        v = replace(v, distractors=int(value))
    else:
        v = replace(v, light=(float(value), float(value)))
    return replace(base, name=f"{base.name}-{sweep}{value}", variation=v)


def run(a: argparse.Namespace, tmp: Path) -> dict:
    base = load_scene("semi_structured")
    stack = stack_config(a)
    methods = a.methods.split(",") + (["ours"] if stack["model"] else [])
    common = {
        "task": a.task,
        "pose_source": "detector",
        "trials": a.trials,
        "seed": a.seed,
        "detector": stack["detector"],
        "calibration": stack["calibration"],
    }
    out: dict = {"task": a.task, "trials": a.trials, "seed": a.seed, "sweeps": {}}
    for sweep, (values, _) in SWEEPS.items():
        points = []
        for value in QUICK_VALUES[sweep] if a.quick else values:
            path = tmp / f"{sweep}-{value}.json"
            path.write_text(json.dumps(scene_at(base, sweep, value).to_json()))
            row = {"value": value}
            for method in methods:
                extra = (
                    {"model": stack["model"], "attention_detector": stack["attention_detector"]}
                    if method == "ours"
                    else {}
                )
                cfg = EvalConfig(method=method, scene=str(path), **common, **extra)
                s = evaluate(cfg, a.workers)["summary"]
                row[method] = s
                print(
                    f"{sweep} = {value}: {method} success {s['success_rate']:.2f} "
                    f"{s['success_ci95']} failures {s['failures']}",
                    flush=True,
                )
            points.append(row)
        out["sweeps"][sweep] = points
    return out


def plot(result: dict, path: Path) -> None:
    fig, axes = plt.subplots(1, len(SWEEPS), figsize=(4.2 * len(SWEEPS), 3.4), sharey=True)
    for ax, (sweep, (_, label)) in zip(axes, SWEEPS.items(), strict=True):
        points = result["sweeps"][sweep]
        methods = [k for k in points[0] if k != "value"]
        x = [p["value"] for p in points]
        for m in methods:
            y = [p[m]["success_rate"] for p in points]
            lo = [p[m]["success_rate"] - p[m]["success_ci95"][0] for p in points]
            hi = [p[m]["success_ci95"][1] - p[m]["success_rate"] for p in points]
            ax.errorbar(x, y, yerr=[lo, hi], marker="o", capsize=3, label=m)
        ax.set(xlabel=label, ylim=(-0.05, 1.05), title=sweep)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel(f"success ({result['trials']} trials, 95 % CI)")
    axes[-1].legend()
    fig.suptitle(f"{result['task']}: semi-structured cell, pose from the global detector")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="peg")
    ap.add_argument("--methods", default="base,b1,spiral")
    add_stack_options(ap)  # --policy adds ours
    ap.add_argument("--trials", type=int, default=30)
    ap.add_argument("--seed", type=parse_seed, default=REPORT_SEED, help="report, dev or N")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="two values per sweep")
    ap.add_argument("--out", type=Path, default=Path("bench/results"))
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        result = run(a, Path(tmp))
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / f"robustness_{a.task}.json").write_text(json.dumps(result, indent=1) + "\n")
    plot(result, a.out / f"robustness_{a.task}.png")
    print(a.out / f"robustness_{a.task}.png")


if __name__ == "__main__":
    main()
