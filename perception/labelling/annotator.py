"""The simulated annotator: a stand-in for the person at the labelling page.

For headless runs, tests and benchmarks only; when a person labels, the browser page writes the
label file and this class is not involved. It clicks what a careful person would: the true
targets (``perception.dataset.ground_truth``) projected through the camera model, plus Gaussian
click
noise of ``sigma_px`` per coordinate. A point is marked occluded when something else hides it or
it lies outside the image; an ROI box is clipped to the image, and occluded if nothing of it is
left. The noise of each image is seeded by ``(seed, image id)``, so an image gets the same
clicks whichever other images are asked for with it.
"""

from __future__ import annotations

import zlib
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from perception.dataset.directory import Dataset
from perception.dataset.ground_truth import ImageTruth
from perception.dataset.label_set import (
    POINTS,
    EyeInHandLabel,
    EyeToHandLabel,
    ImageLabel,
    LabelSet,
)
from perception.errors import DatasetError
from workcell.errors import ConfigError
from workcell.scene import EYE_TO_HAND

#: The smallest ROI (px per side) a person would still draw.
MIN_BOX_PX = 2.0


@dataclass(frozen=True)
class SimulatedAnnotator:
    """Labels images from the simulator's ground truth with human-like click noise."""

    sigma_px: float = 2.0
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.0 <= self.sigma_px <= 50.0:
            raise ConfigError("sigma_px must be in [0, 50] px")

    def label(self, dataset: Dataset, image_ids: Iterable[str]) -> LabelSet:
        """A label set (``annotator: simulated``) for the requested images of ``dataset``."""
        if not dataset.has_truth:
            raise DatasetError(f"{dataset.root}: no ground truth (not a simulated dataset)")
        index = {image_id: (camera, s) for camera, image_id, s in dataset.images()}
        labels = {}
        for image_id in image_ids:
            if image_id not in index:
                raise DatasetError(f"{dataset.root}: no image {image_id!r}")
            camera, sample = index[image_id]
            labels[image_id] = self._label(image_id, camera, sample.true(camera))
        return LabelSet("simulated", labels)

    def _rng(self, image_id: str) -> np.random.Generator:
        return np.random.default_rng([self.seed, zlib.crc32(image_id.encode())])

    def _label(self, image_id: str, camera: str, truth: ImageTruth) -> ImageLabel:
        cam, rng = truth.camera, self._rng(image_id)
        size = (cam.width, cam.height)
        if camera == EYE_TO_HAND:
            pixels = truth.pixels()
            points = {}
            for name in POINTS:
                click = pixels[name] + rng.normal(0.0, self.sigma_px, 2)
                seen = name not in truth.hidden and _inside(pixels[name], size)
                points[name] = tuple(np.clip(click, 0, size).tolist()) if seen else None
            return EyeToHandLabel(size, points)
        box = np.clip(truth.roi_box(), 0, [*size, *size])
        if min(box[2] - box[0], box[3] - box[1]) < MIN_BOX_PX:
            return EyeInHandLabel(size, None)
        click = np.clip(box + rng.normal(0.0, self.sigma_px, 4), 0, [*size, *size])
        tl, br = np.minimum(click[:2], click[2:]), np.maximum(click[:2], click[2:])
        return EyeInHandLabel(size, (*tl.tolist(), *br.tolist()))


def _inside(uv: np.ndarray, size: tuple[int, int]) -> bool:
    return bool(np.all(np.isfinite(uv)) and 0 <= uv[0] <= size[0] and 0 <= uv[1] <= size[1])
