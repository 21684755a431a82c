"""Table I: calibration standard deviation for k = 8, 19, 38 manual labels, manual vs all.

A staged dataset (board teleported to each placement: m placements over S_uncon × n offsets
around the bottleneck, both cameras rendered) is labelled by the simulated annotator (2 px
clicks) on k images per camera, chosen by farthest-point sampling (and, for comparison, at
random); eq. 10–12 are fitted and measured: on the manual labels (fit residual) and on all
images against the simulator's ground truth. Repeated over annotator seeds.

    python bench/calibration_std.py [--task peg] [--points 48] [--poses 8] [--seeds 5]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from perception.calibration.calibration_file import calibrate, calibration_std, choose_images
from perception.dataset.collection_plan import plan_collection, write_staged_dataset
from perception.dataset.directory import Dataset
from perception.labelling.annotator import SimulatedAnnotator
from policy.task.task_spec import load_builtin
from workcell.scene import EYE_IN_HAND, EYE_TO_HAND, BoardMode, SceneConfig
from workcell.task_geometry import TaskKind
from workcell.workcell import Workcell, WorkcellConfig

FIGURES = ("cTr_px", "features_px", "J_px", "rTc_mm")


def chosen(dataset: Dataset, k: int, selection: str, seed: int) -> list[str]:
    if selection == "fps":
        c = choose_images(dataset, k)
        return c[EYE_TO_HAND] + c[EYE_IN_HAND]
    rng = np.random.default_rng(seed)
    return [
        i
        for cam in (EYE_TO_HAND, EYE_IN_HAND)
        for i in rng.choice(dataset.image_ids(cam), k, False)
    ]


def std_rows(dataset: Dataset, ks, seeds: int, selections=("fps", "random")) -> list[dict]:
    """Table I's rows: for each k and image choice, mean and std over annotator seeds of each
    figure, on the manual labels and on all images."""
    rows = []
    for k in ks:
        for selection in selections:
            runs = []
            for seed in range(seeds):
                labels = SimulatedAnnotator(2.0, seed).label(
                    dataset, chosen(dataset, k, selection, seed)
                )
                runs.append(calibration_std(calibrate(dataset, labels), dataset, labels))
            row = {"k": k, "selection": selection}
            for part in ("manual", "all"):
                for f in FIGURES:
                    v = [r[part][f] for r in runs]
                    row[f"{part}.{f}"] = (float(np.mean(v)), float(np.std(v)))
            rows.append(row)
    return rows


def stage(root: Path, task: TaskKind, m: int, n: int) -> tuple[Dataset, float]:
    spec = load_builtin(task)
    s = spec.s_uncon
    plan = plan_collection(((s.x.lo, s.x.hi), (s.y.lo, s.y.hi), (s.rz.lo, s.rz.hi)), m, n)
    with Workcell(WorkcellConfig(scene=SceneConfig(task=task, board_mode=BoardMode.FREE))) as cell:
        t0 = time.perf_counter()
        dataset = write_staged_dataset(root, cell, plan, spec.key_poses["bottleneck"])
        return dataset, (time.perf_counter() - t0) / len(dataset.samples)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", choices=list(map(str, TaskKind)), default="peg")
    ap.add_argument("--points", type=int, default=48)
    ap.add_argument("--poses", type=int, default=8)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--ks", type=int, nargs="+", default=[8, 19, 38])
    ap.add_argument("--out", type=Path, default=Path("bench/results/calibration_std.json"))
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        dataset, per_sample = stage(Path(tmp), TaskKind(args.task), args.points, args.poses)
        rows = std_rows(dataset, args.ks, args.seeds)
    n = len(dataset.samples)
    result = {"task": args.task, "samples": n, "seeds": args.seeds, "capture_s": per_sample}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({**result, "rows": rows}, indent=1) + "\n")
    print(
        f"{args.task}: {n} samples ({args.points} × {args.poses}), staged capture "
        f"{per_sample * 1e3:.0f} ms/sample, {args.seeds} annotator seeds, mean ± std"
    )
    columns = [f"{part}.{f}" for part in ("manual", "all") for f in FIGURES]
    print(f"| k | choice | manual % | {' | '.join(columns)} |")
    print("|---" * (3 + len(columns)) + "|")
    for r in rows:
        cells = " | ".join(f"{r[c][0]:.2f} ± {r[c][1]:.2f}" for c in columns)
        print(f"| {r['k']} | {r['selection']} | {100 * r['k'] / n:.1f} | {cells} |")


if __name__ == "__main__":
    main()
