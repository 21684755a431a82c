"""A person's review of the auto-labels (``labels/review.json``, schema ``cm4rasse.review/1``).

After calibration every image is labelled from the fit (``perception.labelling.autolabel``); where
an auto-label is wrong — the board slipped while it was placed, so the commanded placement is not
where it lies, or a distractor hides a feature — a person rejects the image (it is left out of
the export) or corrects its label (its boxes then come from the corrected label). A corrected
label has the manual label format (``perception.dataset.label_set``); it does not enter the
calibration, whose inputs it contradicts. Example::

    {"schema": "cm4rasse.review/1",
     "rejected": ["eye_in_hand/000007.png"],
     "corrected": {"eye_to_hand/000004.png": {"camera": "eye_to_hand", "size": [640, 480],
                   "points": {"board_origin": {"uv": [300, 140]}, "feature_1": {"uv": [250, 150]},
                              "feature_2": {"occluded": true}}}}}
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from perception.calibration.calibration_file import Calibration
from perception.dataset.directory import Dataset
from perception.dataset.label_set import SCHEMA as LABELS_SCHEMA
from perception.dataset.label_set import EyeToHandLabel, ImageLabel, LabelSet
from perception.errors import DatasetError, LabelError
from perception.json_files import expect_object, read_json, write_json_atomic
from perception.labelling.autolabel import Box, Footprints, clip_box, global_boxes

SCHEMA = "cm4rasse.review/1"
REVIEW = "labels/review.json"


@dataclass(frozen=True)
class Review:
    """Rejected image ids, and corrected labels by image id."""

    rejected: frozenset[str] = frozenset()
    corrected: dict[str, ImageLabel] = field(default_factory=dict)

    def to_json(self) -> dict:
        images = LabelSet("human", self.corrected).to_json()["images"]
        return {"schema": SCHEMA, "rejected": sorted(self.rejected), "corrected": images}

    def save(self, path: Path) -> None:
        write_json_atomic(path, self.to_json())

    @staticmethod
    def load(path: Path) -> Review:
        """The review at ``path``; an empty one when there is no file yet."""
        if not Path(path).exists():
            return Review()
        d = expect_object(read_json(path, LabelError, "review file"), "top level", LabelError)
        if d.get("schema") != SCHEMA:
            raise LabelError(f"{path}: schema must be '{SCHEMA}', got {d.get('schema')!r}")
        rejected = d.get("rejected")
        if not isinstance(rejected, list) or not all(isinstance(i, str) for i in rejected):
            raise LabelError(f"{path}: rejected must be a list of image ids")
        labels = {"schema": LABELS_SCHEMA, "annotator": "human", "images": d.get("corrected")}
        corrected = LabelSet.from_json(labels, f"{path} corrected").images
        return Review(frozenset(rejected), corrected)


def _corrected_boxes(
    cal: Calibration, sample, label: ImageLabel, footprints: Footprints
) -> list[Box]:
    """Boxes of a corrected label: global boxes centred on its points, sized as auto-labels
    are; the attention box as drawn."""
    if isinstance(label, EyeToHandLabel):
        return global_boxes(cal, sample.placement, footprints, label.size, label.points)
    box = None if label.roi is None else clip_box(0, np.asarray(label.roi), label.size)
    return [box] if box else []


def apply_review(
    boxes: dict[str, dict[str, list[Box]]],
    dataset: Dataset,
    cal: Calibration,
    review: Review,
    footprints: Footprints | None = None,
) -> dict[str, dict[str, list[Box]]]:
    """The auto-labels ``boxes`` (``autolabel``'s shape) with rejected images left out and
    corrected ones relabelled."""
    index = {image_id: (camera, s) for camera, image_id, s in dataset.images()}
    unknown = sorted((review.rejected | set(review.corrected)) - set(index))
    if unknown:
        raise DatasetError(
            f"{dataset.root / REVIEW} names images not in the dataset: {unknown[:3]}"
        )
    out = {camera: dict(by_image) for camera, by_image in boxes.items()}
    for image_id, label in review.corrected.items():
        camera, sample = index[image_id]
        out[camera][image_id] = _corrected_boxes(cal, sample, label, footprints or Footprints.of())
    for image_id in review.rejected:
        out[index[image_id][0]].pop(image_id, None)
    return out
