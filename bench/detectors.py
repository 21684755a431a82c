"""Table II: both detectors, pre-trained + fine-tuned vs from scratch, on a held-out set with
distractors; board localisation error (eq. 3–4); training and inference time.

1. Each detector is pre-trained on a rendered, procedurally varied set (``cm4rasse
   pretrain-detector``).
2. For each of Table II's sizes, a task dataset of m placements × n offsets is staged with
   scene variation (distractors, table, light, camera noise), labelled by the simulated
   annotator on 8 images per camera and calibrated (eq. 10–12). The calibration is then
   self-calibrated: refitted on the pre-trained detectors' boxes over every image, each map
   kept only if it agrees with the clicks (``cm4rasse dataset calibrate --refine-global
   pretrained-global --refine-attention pretrained-attention``; ``--labels clicks`` skips
   this; ``--labels truth`` labels every image from the simulator instead, the ceiling of
   any labelling). Every image is auto-labelled from it (20 % of the placements held out).
3. A held-out test set of fresh random placements, also varied, is labelled from the
   simulator's ground truth.
4. Each pre-trained detector is fine-tuned on each task dataset (``train-detector --init``);
   the same training from scratch for comparison. All are evaluated on the one test set by
   pycocotools (``eval-detector``); the global ones also localise the test boards with their
   dataset's calibration. Detections of the models of the largest dataset on test images are
   drawn beside the JSON: ``bench/results/detectors_{global,attention}.png`` by default.

Budgets (``BUDGETS``): the default is the full run (about 2 h of one core for pre-training
and 8 min per fine-tuning of the 120-sample set); ``--budget sizes`` has every row of Table II
after the small pre-training (about an hour); ``--small`` is a run of a few minutes. ``--set
KEY=N`` replaces one of a budget's counts: issue 4's goals are met by ``--small --sizes 30x4
--set synthetic=1000 --set pre_epochs=20 --set fine_epochs=60`` (BENCHMARKS.md). A run
killed part-way resumes where it stopped when given the same ``--home``.

    python bench/detectors.py [--budget full|sizes|small] [--small] [--sizes 10x20] [--home DIR]
                              [--set KEY=N …] [--threads 1]
                              [--labels self-calibrated|clicks|truth]
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from perception.calibration.calibration_file import CALIBRATION, Calibration
from perception.calibration.fits import wrap_angle
from perception.dataset.collection_plan import plan_collection, write_staged_dataset
from perception.dataset.directory import Dataset
from perception.detector.data import load_image
from perception.detector.model import Detector
from perception.detector.train import TrainConfig
from perception.labelling.autolabel import truth_labels
from perception.labelling.export import DETECTORS, export_all, export_coco
from perception.workflow import labelling_steps as workflow
from perception.workflow.detector_runs import (
    ensure_synthetic,
    evaluate_on_dataset,
    pretrain,
    synthetic_name,
    train_on_dataset,
)
from perception.workflow.pretraining_set import SyntheticConfig
from policy.experiments.embodied_collection import placement_errors
from policy.experiments.reproduce import refit
from policy.task.task_spec import load_builtin
from workcell.scene import EYE_TO_HAND, BoardMode, SceneConfig
from workcell.task_geometry import TaskKind
from workcell.variation import SceneVariation
from workcell.workcell import Workcell, WorkcellConfig

#: Table II's dataset sizes: 10, 30, 60, 120, 180, 384 samples as placements × offsets.
TABLE2_SIZES = [(5, 2), (10, 3), (10, 6), (15, 8), (18, 10), (24, 16)]
#: Full: Table II's sizes, "10 augmented to 300", the issue's 100 test placements, the long
#: pre-training; sizes: the same rows after the small pre-training, from scratch only at
#: 10 × 3 (about an hour of one core); small: one size, a few minutes.
BUDGETS = {
    "full": dict(
        sizes=TABLE2_SIZES,
        scratch=TABLE2_SIZES,
        augmented=((5, 2), 300),
        test=100,
        synthetic=2000,
        boards=8,
        pre_epochs=20,
        fine_epochs=60,
    ),
    "sizes": dict(
        sizes=TABLE2_SIZES,
        scratch=[(10, 3)],
        augmented=((5, 2), 300),
        test=100,
        synthetic=240,
        boards=4,
        pre_epochs=10,
        fine_epochs=30,
    ),
    "small": dict(
        sizes=[(10, 3)],
        scratch=[(10, 3)],
        augmented=None,
        test=20,
        synthetic=240,
        boards=4,
        pre_epochs=10,
        fine_epochs=30,
    ),
}
COLOURS = [(0, 255, 0), (255, 60, 60), (60, 120, 255)]
REFINED = "calibration-refined.json"
#: The fit to the 8 clicks alone, kept beside the self-calibrated ``calibration.json``.
CLICKS = "calibration-clicks.json"
#: The ``--labels`` a task dataset was auto-labelled with: one mode per home.
LABELS_MODE = "labels-mode.txt"
LABELS = ("self-calibrated", "clicks", "truth")


#: The budget's counts that ``--set`` may replace.
COUNTS = ("test", "synthetic", "boards", "pre_epochs", "fine_epochs")


def _budget_item(text: str) -> tuple[str, int]:
    """``KEY=N`` of ``--set``: a budget count and its positive value."""
    key, _, value = text.partition("=")
    if key not in COUNTS or not value.isdigit() or int(value) < 1:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected KEY=N with N ≥ 1 and KEY one of " f"{', '.join(COUNTS)}"
        )
    return key, int(value)


def s_uncon_of(task: TaskKind):
    s = load_builtin(task).s_uncon
    return ((s.x.lo, s.x.hi), (s.y.lo, s.y.hi), (s.rz.lo, s.rz.hi))


def stage(home: Path, name: str, task: TaskKind, m: int, n: int, seed: int) -> Dataset:
    """A varied staged dataset ``HOME/datasets/NAME`` (reused when it exists)."""
    root = home / "datasets" / name
    if (root / "dataset.json").exists():
        return Dataset.load(root)
    scene = SceneConfig(task=task, board_mode=BoardMode.FREE, distractors=6, table_textures=4)
    plan = plan_collection(s_uncon_of(task), m, n, seed=seed)
    bottleneck = load_builtin(task).key_poses["bottleneck"]
    with Workcell(WorkcellConfig(scene=scene)) as cell:
        return write_staged_dataset(root, cell, plan, bottleneck, seed, SceneVariation())


def test_set(home: Path, task: TaskKind, points: int) -> Dataset:
    """Fresh placements, one offset each, labelled from the ground truth, all in ``val``."""
    dataset = stage(home, f"test-{points}", task, points, 1, seed=1000)
    boxes = truth_labels(dataset)
    split = {s.id: "val" for s in dataset.samples}
    for view, (camera, classes) in DETECTORS.items():
        out = dataset.root / "export" / view / "coco"
        export_coco(out, dataset, camera, classes, boxes[camera], split)
    return dataset


def draw(model: Path, dataset: Dataset, camera: str, out: Path, n: int = 4) -> None:
    """Detections (confidence ≥ 0.3) on the first ``n`` test images, tiled into one PNG."""
    detector = Detector.load(model)
    tiles = []
    for s in dataset.samples[:n]:
        image = load_image(dataset.path(s.images[camera])).copy()
        for d in detector.detect(image, 0.3):
            u0, v0, u1, v1 = (round(c) for c in d.box)
            cv2.rectangle(image, (u0, v0), (u1, v1), COLOURS[d.cls % 3], 1)
            cv2.putText(
                image,
                f"{detector.cfg.classes[d.cls]} {d.score:.2f}",
                (u0, v0 - 3),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.35,
                COLOURS[d.cls % 3],
                1,
            )
        tiles.append(image)
    rows = [np.hstack(tiles[i : i + 2]) for i in range(0, len(tiles), 2)]
    tiled = np.vstack(rows)
    h, w = tiled.shape[:2]  # 70 %: noisy scenes compress badly, keep the file under 1 MB
    tiled = cv2.resize(tiled, (int(0.7 * w), int(0.7 * h)), interpolation=cv2.INTER_AREA)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), cv2.cvtColor(tiled, cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {out}")


def task_dataset(home: Path, task: TaskKind, m: int, n: int, labels: str) -> tuple[str, dict]:
    """Stage (or reuse), label (8 + 8 simulated clicks), calibrate, self-calibrate on the
    pre-trained detectors' boxes (``labels == "self-calibrated"``) and auto-label a task
    dataset of m × n samples; its name and calibration figures (Table I's: the clicks' fit)."""
    name = f"task-{m}x{n}"
    reused = (home / "datasets" / name / "dataset.json").exists()
    t0 = time.perf_counter()
    dataset = stage(home, name, task, m, n, seed=0)
    capture_s = None if reused else (time.perf_counter() - t0) / len(dataset.samples)
    mode = dataset.root / LABELS_MODE
    if mode.exists() and mode.read_text() != labels:
        raise SystemExit(
            f"{dataset.root} was labelled with --labels {mode.read_text()}, and its "
            "models trained on those labels: use another --home"
        )
    workflow.label_simulated(dataset.root, k=8)
    calibration = workflow.calibrate_dataset(dataset.root)
    shutil.copyfile(dataset.root / CALIBRATION, dataset.root / CLICKS)
    figures = {
        "samples": len(dataset.samples),
        "capture_s_per_sample": capture_s,
        "std": calibration["std"],
    }
    if dataset.collection["method"] == "embodied":  # where the robot put the board, vs the truth
        figures["placement_error"] = placement_errors(dataset)
    if labels == "self-calibrated":
        t0 = time.perf_counter()
        selfcal = refit(home, name, {v: f"pretrained-{v}" for v in DETECTORS})
        figures["self_calibration"] = selfcal | {"seconds": time.perf_counter() - t0}
    mode.write_text(labels)
    if labels == "truth":  # the ceiling: what the detector learns from exact boxes
        export_all(dataset, truth_labels(dataset), 0.2, 0)
    else:
        workflow.autolabel_dataset(dataset.root)
    return name, figures


def largest_task_dataset(home: Path) -> str:
    """The calibrated ``task-MxN`` dataset of the home with the most samples (m · n)."""
    names = [p.parent.name for p in (home / "datasets").glob("task-*/calibration.json")]
    return max(names, key=lambda name: math.prod(map(int, name[len("task-") :].split("x"))))


def calibration_floor(test: Dataset, calibration: Path) -> dict:
    """Eq. 3–4 from the *true* pixels of the test images: the calibration's own share of the
    localisation error (mean / max mm, mean / max °)."""
    cal = Calibration.load(calibration).eye_to_hand
    mm, deg = [], []
    for s in test.samples:
        t = s.truth[EYE_TO_HAND]
        px = t.pixels()
        x, y, rz = cal.localise(px["board_origin"], px["feature_1"], px["feature_2"])[0]
        mm.append(1e3 * np.hypot(x - t.board[0], y - t.board[1]))
        deg.append(abs(np.degrees(wrap_angle(rz - t.board[5]))))
    return {
        "mean_mm": float(np.mean(mm)),
        "max_mm": float(np.max(mm)),
        "mean_deg": float(np.mean(deg)),
        "max_deg": float(np.max(deg)),
    }


def run(home: Path, task: TaskKind, b: dict, threads: int, out: Path, labels: str) -> dict:
    torch.set_num_threads(threads)
    test = test_set(home, task, b["test"])
    s_uncon = s_uncon_of(task)
    bottlenecks = {t: load_builtin(t).key_poses["bottleneck"] for t in TaskKind}
    synthetic = SyntheticConfig(samples=b["synthetic"], boards=b["boards"])
    pre, fine = TrainConfig(epochs=b["pre_epochs"]), TrainConfig(epochs=b["fine_epochs"])
    reused = (home / "datasets" / synthetic_name(synthetic) / "dataset.json").exists()
    t = time.perf_counter()
    ensure_synthetic(home, synthetic, s_uncon, bottlenecks)
    render_s = None if reused else (time.perf_counter() - t) / synthetic.samples
    pre_runs = {v: pretrain(home, v, synthetic, pre, s_uncon, bottlenecks) for v in DETECTORS}
    datasets = dict(task_dataset(home, task, m, n, labels) for m, n in b["sizes"])
    for name, d in datasets.items():
        d["calibration_floor"] = calibration_floor(test, home / "datasets" / name / CLICKS)
        if "std" in d.get("self_calibration", {}):
            floor = calibration_floor(test, home / "datasets" / name / CALIBRATION)
            d["self_calibration"]["calibration_floor"] = floor
    rows = []
    scratch = {f"task-{m}x{n}" for m, n in b["scratch"]}
    for view, pre_run in pre_runs.items():
        rows.append(_row(home, test, view, "pretrained only", None, f"pretrained-{view}", pre_run))
        for name, figures in datasets.items():
            for label, init in (
                ("pretrained + fine-tuned", f"pretrained-{view}"),
                ("from scratch", None),
            ):
                if init is None and name not in scratch:
                    continue
                summary = train_on_dataset(home, name, view, fine, s_uncon, init=init)
                model = f"{name}-{view}" + ("" if init else "-scratch")
                rows.append(_row(home, test, view, label, name, model, summary))
                if view == "global" and init:
                    rows.append(refined_row(home, name, model, summary, test, figures))
        if b["augmented"]:
            rows.append(augmented_row(home, test, task, view, b["augmented"], fine, labels))
        largest = f"{list(datasets)[-1]}-{view}"
        draw(
            home / "models" / largest,
            test,
            DETECTORS[view][0],
            out.with_name(f"{out.stem}_{view}.png"),
        )
    return {
        "task": str(task),
        "budget": b,
        "manual_labels_per_camera": 8,
        "labels": labels,
        "render_s_per_sample": render_s,
        "datasets": datasets,
        "test_samples": len(test.samples),
        "rows": rows,
    }


def augmented_row(
    home: Path, test: Dataset, task: TaskKind, view: str, augmented, fine: TrainConfig, labels: str
) -> dict:
    """Table II's "10 augmented to 300": the pre-trained detector fine-tuned on the smallest
    dataset, each epoch 300 fresh augmentations of its training images."""
    (m, n), k = augmented
    name, _ = task_dataset(home, task, m, n, labels)  # staged, labelled, calibrated (or reused)
    model = f"{name}-{view}-aug{k}"
    summary = train_on_dataset(
        home,
        name,
        view,
        fine,
        s_uncon_of(task),
        init=f"pretrained-{view}",
        name=model,
        augment_to=k,
    )
    return _row(
        home, test, view, f"pretrained + fine-tuned, augmented to {k}", name, model, summary
    )


def refined_row(home: Path, name: str, model: str, summary, test: Dataset, figures: dict) -> dict:
    """The fine-tuned global detector again, localising with its dataset's calibration refined
    on its own boxes over every image (``cm4rasse dataset calibrate --refine-global``); the refined
    calibration's Table I figures and floor go into the dataset's figures."""
    t0 = time.perf_counter()
    out = home / "datasets" / name / REFINED  # beside the one the labels came from
    refined = workflow.refine_calibration(
        home / "datasets" / name, home / "models" / model, out=out
    )
    figures["refined"] = {
        "std": refined["std"],
        "rejected": refined["refined_with"]["rejected"],
        "agreement": refined["refined_with"]["agreement"],
        "refine_s": time.perf_counter() - t0,
        "calibration_floor": calibration_floor(test, out),
    }
    return _row(home, test, "global", "fine-tuned + refined calibration", name, model, summary, out)


def _row(
    home: Path,
    test: Dataset,
    view: str,
    label: str,
    dataset: str | None,
    model: str,
    summary,
    calibration: Path | None = None,
) -> dict:
    """Table II's figures of one model on the test set; localisation with ``calibration``, by
    default the one the labels of the dataset it was trained on came from (for the pre-trained
    one: of the largest task dataset)."""
    cal = calibration or home / "datasets" / (dataset or largest_task_dataset(home)) / CALIBRATION
    figures = evaluate_on_dataset(home, test.root.name, model, "val", calibration=cal)
    return {
        "view": view,
        "training": label,
        "dataset": dataset,
        "train_s": summary["seconds"],
        "train_images": summary["images"],
        **figures,
    }


def table(result: dict) -> str:
    lines = [
        "| detector | training | data | P | R | mAP@.5 | mAP@.5:.95 | loc. mean / p95 / max (mm) | "
        "rz mean / max (°) | not found | train (s) | infer (ms) |",
        "|---|---|---|---:|---:|---:|---:|---|---|---:|---:|---:|",
    ]
    for r in result["rows"]:
        loc = r.get("localisation")
        pos = rz = found = "—"
        if loc and loc["mean_mm"] is not None:
            pos = f"{loc['mean_mm']:.2f} / {loc['p95_mm']:.2f} / {loc['max_mm']:.2f}"
            rz = f"{loc['mean_deg']:.2f} / {loc['max_deg']:.2f}"
        if loc:
            found = f"{loc['not_found']} of {loc['boards']}"
        lines.append(
            f"| {r['view']} | {r['training']} | {r['dataset'] or 'rendered'} | "
            f"{r['precision']:.3f} | {r['recall']:.3f} | "
            f"{r['mAP50']:.3f} | {r['mAP50_95']:.3f} | {pos} | {rz} | {found} | "
            f"{r['train_s']:.0f} | {r['inference_ms']:.1f} |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", choices=list(map(str, TaskKind)), default="peg")
    ap.add_argument("--budget", choices=list(BUDGETS), default="full")
    ap.add_argument("--small", action="store_true", help="the few-minute budget (--budget small)")
    ap.add_argument(
        "--sizes",
        default=None,
        metavar="MxN,…",
        help="the budget's task datasets replaced, e.g. 10x20 (placements × offsets)",
    )
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=N",
        type=_budget_item,
        help="one of the budget's counts replaced, e.g. fine_epochs=90, synthetic=1000 "
        f"(any of {', '.join(COUNTS)}); repeatable",
    )
    ap.add_argument("--home", type=Path, default=None, help="workspace (default: a temp dir)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument(
        "--labels",
        choices=LABELS,
        default=LABELS[0],
        help="auto-labels from the calibration self-calibrated on the pre-trained "
        "detectors' boxes (default), or from the 8 clicks' fit alone; or the "
        "simulator's true boxes, the ceiling of any labelling",
    )
    ap.add_argument("--out", type=Path, default=Path("bench/results/detectors.json"))
    args = ap.parse_args()
    budget_name = "small" if args.small else args.budget
    budget = BUDGETS[budget_name]
    if args.sizes:
        budget = budget | {"sizes": [tuple(map(int, s.split("x"))) for s in args.sizes.split(",")]}
    budget = budget | dict(args.set)
    with tempfile.TemporaryDirectory() as tmp:
        result = run(
            args.home or Path(tmp), TaskKind(args.task), budget, args.threads, args.out, args.labels
        )
    result |= {"budget_name": budget_name, "threads": args.threads}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(table(result))
    for name, d in result["datasets"].items():
        floors = {"8 clicks": d["calibration_floor"]}
        if "std" in d.get("self_calibration", {}):
            floors["self-calibrated"] = d["self_calibration"]["calibration_floor"]
        if "refined" in d:
            floors["refined"] = d["refined"]["calibration_floor"]
        for which, f in floors.items():
            mm = f"{f['mean_mm']:.2f} / {f['max_mm']:.2f}"
            deg = f"{f['mean_deg']:.2f} / {f['max_deg']:.2f}"
            print(
                f"{name}, {which}: eq. 3-4 from the true pixels (the calibration alone): "
                f"{mm} mm, {deg}°"
            )


if __name__ == "__main__":
    main()
