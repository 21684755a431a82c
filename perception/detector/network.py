"""The compact one-stage detector of eq. 2: ``[c_cate, x, y, w, h, c_con] = detect(I)``.

An anchor-free, CenterNet-style network small enough to train on a CPU in minutes: a
five-stage convolutional backbone (strides 2 … 32) with a top-down path back to stride 4, and
three heads on the stride-4 grid — a class heatmap (each object is a peak at its centre cell),
the box size ``(w, h)`` and the offset from the cell to the box's centre. One network per
view: ``global`` (eye-to-hand: board, feature_1, feature_2; objects 9–30 px, so at full
resolution, on the crop of the image where the board can lie) and ``attention`` (eye-in-hand:
the ROI, a large box, so on the whole image at half resolution). Targets, loss and decoding are in
``perception.detector.targets``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn
from torch.nn import functional as F

from perception.errors import DetectorError
from perception.labelling.autolabel import ATTENTION_CLASSES, GLOBAL_CLASSES

#: Output stride of the heads: one heatmap cell per 4 × 4 input pixels.
STRIDE = 4
VIEWS = ("global", "attention")


@dataclass(frozen=True)
class DetectorConfig:
    """What makes a detector network: its view, classes, image region, input size and width.

    ``crop`` ``(u0, v0, u1, v1)``: the region of the camera image the network looks at (px);
    it is resized to ``input_size`` ``(w, h)``, multiples of 32 (the coarsest stride);
    ``width``: channels at stride 4, doubled at strides 8 and 16.
    """

    view: str
    classes: tuple[str, ...]
    crop: tuple[int, int, int, int]
    input_size: tuple[int, int]
    width: int = 16

    def __post_init__(self) -> None:
        object.__setattr__(self, "classes", tuple(self.classes))
        object.__setattr__(self, "crop", tuple(int(v) for v in self.crop))
        object.__setattr__(self, "input_size", tuple(int(v) for v in self.input_size))
        u0, v0, u1, v1 = self.crop
        if not (0 <= u0 < u1 and 0 <= v0 < v1):
            raise DetectorError(f"crop {self.crop} must be (u0, v0, u1, v1) with u0 < u1, v0 < v1")
        if self.view not in VIEWS:
            raise DetectorError(f"view must be one of {', '.join(VIEWS)}, got {self.view!r}")
        if not self.classes:
            raise DetectorError("a detector needs at least one class")
        if any(v < 32 or v % 32 for v in self.input_size):
            raise DetectorError(f"input_size {self.input_size} must be multiples of 32, ≥ 32")
        if not 4 <= self.width <= 128 or self.width % 4:
            raise DetectorError("width must be a multiple of 4 in [4, 128]")

    @staticmethod
    def for_view(view: str, crop: tuple[int, int, int, int], width: int = 16) -> DetectorConfig:
        """The default detector of a view on the image region ``crop``: at full resolution
        for the small global objects, at half resolution for the large attention ROI."""
        u0, v0, u1, v1 = crop
        scale = {"global": 1, "attention": 2}.get(view)
        if scale is None:
            raise DetectorError(f"view must be one of {', '.join(VIEWS)}, got {view!r}")
        classes = GLOBAL_CLASSES if view == "global" else ATTENTION_CLASSES
        size = (_multiple_of_32((u1 - u0) / scale), _multiple_of_32((v1 - v0) / scale))
        return DetectorConfig(view, classes, crop, size, width)

    @property
    def scale(self) -> tuple[float, float]:
        """Image pixels per network input pixel, along u and v."""
        u0, v0, u1, v1 = self.crop
        return (u1 - u0) / self.input_size[0], (v1 - v0) / self.input_size[1]

    def to_json(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_json(d: dict) -> DetectorConfig:
        try:
            return DetectorConfig(d["view"], d["classes"], d["crop"], d["input_size"], d["width"])
        except (KeyError, TypeError, ValueError) as e:
            raise DetectorError(f"detector config is malformed ({type(e).__name__}: {e})") from None


def _multiple_of_32(x: float) -> int:
    return max(32, 32 * round(x / 32))


def _conv(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


def _head(c: int, n_out: int, bias: float = 0.0) -> nn.Sequential:
    last = nn.Conv2d(c, n_out, 1)
    assert last.bias is not None, "a Conv2d has a bias unless bias=False"
    nn.init.constant_(last.bias, bias)
    return nn.Sequential(nn.Conv2d(c, c, 3, 1, 1), nn.ReLU(inplace=True), last)


#: Initial heatmap logit: a prior of 0.01 per cell, so that the focal loss starts stable.
HEAT_PRIOR_LOGIT = -4.6
#: Initial box size (cells): the size head starts from a typical box, not from nothing.
SIZE_PRIOR = 4.0


def _coordinates(x: torch.Tensor) -> torch.Tensor:
    """Two channels holding each pixel's place in the input, −0.5 … 0.5 along u and v
    (CoordConv): a tall object's top face lies off its silhouette's centre by a parallax that
    grows with the distance from the image centre, which a translation-invariant network
    cannot know."""
    B, _, H, W = x.shape
    u = torch.linspace(-0.5, 0.5, W, dtype=x.dtype).expand(B, 1, H, W)
    v = torch.linspace(-0.5, 0.5, H, dtype=x.dtype)[:, None].expand(B, 1, H, W)
    return torch.cat([u, v], 1)


class CenterNetLite(nn.Module):
    """Backbone (strides 2–32), top-down path to stride 4, heatmap / size / offset heads.

    ``forward`` takes images ``(B, 3, h, w)`` scaled to [0, 1] and returns the heatmap logits
    ``(B, C, h/4, w/4)``, the size ``(B, 2, h/4, w/4)`` in grid cells, and the offset to the
    box's centre ``(B, 2, h/4, w/4)``.
    """

    def __init__(self, cfg: DetectorConfig) -> None:
        super().__init__()
        c = cfg.width
        self.cfg = cfg
        self.down4 = nn.Sequential(_conv(3 + 2, c // 2, 2), _conv(c // 2, c, 2))
        self.down8 = nn.Sequential(_conv(c, 2 * c, 2), _conv(2 * c, 2 * c))
        self.down16 = nn.Sequential(_conv(2 * c, 4 * c, 2), _conv(4 * c, 4 * c))
        self.down32 = nn.Sequential(_conv(4 * c, 4 * c, 2), _conv(4 * c, 4 * c))
        self.lateral = nn.ModuleList(
            [nn.Conv2d(4 * c, 4 * c, 1), nn.Conv2d(4 * c, 2 * c, 1), nn.Conv2d(2 * c, c, 1)]
        )
        self.merge = nn.ModuleList([_conv(4 * c, 4 * c), _conv(2 * c, 2 * c), _conv(c, c)])
        self.heat = _head(c, len(cfg.classes), HEAT_PRIOR_LOGIT)
        self.size = _head(c, 2, SIZE_PRIOR)
        self.offset = _head(c, 2)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        f4 = self.down4(torch.cat([x, _coordinates(x)], 1))
        f8 = self.down8(f4)
        f16 = self.down16(f8)
        p = self.down32(f16)
        for skip, lateral, merge in zip((f16, f8, f4), self.lateral, self.merge, strict=True):
            p = merge(skip + lateral(F.interpolate(p, scale_factor=2.0, mode="nearest")))
        return self.heat(p), F.relu(self.size(p)), self.offset(p)
