"""Calibrating a dataset: which images to ask a person for, the fit of eq. 10–12 from their
labels, its standard deviation (Table I), and the calibration file (``cm4rasse.calibration/1``,
``HOME/datasets/NAME/calibration.json``). The maths is in ``perception.calibration.fits``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar, cast

import numpy as np

from perception.calibration.fits import (
    AffineMap,
    EyeToHandCalibration,
    farthest_point_order,
    fit_eye_in_hand,
    fit_eye_to_hand,
    rms,
)
from perception.dataset.directory import Dataset, Sample
from perception.dataset.label_set import POINTS, UV, EyeInHandLabel, EyeToHandLabel, LabelSet
from perception.errors import CalibrationError, DatasetError
from perception.json_files import read_json, write_json_atomic
from workcell.scene import EYE_IN_HAND, EYE_TO_HAND

SCHEMA = "cm4rasse.calibration/1"
CALIBRATION = "calibration.json"


def choose_images(dataset: Dataset, k: int) -> dict[str, list[str]]:
    """The k eye-to-hand images spread over the placements and the k eye-in-hand images spread
    over the offsets that a person should label (farthest-point order)."""
    s = dataset.samples
    eth = farthest_point_order(np.array([x.placement for x in s]), k)
    eih = farthest_point_order(np.array([x.offset for x in s]), k)
    return {
        EYE_TO_HAND: [s[i].images[EYE_TO_HAND] for i in eth],
        EYE_IN_HAND: [s[i].images[EYE_IN_HAND] for i in eih],
    }


@dataclass(frozen=True)
class Calibration:
    """The hand-eye-task calibration of one dataset, and the images it was fitted on."""

    eye_to_hand: EyeToHandCalibration
    J: AffineMap  # eq. 12
    labelled: dict[str, list[str]]
    #: After a refit on a detector's boxes
    #: (``perception.workflow.labelling_steps.refine_calibration``): the
    #: detectors, how many images they were run on, how many points were rejected, how each
    #: refit agreed with the clicks, where each map comes from (``maps``) and the earlier
    #: record (``previous``).
    refined_with: dict[str, Any] | None = None

    def to_json(self) -> dict[str, Any]:
        e = self.eye_to_hand
        return {
            "schema": SCHEMA,
            "cTr": e.cTr.matrix.tolist(),
            "rTc": e.rTc.matrix.tolist(),
            "features": {n: f.matrix.tolist() for n, f in e.features.items()},
            "baseline": e.baseline,
            "J": self.J.matrix.tolist(),
            "labelled": self.labelled,
            "refined_with": self.refined_with,
        }

    def save(self, path: Path) -> None:
        write_json_atomic(path, self.to_json())

    @staticmethod
    def load(path: Path) -> Calibration:
        d = read_json(path, CalibrationError, "calibration (run cm4rasse dataset calibrate first)")
        if not isinstance(d, dict):
            raise CalibrationError(f"{path}: schema must be '{SCHEMA}'")
        doc = cast(dict[str, Any], d)  # a JSON object: its values are whatever JSON holds
        if doc.get("schema") != SCHEMA:
            raise CalibrationError(f"{path}: schema must be '{SCHEMA}'")
        try:
            e = EyeToHandCalibration(
                AffineMap(doc["cTr"]),
                AffineMap(doc["rTc"]),
                {n: AffineMap(m) for n, m in doc["features"].items()},
                float(doc["baseline"]),
            )
            return Calibration(e, AffineMap(doc["J"]), doc["labelled"], doc.get("refined_with"))
        except (KeyError, TypeError, ValueError) as err:
            raise CalibrationError(f"{path}: malformed ({type(err).__name__}: {err})") from None


Label = TypeVar("Label", EyeToHandLabel, EyeInHandLabel)


def _labelled(
    dataset: Dataset, found: dict[str, Label], camera: str
) -> tuple[list[Sample], list[Label]]:
    """The samples of ``camera``'s labelled images and their labels (``found``), by image id."""
    by_image = dataset.samples_by_image(camera)
    ids = sorted(found)
    unknown = [i for i in ids if i not in by_image]
    if unknown:
        raise DatasetError(f"labels name images not in {dataset.root}: {', '.join(unknown[:3])}")
    return [by_image[i] for i in ids], [found[i] for i in ids]


def _nan(uv: UV | None) -> list[float]:
    return [np.nan, np.nan] if uv is None else list(uv)


