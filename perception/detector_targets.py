"""Training targets, loss and decoding of the CenterNet-style detector (eq. 2).

A box of class ``k`` with centre ``c`` and size ``(w, h)`` (network input pixels) becomes, on
the stride-``S`` grid, a Gaussian bump on heatmap channel ``k`` peaking at 1 in the cell that
holds ``c / S`` (spread with the box: σ = 0.09 of its size in cells, at least half a cell), the
size ``(w, h) / S`` and the sub-cell offset ``c / S − ⌊c / S⌋`` at that cell. The loss is the
penalty-reduced focal loss on the heatmap plus L1 on size (weight 0.5: our boxes are only
2–15 cells, CenterNet's 0.1 is for larger ones) and offset at the centre
cells, each normalised by the number of boxes. Decoding keeps the heatmap's local maxima (3 × 3),
the best ``max_objects``, and boxes that survive class-wise NMS: eq. 2's
``[c_cate, x, y, w, h, c_con]`` per detection.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch.nn import functional as F

from perception.boxes import batched_nms

#: Gaussian spread per box size (TTFNet's α = 0.54 over 6) and its floor, in grid cells.
SIGMA_PER_SIZE = 0.09
MIN_SIGMA = 0.5
SIZE_WEIGHT = 0.5
NMS_IOU = 0.5


@dataclass(frozen=True)
class Detection:
    """One detected box: class index, confidence, and ``(u0, v0, u1, v1)`` in pixels."""

    cls: int
    score: float
    box: tuple[float, float, float, float]

    @property
    def centre(self) -> np.ndarray:
        u0, v0, u1, v1 = self.box
        return np.array([(u0 + u1) / 2.0, (v0 + v1) / 2.0])


def encode(
    boxes: np.ndarray, classes: np.ndarray, n_classes: int, grid: tuple[int, int], stride: int
) -> dict[str, np.ndarray]:
    """Targets of one image for boxes ``(N, 4)`` (input px) on a grid ``(W, H)`` of cells.

    Returns ``heat`` ``(C, H, W)``, ``size`` and ``offset`` ``(2, H, W)``, and ``mask``
    ``(H, W)`` (1 at the boxes' centre cells).
    """
    W, H = grid
    heat = np.zeros((n_classes, H, W), np.float32)
    size = np.zeros((2, H, W), np.float32)
    offset = np.zeros((2, H, W), np.float32)
    mask = np.zeros((H, W), np.float32)
    xs, ys = np.arange(W) + 0.5, np.arange(H) + 0.5
    for box, k in zip(np.asarray(boxes, float).reshape(-1, 4), classes, strict=True):
        wh = (box[2:] - box[:2]) / stride
        c = (box[:2] + box[2:]) / 2.0 / stride
        cell = np.floor(c).astype(int)
        if not (0 <= cell[0] < W and 0 <= cell[1] < H) or min(wh) <= 0:
            continue
        sx, sy = np.maximum(SIGMA_PER_SIZE * wh, MIN_SIGMA)
        gx, gy = (
            np.exp(-((xs - c[0]) ** 2) / (2 * sx * sx)),
            np.exp(-((ys - c[1]) ** 2) / (2 * sy * sy)),
        )
        heat[k] = np.maximum(heat[k], gy[:, None] * gx[None])
        heat[k, cell[1], cell[0]] = 1.0
        size[:, cell[1], cell[0]] = wh
        offset[:, cell[1], cell[0]] = c - cell
        mask[cell[1], cell[0]] = 1.0
    return {"heat": heat, "size": size, "offset": offset, "mask": mask}


def focal_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss (α = 2, β = 4), summed; cells where the target is
    exactly 1 are the positives."""
    pos = target.eq(1.0).float()
    log_p, log_q = F.logsigmoid(logits), F.logsigmoid(-logits)
    p = log_p.exp()
    pos_loss = pos * (1 - p) ** 2 * log_p
    neg_loss = (1 - pos) * (1 - target) ** 4 * p**2 * log_q
    return -(pos_loss + neg_loss).sum()


def detection_loss(
    outputs: tuple[torch.Tensor, torch.Tensor, torch.Tensor], targets: dict[str, torch.Tensor]
) -> tuple[torch.Tensor, dict[str, float]]:
    """Total loss and its parts for a batch: heatmap focal + 0.5 · size L1 + offset L1."""
    heat, size, offset = outputs
    mask = targets["mask"][:, None]
    n = targets["mask"].sum().clamp(min=1.0)
    parts = {
        "heat": focal_loss(heat, targets["heat"]) / n,
        "size": (mask * (size - targets["size"]).abs()).sum() / n,
        "offset": (mask * (offset - targets["offset"]).abs()).sum() / n,
    }
    total = parts["heat"] + SIZE_WEIGHT * parts["size"] + parts["offset"]
    return total, {k: float(v.detach()) for k, v in parts.items()}


def decode(
    heat: torch.Tensor,
    size: torch.Tensor,
    offset: torch.Tensor,
    stride: int,
    max_objects: int = 20,
    min_score: float = 0.01,
) -> list[list[Detection]]:
    """Detections per image (input px) from the network's outputs, best first."""
    p = torch.sigmoid(heat)
    B, C, H, W = p.shape
    peaks = p * (F.max_pool2d(p, 3, 1, 1) == p)
    scores, idx = peaks.reshape(B, -1).topk(min(max_objects, C * H * W))
    out = []
    for b in range(B):
        keep = scores[b] >= min_score
        s, i = scores[b][keep], idx[b][keep]
        cls, cell = i // (H * W), i % (H * W)
        y, x = cell // W, cell % W
        centre = torch.stack([x + offset[b, 0, y, x], y + offset[b, 1, y, x]], 1) * stride
        half = torch.stack([size[b, 0, y, x], size[b, 1, y, x]], 1) * stride / 2
        boxes = torch.cat([centre - half, centre + half], 1)
        kept = batched_nms(boxes, s, cls, NMS_IOU)
        out.append([Detection(int(cls[j]), float(s[j]), tuple(map(float, boxes[j]))) for j in kept])
    return out
