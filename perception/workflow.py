"""The labelling, calibration and auto-labelling steps on a dataset directory, as the CLI and
the dashboard run them. Each reads its inputs from the directory, refuses clearly when they
are missing or malformed, writes its output atomically, and returns its figures."""

from __future__ import annotations

from pathlib import Path

from perception.annotator import SimulatedAnnotator
from perception.autolabel import autolabel
from perception.calibrate import CALIBRATION, Calibration, calibrate, calibration_std, choose_images
from perception.dataset import MANUAL_LABELS, Dataset
from perception.export import export_all
from perception.labels import LabelSet
from perception.review import REVIEW, Review, apply_review


def label_simulated(root: Path, k: int, sigma_px: float = 2.0, seed: int = 0) -> dict:
    """The simulated annotator labels the k + k images a person would be asked for."""
    dataset = Dataset.load(root)
    chosen = choose_images(dataset, k)
    ids = [i for camera_ids in chosen.values() for i in camera_ids]
    labels = SimulatedAnnotator(sigma_px, seed).label(dataset, ids)
    labels.save(dataset.root / MANUAL_LABELS)
    return {"written": str(dataset.root / MANUAL_LABELS), "images": chosen}


def calibrate_dataset(root: Path) -> dict:
    """Fit eq. 10–12 from ``labels/manual.json``; write ``calibration.json``; Table I's STDs."""
    dataset = Dataset.load(root)
    labels = LabelSet.load(dataset.root / MANUAL_LABELS)
    cal = calibrate(dataset, labels)
    cal.save(dataset.root / CALIBRATION)
    std = calibration_std(cal, dataset, labels)
    return {"written": str(dataset.root / CALIBRATION), "annotator": labels.annotator, "std": std}


def autolabel_dataset(root: Path, val_fraction: float = 0.2, seed: int = 0) -> dict:
    """Label every image from ``calibration.json``, apply the review (``labels/review.json``:
    rejected images left out, corrected ones relabelled) and export YOLO and COCO datasets."""
    dataset = Dataset.load(root)
    cal = Calibration.load(dataset.root / CALIBRATION)
    review = Review.load(dataset.root / REVIEW)
    boxes = apply_review(autolabel(dataset, cal), dataset, cal, review)
    counts = export_all(dataset, boxes, val_fraction, seed)
    reviewed = {"rejected": len(review.rejected), "corrected": len(review.corrected)}
    return {"written": str(dataset.root / "export"), "images": counts, "review": reviewed}