def eye_to_hand_observations(
    dataset: Dataset, labels: LabelSet
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Commanded placements ``(N, 3)`` and labelled pixels per point (NaN: occluded)."""
    samples, marks = _labelled(dataset, labels.eye_to_hand(), EYE_TO_HAND)
    placements = np.array([s.placement for s in samples]).reshape(-1, 3)
    pixels = {n: np.array([_nan(m.points[n]) for m in marks]).reshape(-1, 2) for n in POINTS}
    return placements, pixels


def eye_in_hand_observations(dataset: Dataset, labels: LabelSet) -> tuple[np.ndarray, np.ndarray]:
    """Offsets ``(N, 3)`` and labelled ROI boxes ``(N, 4)`` of the images where it is in view."""
    samples, marks = _labelled(dataset, labels.eye_in_hand(), EYE_IN_HAND)
    seen = [(s, m) for s, m in zip(samples, marks, strict=True) if m.roi is not None]
    offsets = np.array([s.offset for s, _ in seen]).reshape(-1, 3)
    return offsets, np.array([m.roi for _, m in seen]).reshape(-1, 4)


def calibrate(dataset: Dataset, labels: LabelSet) -> Calibration:
    """Fit eq. 10–12 from the manual labels of ``dataset``."""
    placements, pixels = eye_to_hand_observations(dataset, labels)
    offsets, boxes = eye_in_hand_observations(dataset, labels)
    labelled = {c: sorted(labels.of_camera(c)) for c in (EYE_TO_HAND, EYE_IN_HAND)}
    return Calibration(
        fit_eye_to_hand(placements, pixels), fit_eye_in_hand(offsets, boxes), labelled
    )


# ---------------------------------------------------------------------- Table I
def _true_eye_to_hand(dataset: Dataset) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray]:
    """Placements, true pixels (NaN where hidden or outside) and true board (x, y)."""
    placements: list[tuple[float, float, float]] = []
    pixels: dict[str, list[np.ndarray | list[float]]] = {n: [] for n in POINTS}
    board: list[np.ndarray] = []
    for s in dataset.samples:
        t = s.true(EYE_TO_HAND)
        placements.append(s.placement)
        board.append(t.board[:2])
        for n, uv in t.pixels().items():
            inside = 0 <= uv[0] <= t.camera.width and 0 <= uv[1] <= t.camera.height
            pixels[n].append(uv if inside and n not in t.hidden else [np.nan, np.nan])
    return np.array(placements), {n: np.array(v) for n, v in pixels.items()}, np.array(board)


def _true_boxes(dataset: Dataset) -> tuple[np.ndarray, np.ndarray]:
    offsets: list[tuple[float, float, float]] = []
    boxes: list[np.ndarray] = []
    for s in dataset.samples:
        t = s.true(EYE_IN_HAND)
        offsets.append(s.offset)
        size = [t.camera.width, t.camera.height] * 2
        boxes.append(np.clip(t.roi_box(), 0, size))
    return np.array(offsets), np.array(boxes)


def _residual(predicted: np.ndarray, actual: np.ndarray) -> np.ndarray:
    """Rows where both are known (NaN marks an occluded point)."""
    ok = np.all(np.isfinite(actual), axis=1) & np.all(np.isfinite(predicted), axis=1)
    return predicted[ok] - actual[ok]


def calibration_std(
    cal: Calibration, dataset: Dataset, labels: LabelSet
) -> dict[str, dict[str, float]]:
    """Table I: the fit's standard deviation (RMS residual) on the manual labels and, against
    the simulator's ground truth, on all images of the dataset.

    ``cTr`` (board origin) and the feature maps in px, ``J`` in px over the four box
    coordinates, ``rTc`` in mm: on the manual labels (labelled pixel → commanded placement), on
    all (true pixel → true board position). Needs a dataset with ground truth for "all".
    """
    e = cal.eye_to_hand
    placements, pixels = eye_to_hand_observations(dataset, labels)
    offsets, boxes = eye_in_hand_observations(dataset, labels)
    manual = {
        "cTr_px": rms(_residual(e.cTr(placements[:, :2]), pixels["board_origin"])),
        "features_px": rms(
            np.concatenate([_residual(e.pixels(placements)[n], pixels[n]) for n in POINTS[1:]])
        ),
        "J_px": rms(cal.J(offsets) - boxes),
        "rTc_mm": 1e3 * rms(_residual(e.rTc(pixels["board_origin"]), placements[:, :2])),
    }
    if not dataset.has_truth:
        return {"manual": manual}
    placements, pixels, board = _true_eye_to_hand(dataset)
    offsets, boxes = _true_boxes(dataset)
    auto = e.pixels(placements)
    every = {
        "cTr_px": rms(_residual(auto["board_origin"], pixels["board_origin"])),
        "features_px": rms(np.concatenate([_residual(auto[n], pixels[n]) for n in POINTS[1:]])),
        "J_px": rms(cal.J(offsets) - boxes),
        "rTc_mm": 1e3 * rms(_residual(e.rTc(pixels["board_origin"]), board)),
    }
    return {"manual": manual, "all": every}
