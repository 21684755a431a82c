"""Detector-based global perception (eq. 2–4) and local attention (eq. 5) for the skill graph.

:class:`DetectorPose` is a pose source (the shape of ``policy.skills.deployment.PoseSource``): the
global detector's best board, feature_1 and feature_2 boxes on the eye-to-hand image, their
centres mapped to the robot frame: by the paper's eq. 3–4 (the origin's pixel through ``rTc``,
``rz = atan2(y2 − y1, x2 − x1) − baseline``), or by default jointly, every box found through the
calibration's forward maps at once, which needs only two of the three boxes.
:class:`DetectorAttention` is an attention source (``policy.residual.observation.AttentionSource``):
the attention detector's best ROI box on the eye-in-hand image, rounded out to whole pixels as
the oracle's box is. Both live here because perception must not import policy; they match
those protocols by shape. :func:`global_crop` is the part of the eye-to-hand image where the
board's targets can appear: what the global detector looks at.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from perception.calibration.fits import EyeToHandCalibration
from perception.detector.model import Detector
from perception.detector.targets import Detection
from perception.errors import DetectorError
from workcell.cameras import CameraModel
from workcell.maths.spatial import Pose
from workcell.scene import EYE_TO_HAND
from workcell.workcell import Workcell

#: Farthest a global box's edge lies from the board origin (m): features at up to ~95 mm
#: (pre-training's board variants) plus a box's half extent.
BOARD_REACH = 0.11
#: A detection counts for eq. 3–4 and eq. 5 at or above this confidence.
MIN_SCORE = 0.3
#: The global detector's classes → the calibration's targets.
TARGET_OF = {"board": "board_origin", "feature_1": "feature_1", "feature_2": "feature_2"}
#: RMS residual (px) of the joint fit above which the three boxes are taken to disagree; the
#: small detector's fits on 100 semi-structured trials: median 0.7 px, max 1.8 px.
INCONSISTENT_PX = 4.0
#: A second pair fitting this well makes the choice between two poses a guess.
AMBIGUOUS_PX = 1.0


def global_crop(
    to_pixel: Callable[[np.ndarray], np.ndarray],
    image_size: tuple[int, int],
    s_uncon,
    reach: float = BOARD_REACH,
) -> tuple[int, int, int, int]:
    """The image region ``(u0, v0, u1, v1)`` holding every target for placements in
    ``S_uncon`` ``((x_lo, x_hi), (y_lo, y_hi), …)``: the workspace grown by ``reach``, mapped
    by ``to_pixel`` (robot ``(x, y)`` → pixel: the calibration's ``cTr``, or a camera model at
    the handle's height), rounded out to a 32 px grid and kept in the image."""
    (x0, x1), (y0, y1) = s_uncon[0], s_uncon[1]
    corners = np.array([[x, y] for x in (x0 - reach, x1 + reach) for y in (y0 - reach, y1 + reach)])
    uv = to_pixel(corners)
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    size = np.minimum(32 * np.ceil((hi - lo) / 32), image_size)
    start = np.clip(np.round((lo + hi - size) / 2), 0, np.subtract(image_size, size))
    (u0, v0), (u1, v1) = start, start + size
    return (int(u0), int(v0), int(u1), int(v1))


def camera_to_pixel(camera: CameraModel, height: float) -> Callable[[np.ndarray], np.ndarray]:
    """Robot ``(x, y)`` at ``height`` above the table → pixel, by the camera model."""
    return lambda xy: camera.project(np.column_stack([xy, np.full(len(xy), height)]))


def pose_from_detections(
    best: dict[str, Detection], cal: EyeToHandCalibration, fit: str = "joint"
) -> np.ndarray | None:
    """The board's ``(x, y, rz)`` from the centres of its boxes, or None when too few were
    found. ``fit="eq34"``: the paper's eq. 3–4, all three boxes needed. ``"joint"``: every box
    found at once (:meth:`EyeToHandCalibration.localise_joint`), any two suffice. A fit whose
    boxes disagree by more than ``INCONSISTENT_PX`` is not a pose: of three boxes (a distractor
    taken for one), the one consistent pair is kept; two that disagree, or two pairs that each
    fit (a pair has one redundant equation, so a distractor can fit by chance), give None:
    "not found" is safe, a wrong pose is not."""
    c = {TARGET_OF[n]: d.centre for n, d in best.items() if n in TARGET_OF}
    if fit == "eq34":
        if len(c) < 3:
            return None
        return cal.localise(c["board_origin"], c["feature_1"], c["feature_2"])[0]
    if fit != "joint":
        raise ValueError(f"fit must be 'joint' or 'eq34', got {fit!r}")
    joint = cal.localise_joint(c)
    if joint is None or joint[1] <= INCONSISTENT_PX:
        return None if joint is None else joint[0]
    if len(c) < 3:  # two boxes that disagree: no way to tell which is wrong
        return None
    pairs = [cal.localise_joint({n: uv for n, uv in c.items() if n != drop}) for drop in c]
    pairs = sorted((f for f in pairs if f is not None), key=lambda f: f[1])
    if not pairs or pairs[0][1] > INCONSISTENT_PX:
        return None
    if len(pairs) > 1 and pairs[1][1] <= AMBIGUOUS_PX:  # two pairs, two poses: refuse to guess
        return None
    return pairs[0][0]


@dataclass
class DetectorPose:
    """Global perception from the global detector and the calibration (eq. 2–4)."""

    detector: Detector
    calibration: EyeToHandCalibration
    min_score: float = MIN_SCORE
    fit: str = "joint"  # or "eq34", the paper's (see pose_from_detections)
    name: str = "detector"
    #: The last image and its best box per class (for recordings and viewers).
    last: tuple[np.ndarray, dict[str, Detection]] | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        if self.detector.cfg.view != "global":
            raise DetectorError(f"pose needs the global detector, got {self.detector.cfg.view}")

    def locate(self, image: np.ndarray) -> np.ndarray | None:
        """``(x, y, rz)`` of the board in the base frame from an eye-to-hand image."""
        best = self.detector.best_per_class(image, self.min_score)
        self.last = (image, best)
        return pose_from_detections(best, self.calibration, self.fit)

    def estimate(self, cell: Workcell, spec) -> Pose | None:
        """``X_O`` (eq. 4) with the constrained part from the task spec; None if not found."""
        xyrz = self.locate(cell.render(EYE_TO_HAND))
        return None if xyrz is None else spec.board_pose(*map(float, xyrz))


@dataclass
class DetectorAttention:
    """Local attention from the attention detector (eq. 5). When the ROI is not found, the
    last box found is kept; before any, the whole image."""

    detector: Detector
    min_score: float = MIN_SCORE
    last: tuple[int, int, int, int] | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        if self.detector.cfg.view != "attention":
            raise DetectorError(f"roi needs the attention detector, got {self.detector.cfg.view}")

    @classmethod
    def load(cls, model: str | Path) -> DetectorAttention:
        """The attention source of the detector saved at ``model``."""
        return cls(Detector.load(Path(model)))

    def roi(self, cell: Workcell, image: np.ndarray) -> tuple[int, int, int, int]:
        best = self.detector.best_per_class(image, self.min_score).get("roi")
        H, W = image.shape[:2]
        if best is not None:
            self.last = pixel_box(best.box, W, H)
        return self.last or (0, 0, W, H)


def pixel_box(box, width: int, height: int) -> tuple[int, int, int, int]:
    """A box rounded out to whole pixels inside the image, at least 2 px a side (as
    ``policy.residual.observation.OracleAttention`` rounds the projected square)."""
    u0, v0 = np.clip(np.floor(box[:2]), 0, [width - 2, height - 2]).astype(int)
    u1, v1 = np.clip(np.ceil(box[2:]), [u0 + 2, v0 + 2], [width, height]).astype(int)
    return int(u0), int(v0), int(u1), int(v1)
