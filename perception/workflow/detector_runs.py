"""The detector steps on a workspace, as the CLI and the benches run them: pre-train on a
rendered set, train (fine-tune, or from scratch) on a task's auto-labelled dataset, evaluate.

Workspace layout: ``HOME/datasets/NAME`` (datasets, the rendered pre-training sets among them,
named ``synthetic-…``), ``HOME/models/NAME`` (detector runs, ``perception.detector.train``).
The global detector looks at the part of the eye-to-hand image where the board can lie
(``perception.localisation.global_crop``): from the camera model for a rendered set, from the
calibration's ``cTr`` for a task's dataset, which has no camera model when it is real.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from perception.calibration.calibration_file import CALIBRATION, Calibration
from perception.dataset.directory import MANIFEST, Dataset
from perception.detector.data import read_coco
from perception.detector.model import Detector
from perception.detector.network import DetectorConfig
from perception.detector.train import TrainConfig, train_detector
from perception.errors import DetectorError
from perception.labelling.export import DETECTORS
from perception.localisation import camera_to_pixel, global_crop
from perception.workflow.detector_metrics import coco_metrics, localisation_errors
from perception.workflow.pretraining_set import SyntheticConfig, render_synthetic
from workcell.scene import EYE_TO_HAND


def synthetic_name(cfg: SyntheticConfig) -> str:
    return f"synthetic-{cfg.samples}x{cfg.boards}-seed{cfg.seed}"


def model_path(home: Path, model: str | Path) -> Path:
    """A model given as a path, or as a name under ``HOME/models``."""
    p = Path(model)
    return p if p.exists() else Path(home) / "models" / str(model)


def task_detector(home: Path, view: str, task: str) -> Path | None:
    """The newest finished ``view`` detector under ``HOME/models`` fine-tuned on a dataset of
    ``task`` (its ``run.json`` names the dataset, the dataset's manifest the task); None if
    there is none. Runs and manifests that cannot be read are passed over."""
    found = []
    for run in Path(home, "models").glob("*/run.json"):
        model = run.parent / "model.pt"
        try:
            record = json.loads(run.read_text())
            dataset = record["data"]["dataset"]
            same = record["detector"]["view"] == view
            manifest = json.loads(Path(home, "datasets", dataset, MANIFEST).read_text())
            same = same and manifest["task"] == task
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if same and model.is_file():
            found.append((model.stat().st_mtime, run.parent))
    return max(found)[1] if found else None


def _crop(
    view: str, dataset: Dataset, s_uncon, cal: Calibration | None
) -> tuple[int, int, int, int]:
    camera, _ = DETECTORS[view]
    w, h = dataset.image_sizes[camera]
    if view != "global":
        return (0, 0, w, h)
    if cal is not None:
        return global_crop(cal.eye_to_hand.cTr, (w, h), s_uncon)
    truth = dataset.samples[0].true(EYE_TO_HAND)
    top = truth.points["board_origin"][2]
    return global_crop(camera_to_pixel(truth.camera, top), (w, h), s_uncon)


def ensure_synthetic(home: Path, cfg: SyntheticConfig, s_uncon, bottlenecks, progress=None):
    """The rendered pre-training set of ``cfg``, rendered now unless it exists (a set killed
    while rendering has no manifest and is rendered again)."""
    root = Path(home) / "datasets" / synthetic_name(cfg)
    if not (root / MANIFEST).exists():
        return render_synthetic(root, cfg, s_uncon, bottlenecks, progress)
    dataset = Dataset.load(root)
    if dataset.collection.get("config") != json.loads(json.dumps(cfg.to_json())):
        raise DetectorError(f"{root}: rendered with another configuration; remove it first")
    return dataset


def coco_path(dataset: Dataset, view: str, split: str) -> Path:
    """The COCO json of a split of a dataset's export for one detector view."""
    return dataset.root / "export" / view / "coco" / f"{split}.json"


def _digest(dataset: Dataset, view: str, split: str) -> str:
    """SHA-256 of a split's COCO json: a run on relabelled data is another run, and a run
    directory that holds one on the old labels refuses it (``--fresh`` replaces it)."""
    return hashlib.sha256(coco_path(dataset, view, split).read_bytes()).hexdigest()


def _items(dataset: Dataset, view: str, cfg: DetectorConfig, split: str):
    return read_coco(coco_path(dataset, view, split), dataset.root, cfg.classes)


def pretrain(
    home: Path,
    view: str,
    synthetic: SyntheticConfig,
    train: TrainConfig,
    s_uncon,
    bottlenecks,
    name: str | None = None,
    width: int = 16,
    fresh: bool = False,
    progress: Callable[[dict], None] | None = None,
    render_progress: Callable[[int, int], None] | None = None,
) -> dict:
    """Render (or reuse) the pre-training set and train ``HOME/models/NAME`` on it;
    ``render_progress(done, total)`` follows the rendering, ``progress(row)`` the epochs."""
    dataset = ensure_synthetic(home, synthetic, s_uncon, bottlenecks, render_progress)
    cfg = DetectorConfig.for_view(view, _crop(view, dataset, s_uncon, None), width)
    out = Path(home) / "models" / (name or f"pretrained-{view}")
    data = {"dataset": dataset.root.name, "split": "train", "synthetic": synthetic.to_json()}
    items = _items(dataset, view, cfg, "train")
    return train_detector(out, cfg, train, items, data, None, fresh, progress)


def train_on_dataset(
    home: Path,
    dataset_name: str,
    view: str,
    train: TrainConfig,
    s_uncon,
    init: str | Path | None = None,
    name: str | None = None,
    width: int = 16,
    fresh: bool = False,
    progress: Callable[[dict], None] | None = None,
    augment_to: int | None = None,
) -> dict:
    """Fine-tune the detector at ``init`` (or train from scratch) on the auto-labelled
    training split of ``HOME/datasets/NAME``; with ``augment_to``, each epoch draws that many
    images, the split's images repeated, each draw augmented afresh (Table II's "10 augmented
    to 300")."""
    dataset = Dataset.load(Path(home) / "datasets" / dataset_name)
    cal = Calibration.load(dataset.root / CALIBRATION)
    init_path = model_path(home, init) if init else None
    if init_path is not None:
        width = Detector.load(init_path).cfg.width
    cfg = DetectorConfig.for_view(view, _crop(view, dataset, s_uncon, cal), width)
    default = f"{dataset_name}-{view}" + ("" if init else "-scratch")
    out = Path(home) / "models" / (name or default)
    items = _items(dataset, view, cfg, "train")
    data: dict[str, Any] = {
        "dataset": dataset_name,
        "split": "train",
        "labels": _digest(dataset, view, "train"),
    }
    if augment_to:
        if augment_to < len(items):
            raise DetectorError(f"augment_to {augment_to} < the {len(items)} training images")
        items = (items * math.ceil(augment_to / len(items)))[:augment_to]
        data["augmented_to"] = augment_to
    return train_detector(out, cfg, train, items, data, init_path, fresh, progress)


def evaluate_on_dataset(
    home: Path, dataset_name: str, model: str | Path, split: str = "val", calibration=None
) -> dict:
    """Table II's figures of a detector on a split of a dataset's export; for the global
    detector on a simulated dataset also the localisation error (the joint fit, and the
    paper's eq. 3–4 as ``localisation_eq34``), with the dataset's calibration or
    ``calibration`` (a ``calibration.json`` of the cell)."""
    detector = Detector.load(model_path(home, model))
    view = detector.cfg.view
    dataset = Dataset.load(Path(home) / "datasets" / dataset_name)
    figures = coco_metrics(detector, coco_path(dataset, view, split), dataset.root)
    detections = figures.pop("detections", {})
    cal_file = Path(calibration) if calibration else dataset.root / CALIBRATION
    if view == "global" and dataset.has_truth and cal_file.exists():
        cal = Calibration.load(cal_file).eye_to_hand
        for key, fit in (("localisation", "joint"), ("localisation_eq34", "eq34")):
            figures[key] = localisation_errors(detections, detector.cfg.classes, cal, dataset, fit)
    return {"model": str(model_path(home, model)), "view": view, "split": split} | figures
