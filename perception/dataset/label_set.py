"""The manual label file (schema ``cm4rasse.labels/1``), written by the browser labelling page.

A label file holds, per image of a dataset (keyed by the image's path inside the dataset):

- an eye-to-hand image: three named points (pixel ``(u, v)``, origin at the top-left corner of
  the top-left pixel): ``board_origin`` (the board frame O as seen from above: the centre of
  the handle's top face, straight above the grasp point) and the two feature structures
  ``feature_1`` (red disc) and ``feature_2`` (blue square) of eq. 4; each point may instead be
  marked occluded;
- an eye-in-hand image: the two corners of the ROI box around the insertion structure (eq. 5,
  12), or occluded when the structure is not in view.

Example::

    {"schema": "cm4rasse.labels/1", "annotator": "human",
     "images": {
       "eye_to_hand/000003.png": {"camera": "eye_to_hand", "size": [640, 480],
         "points": {"board_origin": {"uv": [312.4, 140.2]}, "feature_1": {"uv": [250, 150]},
                    "feature_2": {"occluded": true}}},
       "eye_in_hand/000003.png": {"camera": "eye_in_hand", "size": [256, 256],
         "roi": {"top_left": [96.5, 120], "bottom_right": [150, 171.2]}}}}

``annotator`` says who clicked: ``human`` or ``simulated`` (the simulated annotator of
``perception.labelling.annotator``, for headless runs and tests). Loading validates every field and
names the image and field that is wrong; saving is atomic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from perception.errors import LabelError
from perception.json_files import expect_numbers, expect_object, read_json, write_json_atomic
from workcell.scene import EYE_IN_HAND, EYE_TO_HAND

SCHEMA = "cm4rasse.labels/1"
#: The named points of an eye-to-hand label: the board origin and the two features of eq. 4.
POINTS = ("board_origin", "feature_1", "feature_2")
ANNOTATORS = ("human", "simulated")

UV = tuple[float, float]


@dataclass(frozen=True)
class EyeToHandLabel:
    """Named points in one eye-to-hand image; ``None`` marks a point occluded."""

    size: tuple[int, int]
    points: dict[str, UV | None]


@dataclass(frozen=True)
class EyeInHandLabel:
    """The ROI box ``(u0, v0, u1, v1)`` in one eye-in-hand image, or ``None`` if not in view."""

    size: tuple[int, int]
    roi: tuple[float, float, float, float] | None


ImageLabel = EyeToHandLabel | EyeInHandLabel


@dataclass(frozen=True)
class LabelSet:
    """All labels of one file: who made them, and one label per image id."""

    annotator: str
    images: dict[str, ImageLabel]

    def __post_init__(self) -> None:
        if self.annotator not in ANNOTATORS:
            raise LabelError(f"annotator must be one of {', '.join(ANNOTATORS)}")
        for image_id, label in self.images.items():
            _check_label(label, f"images[{image_id!r}]")

    def of_camera(self, camera: str) -> dict[str, ImageLabel]:
        kind = EyeToHandLabel if camera == EYE_TO_HAND else EyeInHandLabel
        return {k: v for k, v in self.images.items() if isinstance(v, kind)}

    def eye_to_hand(self) -> dict[str, EyeToHandLabel]:
        """``of_camera(EYE_TO_HAND)``, typed as its labels are."""
        return {k: v for k, v in self.images.items() if isinstance(v, EyeToHandLabel)}

    def eye_in_hand(self) -> dict[str, EyeInHandLabel]:
        """``of_camera(EYE_IN_HAND)``, typed as its labels are."""
        return {k: v for k, v in self.images.items() if isinstance(v, EyeInHandLabel)}

    # ------------------------------------------------------------------ file format
    def to_json(self) -> dict:
        return {
            "schema": SCHEMA,
            "annotator": self.annotator,
            "images": {k: _label_json(self.images[k]) for k in sorted(self.images)},
        }

    def save(self, path: Path) -> None:
        write_json_atomic(path, self.to_json())

    @staticmethod
    def from_json(d: object, source: str = "labels") -> LabelSet:
        try:
            return _parse(d)
        except LabelError as e:
            raise LabelError(f"{source}: {e}") from None

    @staticmethod
    def load(path: Path) -> LabelSet:
        return LabelSet.from_json(read_json(path, LabelError, "label file"), str(path))


def _label_json(label: ImageLabel) -> dict:
    if isinstance(label, EyeToHandLabel):
        points = {
            n: {"occluded": True} if uv is None else {"uv": list(uv)}
            for n, uv in label.points.items()
        }
        return {"camera": EYE_TO_HAND, "size": list(label.size), "points": points}
    roi = label.roi
    box = {"occluded": True} if roi is None else {"top_left": roi[:2], "bottom_right": roi[2:]}
    return {"camera": EYE_IN_HAND, "size": list(label.size), "roi": box}


# ---------------------------------------------------------------------- validation
def _check_uv(uv: UV, size: tuple[int, int], path: str) -> None:
    if not all(math.isfinite(c) for c in uv):
        raise LabelError(f"{path} must be finite")
    if not (0.0 <= uv[0] <= size[0] and 0.0 <= uv[1] <= size[1]):
        raise LabelError(f"{path} = {list(uv)} lies outside the {size[0]}×{size[1]} image")


def _check_label(label: ImageLabel, path: str) -> None:
    if len(label.size) != 2 or min(label.size) < 1:
        raise LabelError(f"{path}.size must be two positive integers [width, height]")
    if isinstance(label, EyeToHandLabel):
        if set(label.points) != set(POINTS):
            raise LabelError(f"{path}.points must name exactly {', '.join(POINTS)}")
        for name, uv in label.points.items():
            if uv is not None:
                _check_uv(uv, label.size, f"{path}.points.{name}.uv")
        return
    if label.roi is not None:
        _check_uv(label.roi[:2], label.size, f"{path}.roi.top_left")
        _check_uv(label.roi[2:], label.size, f"{path}.roi.bottom_right")
        if not (label.roi[0] < label.roi[2] and label.roi[1] < label.roi[3]):
            raise LabelError(f"{path}.roi.top_left must lie above and left of bottom_right")


def _numbers(v: object, n: int, path: str, kind: type = float) -> tuple:
    return expect_numbers(v, n, path, LabelError, kind)


def _object(v: object, path: str) -> dict:
    return expect_object(v, path, LabelError)


def _occluded_or(d: dict, path: str, keys: tuple[str, ...]) -> bool:
    """True if ``d`` is ``{"occluded": true}``; otherwise ``d`` must hold exactly ``keys``."""
    if d.get("occluded") is True and len(d) == 1:
        return True
    if set(d) != set(keys):
        want = " and ".join(f"'{k}'" for k in keys)
        raise LabelError(f'{path} must hold {want}, or be {{"occluded": true}}')
    return False


def _parse_image(d: object, path: str) -> ImageLabel:
    d = _object(d, path)
    size = _numbers(d.get("size"), 2, f"{path}.size", int)
    camera = d.get("camera")
    if camera == EYE_TO_HAND:
        pts = _object(d.get("points"), f"{path}.points")
        points = {}
        for name, entry in pts.items():
            q = f"{path}.points.{name}"
            p = _object(entry, q)
            points[name] = None if _occluded_or(p, q, ("uv",)) else _numbers(p["uv"], 2, q + ".uv")
        return EyeToHandLabel(size, points)
    if camera == EYE_IN_HAND:
        q = f"{path}.roi"
        roi = _object(d.get("roi"), q)
        if _occluded_or(roi, q, ("top_left", "bottom_right")):
            return EyeInHandLabel(size, None)
        tl = _numbers(roi["top_left"], 2, q + ".top_left")
        br = _numbers(roi["bottom_right"], 2, q + ".bottom_right")
        return EyeInHandLabel(size, (*tl, *br))
    raise LabelError(f"{path}.camera must be '{EYE_TO_HAND}' or '{EYE_IN_HAND}', got {camera!r}")


def _parse(d: object) -> LabelSet:
    d = _object(d, "top level")
    if d.get("schema") != SCHEMA:
        raise LabelError(f"schema must be '{SCHEMA}', got {d.get('schema')!r}")
    if d.get("annotator") not in ANNOTATORS:
        raise LabelError(f"annotator must be one of {', '.join(ANNOTATORS)}")
    images = _object(d.get("images"), "images")
    parsed = {k: _parse_image(v, f"images[{k!r}]") for k, v in images.items()}
    return LabelSet(d["annotator"], parsed)
