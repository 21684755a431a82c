"""Export of auto-labelled datasets in YOLO txt and COCO json, with a seeded validation split.

Layout under ``DATASET/export/``, one folder per detector (``global``: eye-to-hand, classes
board, feature_1, feature_2; ``attention``: eye-in-hand, class roi)::

    global/yolo/data.yaml                 path, train, val, names
    global/yolo/images/{train,val}/ID.png hard links to the dataset's images (copies if needed)
    global/yolo/labels/{train,val}/ID.txt "class cx cy w h" per box, normalised to [0, 1]
    global/coco/{train,val}.json          COCO detection json; file_name relative to DATASET

The split is by placement: all images of one board placement fall on the same side, so no
validation image has a near-twin in training. ``val_fraction`` of the placements (at least one
when there are two or more) go to validation, drawn with ``seed``. An image missing from the
boxes (rejected in review, ``perception.labelling.review``) is left out; an empty list is a
background.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np

from perception.dataset.directory import Dataset
from perception.json_files import write_json_atomic
from perception.labelling.autolabel import ATTENTION_CLASSES, GLOBAL_CLASSES, Box
from workcell.errors import ConfigError
from workcell.scene import EYE_IN_HAND, EYE_TO_HAND

DETECTORS = {"global": (EYE_TO_HAND, GLOBAL_CLASSES), "attention": (EYE_IN_HAND, ATTENTION_CLASSES)}
SPLITS = ("train", "val")


def split_by_placement(dataset: Dataset, val_fraction: float, seed: int) -> dict[str, str]:
    """Sample id → ``train`` or ``val``."""
    if not 0.0 <= val_fraction < 1.0:
        raise ConfigError("val_fraction must be in [0, 1)")
    groups = sorted({s.placement for s in dataset.samples})
    n_val = round(val_fraction * len(groups))
    if val_fraction > 0 and len(groups) >= 2:
        n_val = max(1, n_val)
    order = np.random.default_rng(seed).permutation(len(groups))
    val = {groups[i] for i in order[:n_val]}
    return {s.id: "val" if s.placement in val else "train" for s in dataset.samples}


def _link(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.unlink(missing_ok=True)
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def _yolo_lines(boxes: list[Box], size: tuple[int, int]) -> str:
    w, h = size
    return "".join(
        f"{b.cls} {(b.u0 + b.u1) / 2 / w:.6f} {(b.v0 + b.v1) / 2 / h:.6f} "
        f"{(b.u1 - b.u0) / w:.6f} {(b.v1 - b.v0) / h:.6f}\n"
        for b in boxes
    )


def _exported(dataset: Dataset, camera: str, boxes: dict[str, list[Box]]):
    """The samples whose image of ``camera`` has labels (a rejected image has none)."""
    return (s for s in dataset.samples if s.images[camera] in boxes)


def export_yolo(out: Path, dataset: Dataset, camera: str, classes, boxes, split) -> None:
    """YOLO txt labels and images (see the module docstring)."""
    size = dataset.image_sizes[camera]
    for s in _exported(dataset, camera, boxes):
        image_id, part = s.images[camera], split[s.id]
        name = Path(image_id).name
        _link(dataset.path(image_id), out / "images" / part / name)
        label = (out / "labels" / part / name).with_suffix(".txt")
        label.parent.mkdir(parents=True, exist_ok=True)
        label.write_text(_yolo_lines(boxes[image_id], size))
    names = "".join(f"  {i}: {n}\n" for i, n in enumerate(classes))
    yaml = f"path: {out.resolve()}\ntrain: images/train\nval: images/val\nnames:\n{names}"
    (out / "data.yaml").write_text(yaml)


def export_coco(out: Path, dataset: Dataset, camera: str, classes, boxes, split) -> None:
    """One COCO detection json per split; category ids are the class index + 1."""
    w, h = dataset.image_sizes[camera]
    categories = [{"id": i + 1, "name": n, "supercategory": camera} for i, n in enumerate(classes)]
    for part in SPLITS:
        images, annotations = [], []
        for s in (s for s in _exported(dataset, camera, boxes) if split[s.id] == part):
            image_id = len(images) + 1
            images.append({"id": image_id, "file_name": s.images[camera], "width": w, "height": h})
            for b in boxes[s.images[camera]]:
                x, y, bw, bh = b.xywh
                annotations.append(
                    {
                        "id": len(annotations) + 1,
                        "image_id": image_id,
                        "category_id": b.cls + 1,
                        "bbox": [x, y, bw, bh],
                        "area": bw * bh,
                        "iscrowd": 0,
                    }
                )
        doc = {"images": images, "annotations": annotations, "categories": categories}
        write_json_atomic(out / f"{part}.json", doc)


def export_all(
    dataset: Dataset, boxes: dict[str, dict[str, list[Box]]], val_fraction: float, seed: int
) -> dict[str, int]:
    """Both detectors' datasets in both formats; returns the count of images per split."""
    split = split_by_placement(dataset, val_fraction, seed)
    for detector, (camera, classes) in DETECTORS.items():
        out = dataset.root / "export" / detector
        shutil.rmtree(out, ignore_errors=True)
        export_yolo(out / "yolo", dataset, camera, classes, boxes[camera], split)
        export_coco(out / "coco", dataset, camera, classes, boxes[camera], split)
    return {part: sum(v == part for v in split.values()) for part in SPLITS}
