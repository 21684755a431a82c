"""The files behind the labelling page, in a dataset directory (``HOME/datasets/NAME``):

- ``labels/manual.json``: the manual labels (``perception.dataset.label_set``), one per finished
image   (a person's change makes the file's annotator ``human``, even of a simulated file);
- ``labels/draft.json``: images a person has begun but not finished (some of the named points
  placed), as ``{"images": {id: label}}`` with the points placed so far, so that a closed tab
  or a restarted server loses nothing; an image is in one file or the other;
- ``labels/review.json``: rejected and corrected auto-labels (``perception.labelling.review``).

Every change is checked by perception's parsers before it is written (atomically, under the
dataset's lock, which calibration holds too); one that does not pass raises
:class:`LabelError` and leaves the files as they were. A dataset, and the folder its labels
are written to, must lie inside the workspace once links are resolved, as its images must.
"""

from __future__ import annotations

import threading
from pathlib import Path

from perception.calibration.calibration_file import (
    CALIBRATION,
    Calibration,
    calibration_std,
    choose_images,
)
from perception.dataset.directory import MANIFEST, MANUAL_LABELS, Dataset
from perception.dataset.label_set import POINTS, SCHEMA, ImageLabel, LabelSet
from perception.errors import LabelError
from perception.json_files import expect_object, read_json, write_json_atomic
from perception.labelling.autolabel import ATTENTION_CLASSES, GLOBAL_CLASSES, autolabel
from perception.labelling.review import REVIEW, Review, apply_review
from workcell.scene import EYE_IN_HAND, EYE_TO_HAND

DRAFTS = "labels/draft.json"
_locks: dict[Path, threading.Lock] = {}
_locks_lock = threading.Lock()


class NoSuchDataset(LookupError):
    pass


class NoSuchImage(LookupError):
    pass


def _inside(home: Path, path: Path) -> bool:
    return path.resolve().is_relative_to(Path(home).resolve())


def open_dataset(home: Path, name: str) -> Dataset:
    """``HOME/datasets/NAME`` (``name`` is checked by the API to be a plain name); a link to a
    folder outside the workspace is none of its datasets."""
    root = Path(home) / "datasets" / name
    if not (root / MANIFEST).is_file():
        raise NoSuchDataset(f"no dataset {name!r} in the workspace")
    if not _inside(home, root):
        raise NoSuchDataset(f"dataset {name!r} lies outside the workspace (a link)")
    return Dataset.load(root)


def check_writable(home: Path, dataset: Dataset) -> None:
    """Refuse a dataset whose labels folder leads out of the workspace (a link)."""
    if not _inside(home, dataset.root / "labels"):
        raise NoSuchDataset(f"the labels of {dataset.root.name!r} lie outside the workspace")


def lock_of(dataset: Dataset) -> threading.Lock:
    """The lock that every write to the dataset's labels, and its calibration, hold."""
    with _locks_lock:
        return _locks.setdefault(dataset.root.resolve(), threading.Lock())


def camera_of(dataset: Dataset, image_id: str) -> str:
    for camera, i, _ in dataset.images():
        if i == image_id:
            return camera
    raise NoSuchImage(f"no image {image_id!r} in dataset {dataset.root.name!r}")


def image_file(home: Path, dataset: Dataset, image_id: str) -> Path:
    """The file of one of the dataset's images; it must lie inside the workspace."""
    camera_of(dataset, image_id)
    path = dataset.path(image_id).resolve()
    if not path.is_relative_to(Path(home).resolve()) or not path.is_file():
        raise NoSuchImage(f"image {image_id!r} is not a file inside the workspace")
    return path


def to_label(dataset: Dataset, k: int) -> list[dict]:
    """The images the calibration asks a person for (farthest-point choice), eye-to-hand
    first: ``{"id", "camera", "size"}`` each."""
    chosen = choose_images(dataset, min(k, len(dataset.samples)))
    return [
        {"id": i, "camera": camera, "size": dataset.image_sizes[camera]}
        for camera in (EYE_TO_HAND, EYE_IN_HAND)
        for i in chosen[camera]
    ]


# ---------------------------------------------------------------------- manual labels
def _manual(dataset: Dataset) -> LabelSet:
    path = dataset.root / MANUAL_LABELS
    return LabelSet.load(path) if path.exists() else LabelSet("human", {})


def _drafts(dataset: Dataset) -> dict[str, dict]:
    path = dataset.root / DRAFTS
    if not path.exists():
        return {}
    d = expect_object(read_json(path, LabelError, "draft file"), str(path), LabelError)
    return expect_object(d.get("images"), f"{path}: images", LabelError)


def read_labels(dataset: Dataset) -> dict:
    """Finished labels (label-file JSON by image id), unfinished ones, and who made them."""
    manual = _manual(dataset)
    images = manual.to_json()["images"]
    drafts = {i: d for i, d in _drafts(dataset).items() if i not in images}
    return {"annotator": manual.annotator, "images": images, "drafts": drafts}


def _parse(image_id: str, label: dict) -> ImageLabel:
    labels = {"schema": SCHEMA, "annotator": "human", "images": {image_id: label}}
    return LabelSet.from_json(labels, "label").images[image_id]


