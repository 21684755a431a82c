"""Auto-labelling: every image of a dataset gets its boxes from the calibration (eq. 10, 12).

Global detector (eye-to-hand, eq. 2–3), three classes: ``board`` — the handle, whose centre is
the board frame's origin O, so that the box centre is what eq. 3 maps to the robot frame —
and the two feature structures of eq. 4. A box's centre is the calibrated pixel of its target
for the image's commanded placement; its size is the target's footprint (half extents ``h`` in
the board frame) through the map's linear part ``A``: the rectangle ``A R(rz) [±h]`` has the
axis-aligned half extents ``|A R(rz)| h``. Attention detector (eye-in-hand, eq. 5), one class:
the ROI box ``J [Δx, Δy, Δz, 1]`` of eq. 12. Boxes are clipped to the image; a box that keeps
less than ``MIN_VISIBLE`` of its area is dropped. Every image is labelled this way, the
manually labelled ones too: the fit averages many clicks and is the better label.
:func:`true_boxes` gives the same boxes from the simulator's ground truth (rendered
pre-training sets, test sets, and measuring the auto-labels).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from perception.calibration.calibration_file import Calibration
from perception.dataset.directory import Dataset
from perception.dataset.ground_truth import ImageTruth
from perception.errors import DatasetError
from workcell.cameras import CameraModel
from workcell.errors import ConfigError
from workcell.scene import EYE_IN_HAND, EYE_TO_HAND
from workcell.task_geometry import BoardGeometry

GLOBAL_CLASSES = ("board", "feature_1", "feature_2")
ATTENTION_CLASSES = ("roi",)
#: The labelled point at the centre of each global class's box.
CENTRE_POINT = {"board": "board_origin", "feature_1": "feature_1", "feature_2": "feature_2"}
#: A box clipped by the image border is kept if this fraction of its area is left.
MIN_VISIBLE = 0.3


@dataclass(frozen=True)
class Footprint:
    """What a global box encloses, seen from above: a rectangle of half extents ``half`` (m,
    board frame), or a disc of radius ``half[0]`` when ``round``."""

    half: tuple[float, float]
    round: bool = False

    def __post_init__(self) -> None:
        if min(self.half) <= 0:
            raise ConfigError("footprint half extents must be positive")

    def image_half(self, A: np.ndarray, R: np.ndarray) -> np.ndarray:
        """Half extents (px) of the axis-aligned box around the footprint's image under ``A R``:
        ``|A R| h`` for a rectangle, ``r ‖row of A‖`` for a disc."""
        if self.round:
            return self.half[0] * np.linalg.norm(A, axis=1)
        return np.abs(A @ R) @ np.asarray(self.half)


@dataclass(frozen=True)
class Footprints:
    """The footprints of the global classes on a board: its handle and its two features."""

    board: Footprint
    feature_1: Footprint
    feature_2: Footprint

    @staticmethod
    def of(board: BoardGeometry | None = None) -> Footprints:
        """The footprints of ``board`` (default: the built-in boards')."""
        b = board or BoardGeometry()
        f1, f2 = ((f.half, f.half) for f in b.features)
        round_1, round_2 = (f.shape == "disc" for f in b.features)
        return Footprints(
            Footprint(b.handle_half[:2]), Footprint(f1, round=round_1), Footprint(f2, round=round_2)
        )


@dataclass(frozen=True)
class Box:
    """An axis-aligned box of class index ``cls``: ``(u0, v0, u1, v1)`` in pixels."""

    cls: int
    u0: float
    v0: float
    u1: float
    v1: float

    @property
    def xywh(self) -> tuple[float, float, float, float]:
        return self.u0, self.v0, self.u1 - self.u0, self.v1 - self.v0


def clip_box(cls: int, box: np.ndarray, size: tuple[int, int]) -> Box | None:
    """``box`` ``(u0, v0, u1, v1)`` clipped to the image, or None if less than ``MIN_VISIBLE``
    of its area is left."""
    full = np.prod(box[2:] - box[:2])
    kept = np.clip(box, 0, [*size, *size])
    area = np.prod(np.maximum(kept[2:] - kept[:2], 0))
    return Box(cls, *map(float, kept)) if area >= MIN_VISIBLE * full > 0 else None


def _rotation(rz: float) -> np.ndarray:
    c, s = np.cos(rz), np.sin(rz)
    return np.array([[c, -s], [s, c]])


def _global_boxes(
    centres: dict[str, np.ndarray],
    linear: dict[str, np.ndarray],
    rz: float,
    footprints: Footprints,
    size: tuple[int, int],
) -> list[Box]:
    """Boxes around each global class's footprint: centred on its target's pixel, sized by the
    local linear map (board plane → pixels) of the class's height."""
    boxes = []
    for cls, name in enumerate(GLOBAL_CLASSES):
        if name not in centres:
            continue
        half = getattr(footprints, name).image_half(linear[name], _rotation(rz))
        box = clip_box(cls, np.concatenate([centres[name] - half, centres[name] + half]), size)
        boxes += [box] if box else []
    return boxes


def global_boxes(
    cal: Calibration,
    placement,
    footprints: Footprints,
    size: tuple[int, int],
    points: dict[str, tuple[float, float] | None] | None = None,
) -> list[Box]:
    """The eye-to-hand boxes of one image, from its commanded placement ``(x, y, rz)``:
    centred on the calibrated pixels, or on ``points`` (a person's label, None: occluded) when
    given — a corrected auto-label (``perception.labelling.review``)."""
    e, p = cal.eye_to_hand, np.asarray(placement, dtype=float)
    pixels = {n: uv[0] for n, uv in e.pixels(p[None]).items()} if points is None else points
    centres = {
        n: np.asarray(pixels[CENTRE_POINT[n]])
        for n in GLOBAL_CLASSES
        if pixels[CENTRE_POINT[n]] is not None
    }
    linear = {"board": e.cTr.linear} | {n: f.linear[:, :2] for n, f in e.features.items()}
    return _global_boxes(centres, linear, p[2], footprints, size)


def attention_box(cal: Calibration, offset, size: tuple[int, int]) -> Box | None:
    """The eye-in-hand ROI box of one image, from its offset (eq. 12)."""
    corners = cal.J(np.asarray(offset, dtype=float)[None])[0]
    return clip_box(0, np.concatenate([corners[:2], corners[2:]]), size)


def _plane_jacobian(camera: CameraModel, point: np.ndarray, step: float = 1e-4) -> np.ndarray:
    """``∂(u, v) / ∂(x, y)`` of the camera's projection at ``point`` (central differences)."""
    d = np.array([[step, 0, 0], [-step, 0, 0], [0, step, 0], [0, -step, 0]])
    uv = camera.project(point + d)
    return np.column_stack([uv[0] - uv[1], uv[2] - uv[3]]) / (2 * step)


def true_boxes(truth: ImageTruth, footprints: Footprints | None = None) -> list[Box]:
    """The same boxes from the simulator's ground truth instead of the calibration: centres at
    the true pixels (hidden targets dropped), sizes through the camera's local linear map;
    the attention ROI is the projected square's box. For rendered pre-training sets and for
    measuring the auto-labels."""
    cam = truth.camera
    size = (cam.width, cam.height)
    if cam.name == EYE_IN_HAND:
        box = clip_box(0, truth.roi_box(), size)
        return [box] if box else []
    pixels = truth.pixels()
    seen = [n for n in GLOBAL_CLASSES if CENTRE_POINT[n] not in truth.hidden]
    centres = {n: pixels[CENTRE_POINT[n]] for n in seen}
    linear = {n: _plane_jacobian(cam, truth.points[CENTRE_POINT[n]]) for n in seen}
    return _global_boxes(centres, linear, truth.board[5], footprints or Footprints.of(), size)


def autolabel(
    dataset: Dataset, cal: Calibration, footprints: Footprints | None = None
) -> dict[str, dict[str, list[Box]]]:
    """Boxes for every image: ``{camera: {image id: [Box, ...]}}`` (the footprints of the
    board the dataset was collected with, unless given)."""
    footprints = footprints or Footprints.of(dataset.part().board)
    eth, eih = dataset.image_sizes[EYE_TO_HAND], dataset.image_sizes[EYE_IN_HAND]
    out: dict[str, dict[str, list[Box]]] = {EYE_TO_HAND: {}, EYE_IN_HAND: {}}
    for s in dataset.samples:
        out[EYE_TO_HAND][s.images[EYE_TO_HAND]] = global_boxes(cal, s.placement, footprints, eth)
        roi = attention_box(cal, s.offset, eih)
        out[EYE_IN_HAND][s.images[EYE_IN_HAND]] = [roi] if roi else []
    return out


def truth_labels(dataset: Dataset) -> dict[str, dict[str, list[Box]]]:
    """:func:`true_boxes` for every image of a dataset with ground truth, in the shape of
    :func:`autolabel`'s result."""
    if not dataset.has_truth:
        raise DatasetError(f"{dataset.root}: no ground truth (not a simulated dataset)")
    out: dict[str, dict[str, list[Box]]] = {EYE_TO_HAND: {}, EYE_IN_HAND: {}}
    for camera, image_id, sample in dataset.images():
        out[camera][image_id] = true_boxes(sample.true(camera))
    return out
