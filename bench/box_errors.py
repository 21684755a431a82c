"""Where a detector's boxes go wrong, class by class: IoU, centre and size errors against the
labels of a dataset split.

mAP@.5:.95 (Table II) says how many boxes clear IoU 0.5 … 0.95, not why the others miss. For
each labelled box this takes the detector's best detection of the same class (confidence ≥
the cell's ``MIN_SCORE``, as localisation does) and reports per class: the IoU (mean, and the
share of boxes at or above 0.5, 0.75, 0.85 and 0.95), the centre error (px) and the width and
height errors (px, signed mean and mean magnitude), and the boxes' size. Run on a model's own
training split it measures the fit; on the test split, the generalisation.

    python bench/box_errors.py --home H --model task-10x20-global --dataset test-20 [--split val]
                               [--json OUT]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from perception.dataset.directory import Dataset
from perception.detector.data import load_image, read_coco
from perception.detector.model import Detector
from perception.errors import DatasetError, DetectorError
from perception.localisation import MIN_SCORE
from perception.workflow.detector_metrics import box_error, summarise_box_errors
from perception.workflow.detector_runs import coco_path, model_path


def measure(detector: Detector, dataset: Dataset, split: str) -> dict[str, dict]:
    """Class name → its figures, over every labelled box of a split of ``dataset``."""
    classes = detector.cfg.classes
    errors: dict[str, list[dict]] = {c: [] for c in classes}
    sizes: dict[str, list[float]] = {c: [] for c in classes}
    coco = coco_path(dataset, detector.cfg.view, split)
    for item in read_coco(coco, dataset.root, classes):
        best = detector.best_per_class(load_image(item.path), MIN_SCORE)
        for box, k in zip(item.boxes, item.classes, strict=True):
            d = best.get(classes[k])
            errors[classes[k]].append(box_error(box, None if d is None else np.array(d.box)))
            sizes[classes[k]].append(float(max(box[2:] - box[:2])))
    return {c: summarise_box_errors(errors[c], sizes[c]) for c in classes if errors[c]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--home", type=Path, required=True)
    ap.add_argument("--model", required=True, help="name under HOME/models, or a path")
    ap.add_argument("--dataset", required=True, help="name under HOME/datasets")
    ap.add_argument("--split", choices=("train", "val"), default="val")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    torch.set_num_threads(1)
    try:
        detector = Detector.load(model_path(args.home, args.model))
        dataset = Dataset.load(args.home / "datasets" / args.dataset)
        figures = measure(detector, dataset, args.split)
    except (DetectorError, DatasetError) as e:
        raise SystemExit(f"box_errors: {e}") from None
    for name, f in figures.items():
        print(f"{name:12s} " + " ".join(f"{k} {v:.3g}" for k, v in f.items()))
    if args.json:
        record = {
            "home": str(args.home),
            "model": str(args.model),
            "dataset": args.dataset,
            "split": args.split,
        }
        args.json.write_text(json.dumps(record | {"classes": figures}, indent=1) + "\n")


if __name__ == "__main__":
    main()
