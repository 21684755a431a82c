"""Training and evaluation images for the detectors: a COCO json (the export of a dataset,
``DATASET/export/VIEW/coco/{train,val}.json``) read into boxes, and batches for the network.

One affine warp takes an image to the network's input: the detector's crop, resized to its
input size and, when augmenting, shifted by a few pixels and mirrored; the boxes go through
the same map. Augmentation also varies brightness, contrast and colour balance and adds pixel
noise — graphical changes only; the diversity that matters comes from the rendered scenes.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from PIL import Image

from perception.detector.network import STRIDE, DetectorConfig
from perception.detector.targets import encode
from perception.errors import DetectorError
from perception.labelling.autolabel import MIN_VISIBLE


@dataclass(frozen=True)
class LabelledImage:
    """One image file with its boxes ``(N, 4)`` (px, ``u0 v0 u1 v1``) and class indices."""

    path: Path
    boxes: np.ndarray
    classes: np.ndarray


def read_coco(path: Path, root: Path, classes: tuple[str, ...]) -> list[LabelledImage]:
    """The images of a COCO detection json (``file_name`` relative to ``root``), with class
    indices by the detector's class names."""
    try:
        doc = json.loads(Path(path).read_text())
        names = {c["id"]: c["name"] for c in doc["categories"]}
        by_image: dict[int, list] = {i["id"]: [] for i in doc["images"]}
        for a in doc["annotations"]:
            by_image[a["image_id"]].append(a)
    except FileNotFoundError:
        raise DetectorError(
            f"{path}: no such COCO file (run cm4rasse dataset autolabel first)"
        ) from None
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise DetectorError(
            f"{path}: not a COCO detection json ({type(e).__name__}: {e})"
        ) from None
    unknown = set(names.values()) - set(classes)
    if unknown:
        raise DetectorError(
            f"{path}: categories {sorted(unknown)} are not the detector's {classes}"
        )
    out = []
    for image in doc["images"]:
        anns = by_image[image["id"]]
        boxes = np.array([[x, y, x + w, y + h] for x, y, w, h in (a["bbox"] for a in anns)])
        cls = np.array([classes.index(names[a["category_id"]]) for a in anns], dtype=int)
        out.append(LabelledImage(root / image["file_name"], boxes.reshape(-1, 4), cls))
    if not out:
        raise DetectorError(f"{path}: holds no images")
    return out


def load_image(path: Path) -> np.ndarray:
    try:
        return np.asarray(Image.open(path).convert("RGB"))
    except (FileNotFoundError, OSError) as e:
        raise DetectorError(f"{path}: cannot read the image ({e})") from None


@dataclass(frozen=True)
class Augment:
    """Random changes per training image: shift (px, image), mirror, photometric, noise.

    ``exposure``: the whole image scaled by a log-uniform factor in this range, then clipped,
    as a dimmer or brighter cell scales (and saturates) what the camera sees. Without it the
    small detector found no board at 0.3× light and misplaced a box at 2.5× (bench/HISTORY.md,
    robustness sweeps), where ±25 % brightness was all it had seen."""

    shift: float = 12.0
    flip: bool = True
    brightness: float = 0.25
    contrast: float = 0.25
    colour: float = 0.1
    noise: float = 4.0
    exposure: tuple[float, float] = (0.4, 2.0)


def input_affine(cfg: DetectorConfig, shift=(0.0, 0.0), flip: bool = False) -> np.ndarray:
    """The 2 × 3 map from image pixels to network input pixels: the crop (moved by ``shift``)
    scaled to the input size, mirrored left-right if ``flip``."""
    su, sv = cfg.scale
    u0, v0 = cfg.crop[0] + shift[0], cfg.crop[1] + shift[1]
    M = np.array([[1 / su, 0.0, -u0 / su], [0.0, 1 / sv, -v0 / sv]])
    if flip:
        M[0] = -M[0]
        M[0, 2] += cfg.input_size[0]
    return M


def warp(image: np.ndarray, cfg: DetectorConfig, M: np.ndarray) -> np.ndarray:
    interp = cv2.INTER_AREA if max(cfg.scale) > 1 else cv2.INTER_LINEAR
    return cv2.warpAffine(image, M, cfg.input_size, flags=interp, borderMode=cv2.BORDER_REPLICATE)


def warp_boxes(boxes: np.ndarray, classes: np.ndarray, M: np.ndarray, size: tuple[int, int]):
    """Boxes through the affine ``M`` (axis-aligned: a scale and a mirror), clipped to the
    input; boxes keeping less than ``MIN_VISIBLE`` of their area are dropped."""
    corners = np.stack([boxes[:, :2], boxes[:, 2:]], 1) @ M[:, :2].T + M[:, 2]
    out = np.concatenate([corners.min(1), corners.max(1)], 1).reshape(-1, 4)
    full = np.prod(out[:, 2:] - out[:, :2], axis=1)
    out = np.clip(out, 0, [*size, *size])
    kept = np.prod(np.maximum(out[:, 2:] - out[:, :2], 0), axis=1) >= MIN_VISIBLE * full
    return out[kept], classes[kept]


def photometric(image: np.ndarray, a: Augment, rng: np.random.Generator) -> np.ndarray:
    x = image.astype(np.float32)
    gain = (1 + rng.uniform(-a.contrast, a.contrast)) * (1 + rng.uniform(-a.colour, a.colour, 3))
    mean = x.mean()
    x = (x - mean) * gain + mean * (1 + rng.uniform(-a.brightness, a.brightness))
    lo, hi = a.exposure
    x *= np.exp(rng.uniform(np.log(lo), np.log(hi)))
    x += rng.normal(0.0, a.noise, x.shape)
    return np.clip(x, 0, 255).astype(np.uint8)


def to_tensor(images: list[np.ndarray]) -> torch.Tensor:
    """Network input ``(B, 3, h, w)`` in [0, 1] from uint8 ``(h, w, 3)`` images."""
    return torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).float().div_(255.0)


def sample_input(
    item: LabelledImage, cfg: DetectorConfig, augment: Augment | None, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The network input of one image and its boxes and classes there."""
    image = load_image(item.path)
    if augment is None:
        M = input_affine(cfg)
    else:
        shift = rng.uniform(-augment.shift, augment.shift, 2)
        M = input_affine(cfg, shift, augment.flip and bool(rng.random() < 0.5))
    x = warp(image, cfg, M)
    if augment is not None:
        x = photometric(x, augment, rng)
    boxes, classes = warp_boxes(item.boxes, item.classes, M, cfg.input_size)
    return x, boxes, classes


def batches(
    items: list[LabelledImage],
    cfg: DetectorConfig,
    batch_size: int,
    rng: np.random.Generator,
    augment: Augment | None,
) -> Iterator[tuple[torch.Tensor, dict[str, torch.Tensor]]]:
    """One epoch of shuffled batches: inputs and stacked targets (``encode``)."""
    order = rng.permutation(len(items))
    grid = (cfg.input_size[0] // STRIDE, cfg.input_size[1] // STRIDE)
    for start in range(0, len(order), batch_size):
        xs, targets = [], []
        for i in order[start : start + batch_size]:
            x, boxes, classes = sample_input(items[i], cfg, augment, rng)
            xs.append(x)
            targets.append(encode(boxes, classes, len(cfg.classes), grid, STRIDE))
        stacked = {k: torch.from_numpy(np.stack([t[k] for t in targets])) for k in targets[0]}
        yield to_tensor(xs), stacked