def _label(dataset: Dataset, image_id: str, marks: dict) -> tuple[dict, bool]:
    """The label-file JSON of what was marked on an image, and whether it is finished: every
    named point placed or occluded (an unfinished one is checked with its missing points as
    if occluded); an ROI is finished once drawn or occluded."""
    camera = camera_of(dataset, image_id)
    key = "roi" if camera == EYE_IN_HAND else "points"
    if set(marks) != {key}:
        raise LabelError(f"an {camera} image is labelled with {key!r} alone")
    label = {"camera": camera, "size": list(dataset.image_sizes[camera]), **marks}
    missing = {n: {"occluded": True} for n in POINTS if n not in marks.get("points", POINTS)}
    _parse(image_id, label | ({"points": marks["points"] | missing} if missing else {}))
    return label, not missing


def save_marks(dataset: Dataset, image_id: str, marks: dict) -> bool:
    """Store what a person marked on one image; True when the image is finished."""
    label, finished = _label(dataset, image_id, marks)
    with lock_of(dataset):
        manual, drafts = _manual(dataset), _drafts(dataset)
        images = {i: v for i, v in manual.images.items() if i != image_id}
        drafts.pop(image_id, None)
        if finished:
            images[image_id] = _parse(image_id, label)
        else:
            drafts[image_id] = label
        _write(dataset, LabelSet("human", images), drafts)
    return finished


def delete_marks(dataset: Dataset, image_id: str) -> None:
    camera_of(dataset, image_id)
    with lock_of(dataset):
        manual, drafts = _manual(dataset), _drafts(dataset)
        drafts.pop(image_id, None)
        images = {i: v for i, v in manual.images.items() if i != image_id}
        _write(dataset, LabelSet(manual.annotator if images else "human", images), drafts)


def _write(dataset: Dataset, manual: LabelSet, drafts: dict) -> None:
    """Finished labels first: a crash in between leaves an image in both, and finished wins."""
    manual.save(dataset.root / MANUAL_LABELS)
    write_json_atomic(dataset.root / DRAFTS, {"images": drafts})


# ---------------------------------------------------------------------- review
def review_of(dataset: Dataset) -> Review:
    return Review.load(dataset.root / REVIEW)


def set_rejected(dataset: Dataset, image_id: str, rejected: bool) -> None:
    camera_of(dataset, image_id)
    with lock_of(dataset):
        review = review_of(dataset)
        ids = review.rejected | {image_id} if rejected else review.rejected - {image_id}
        Review(ids, review.corrected).save(dataset.root / REVIEW)


def save_correction(dataset: Dataset, image_id: str, marks: dict | None) -> None:
    """Correct an image's auto-label with a finished label, or (None) drop the correction."""
    corrected = None
    if marks is not None:
        label, finished = _label(dataset, image_id, marks)
        if not finished:
            raise LabelError("a corrected label marks every named point (placed or occluded)")
        corrected = _parse(image_id, label)
    with lock_of(dataset):
        review = review_of(dataset)
        by_image = {i: v for i, v in review.corrected.items() if i != image_id}
        by_image |= {image_id: corrected} if corrected else {}
        Review(review.rejected, by_image).save(dataset.root / REVIEW)


def auto_labels(dataset: Dataset) -> dict:
    """Every image's boxes from the calibration (corrected ones from their label), with its
    review state: ``{"classes", "images": [{"id", "camera", "size", "boxes", "rejected",
    "corrected"}]}``; a box is ``[class, u0, v0, u1, v1]``."""
    cal = Calibration.load(dataset.root / CALIBRATION)
    review = review_of(dataset)
    corrected = LabelSet("human", review.corrected).to_json()["images"]
    boxes = apply_review(autolabel(dataset, cal), dataset, cal, Review(corrected=review.corrected))
    images = [
        {
            "id": image_id,
            "camera": camera,
            "size": dataset.image_sizes[camera],
            "boxes": [[b.cls, b.u0, b.v0, b.u1, b.v1] for b in boxes[camera][image_id]],
            "rejected": image_id in review.rejected,
            "corrected": corrected.get(image_id),
        }
        for camera, image_id, _ in dataset.images()
    ]
    classes = {EYE_TO_HAND: list(GLOBAL_CLASSES), EYE_IN_HAND: list(ATTENTION_CLASSES)}
    return {"classes": classes, "images": images}


def calibration_figures(dataset: Dataset) -> dict:
    """The saved calibration's Table I STDs, on the labels it was fitted on (as ``calibrate``
    reported them), without fitting again."""
    cal = Calibration.load(dataset.root / CALIBRATION)
    manual = _manual(dataset)
    fitted = {i for ids in cal.labelled.values() for i in ids}
    labels = LabelSet(manual.annotator, {i: v for i, v in manual.images.items() if i in fitted})
    std = calibration_std(cal, dataset, labels)
    return {"written": str(dataset.root / CALIBRATION), "annotator": labels.annotator, "std": std}


def summary(dataset: Dataset) -> dict:
    """One dataset for the list: task, size, how far labelling and calibration got."""
    labels = read_labels(dataset)
    return {
        "name": dataset.root.name,
        "task": dataset.task,
        "samples": len(dataset.samples),
        "image_sizes": dataset.image_sizes,
        "labelled": len(labels["images"]),
        "annotator": labels["annotator"] if labels["images"] else None,
        "calibrated": (dataset.root / CALIBRATION).exists(),
        "rejected": len(review_of(dataset).rejected),
    }
