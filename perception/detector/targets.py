"""Training targets, loss and decoding of the CenterNet-style detector (eq. 2).

A box of class ``k`` with centre ``c`` and size ``(w, h)`` (network input pixels) becomes, on
the stride-``S`` grid, a Gaussian bump on heatmap channel ``k`` peaking at 1 in the cell that
holds ``c / S`` (spread with the box: σ = 0.09 of its size in cells, at least half a cell).
The size ``(w, h) / S`` and the offset ``c / S − cell`` are the targets of the centre cell *and
of its 3 × 3 neighbours*, each weighted by its heat target (1 at the centre): as in TTFNet
(Liu et al. 2020), the Gaussian's cells are regression samples too, nine per box where
CenterNet has one, so a few hundred images teach the sizes and centres to a fraction of a
pixel. The loss is the penalty-reduced focal loss on the heatmap plus the weighted L1 on size
(weight 0.5: our boxes are only 2–15 cells, CenterNet's 0.1 is for larger ones) and offset,
each normalised by the number of boxes. Decoding keeps the heatmap's local maxima (3 × 3), the
best ``max_objects``, each with the heat-weighted mean of the boxes its 3 × 3 cells give (the
cells trained to give it; a neighbour whose box lies off the peak's, trained on another box of
the class, is left out), and the boxes that survive class-wise NMS: eq. 2's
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

    Returns ``heat`` ``(C, H, W)``, ``size`` and ``offset`` ``(2, H, W)``, ``mask`` ``(H, W)``
    (1 at the boxes' centre cells: the loss's count of boxes) and ``weight`` ``(H, W)`` (each
    regression cell's weight: the heat target of the box whose 3 × 3 window holds it, the
    larger where two windows meet).
    """
    W, H = grid
    heat = np.zeros((n_classes, H, W), np.float32)
    size = np.zeros((2, H, W), np.float32)
    offset = np.zeros((2, H, W), np.float32)
    mask = np.zeros((H, W), np.float32)
    weight = np.zeros((H, W), np.float32)
    xs, ys = np.arange(W) + 0.5, np.arange(H) + 0.5
    cells = np.stack(np.meshgrid(np.arange(W), np.arange(H)))  # (2, H, W): each cell's (x, y)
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
        g = gy[:, None] * gx[None]
        g[cell[1], cell[0]] = 1.0
        heat[k] = np.maximum(heat[k], g)
        window = np.zeros((H, W), bool)
        window[max(cell[1] - 1, 0) : cell[1] + 2, max(cell[0] - 1, 0) : cell[0] + 2] = True
        own = window & (g > weight)
        weight[own] = g[own]
        size[:, own] = wh[:, None]
        offset[:, own] = c[:, None] - cells[:, own]
        mask[cell[1], cell[0]] = 1.0
    return {"heat": heat, "size": size, "offset": offset, "mask": mask, "weight": weight}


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
    """Total loss and its parts for a batch: heatmap focal + 0.5 · size L1 + offset L1, the L1
    terms weighted per cell (``encode``'s ``weight``)."""
    heat, size, offset = outputs
    weight = targets["weight"][:, None]
    n = targets["mask"].sum().clamp(min=1.0)
    parts = {
        "heat": focal_loss(heat, targets["heat"]) / n,
        "size": (weight * (size - targets["size"]).abs()).sum() / n,
        "offset": (weight * (offset - targets["offset"]).abs()).sum() / n,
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
    cell_boxes = _cell_boxes(size, offset, stride)
    out = []
    for b in range(B):
        keep = scores[b] >= min_score
        s, i = scores[b][keep], idx[b][keep]
        cls, cell = i // (H * W), i % (H * W)
        y, x = cell // W, cell % W
        boxes = _window_mean(p[b], cell_boxes[b], cls, y, x, stride)
        kept = batched_nms(boxes, s, cls, NMS_IOU)
        out.append([Detection(int(cls[j]), float(s[j]), _box(boxes[j])) for j in kept])
    return out


def _box(row: torch.Tensor) -> tuple[float, float, float, float]:
    """A box's four numbers as Python floats."""
    x0, y0, x1, y1 = (float(v) for v in row)
    return x0, y0, x1, y1


def _cell_boxes(size: torch.Tensor, offset: torch.Tensor, stride: int) -> torch.Tensor:
    """``(B, 4, H, W)``: the box ``(u0, v0, u1, v1)`` (input px) that each cell gives."""
    _, _, H, W = size.shape
    x = torch.arange(W, dtype=size.dtype, device=size.device)[None, :] + offset[:, 0]
    y = torch.arange(H, dtype=size.dtype, device=size.device)[:, None] + offset[:, 1]
    w, h = size[:, 0] / 2, size[:, 1] / 2
    return torch.stack([x - w, y - h, x + w, y + h], 1) * stride


#: A 3 × 3 window's cells relative to its centre, (dy, dx).
_WINDOW = torch.tensor([(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1)])


def _window_mean(
    p: torch.Tensor,
    boxes: torch.Tensor,
    cls: torch.Tensor,
    y: torch.Tensor,
    x: torch.Tensor,
    stride: int,
) -> torch.Tensor:
    """``(K, 4)``: for K peaks of one image (class, row, column), the mean of the boxes that
    the peak's cell and its 3 × 3 neighbours give (``boxes`` ``(4, H, W)``), each weighted by
    its heat ``p`` ``(C, H, W)`` of the peak's class. A neighbour whose box centre lies more
    than a cell from the peak's own is left out: it was trained on another box of the class."""
    _, H, W = p.shape
    ys, xs = y[:, None] + _WINDOW[:, 0], x[:, None] + _WINDOW[:, 1]  # (K, 9)
    inside = (ys >= 0) & (ys < H) & (xs >= 0) & (xs < W)
    ys, xs = ys.clamp(0, H - 1), xs.clamp(0, W - 1)
    near = boxes[:, ys, xs].permute(1, 2, 0)  # (K, 9, 4)
    centres = (near[..., :2] + near[..., 2:]) / 2
    own = centres[:, 4:5]  # the peak's cell is the window's middle
    agrees = ((centres - own).abs() <= stride).all(-1)
    weight = p[cls[:, None], ys, xs] * inside * agrees
    return (weight[..., None] * near).sum(1) / weight.sum(1, keepdim=True)
