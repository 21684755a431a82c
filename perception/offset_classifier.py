"""Baseline 2's eye-in-hand offset classifier (§V-A, after Zhang et al. 2023 and Mou et al.
2022): from the hand camera's image at the bottleneck, which of a grid of lateral offsets
``R_P`` the tool is at from the true bottleneck.

Its training data are the task's own embodied dataset (eq. 9): every eye-in-hand image was
taken at the bottleneck moved by a commanded offset ``R_P`` in the board frame of a board the
robot placed itself, so the label is what the robot commanded, no simulator truth and no
person. The classes are the cells of a ``bins × bins`` grid of ``step`` around zero; the
prediction is the softmax-weighted mean of the cell centres, so it is not limited to them.

A model file (``classifier.pt``, schema ``cm4rasse.offset-classifier/1``) holds the config,
the weights and ``meta`` (task, dataset, validation figures).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn

from perception.dataset.directory import Dataset
from perception.detector.data import load_image
from perception.detector.model import load_torch, save_torch
from perception.errors import DetectorError
from workcell.errors import ConfigError
from workcell.scene import EYE_IN_HAND

SCHEMA = "cm4rasse.offset-classifier/1"
MODEL_FILE = "classifier.pt"


@dataclass(frozen=True)
class OffsetClassifierConfig:
    """The grid of offset classes, the input size and the optimisation."""

    step: float = 0.003  # m between class centres
    bins: int = 5  # per axis: centres at (k − bins // 2) · step, ±6 mm for 5 × 3 mm
    size: int = 64  # network input side (px)
    epochs: int = 60
    batch_size: int = 16
    lr: float = 2e-3
    brightness: float = 0.3  # ± share of the image's brightness, per training draw
    val_fraction: float = 0.2  # of the placements, held out
    seed: int = 0

    def __post_init__(self) -> None:
        if self.bins < 2 or self.bins % 2 == 0 or not 0 < self.step < 0.05:
            raise ConfigError("bins must be odd and ≥ 3, step in (0, 50) mm")
        if (
            self.size < 16
            or self.size % 8
            or self.epochs < 1
            or self.batch_size < 1
            or not 0 < self.lr < 1
        ):
            raise ConfigError("size a multiple of 8 ≥ 16, epochs and batch_size ≥ 1, lr in (0, 1)")
        if not 0 <= self.val_fraction < 1:
            raise ConfigError("val_fraction must be in [0, 1)")

    @property
    def centres(self) -> np.ndarray:
        """``(bins², 2)`` class centres (m), row-major: x slow, y fast."""
        k = (np.arange(self.bins) - self.bins // 2) * self.step
        return np.stack(np.meshgrid(k, k, indexing="ij"), -1).reshape(-1, 2)

    def label(self, offset_xy: np.ndarray) -> int:
        """The class of a lateral offset: its nearest cell, offsets beyond the grid clipped."""
        i = np.clip(np.rint(np.asarray(offset_xy) / self.step) + self.bins // 2, 0, self.bins - 1)
        return int(i[0] * self.bins + i[1])


def offset_network(cfg: OffsetClassifierConfig) -> nn.Module:
    """Three strided convolutions and two linear layers; no global pooling, which would
    throw away where in the image the hole is."""
    side = cfg.size // 8
    return nn.Sequential(
        nn.Conv2d(3, 16, 5, stride=2, padding=2),
        nn.ReLU(),
        nn.Conv2d(16, 32, 3, stride=2, padding=1),
        nn.ReLU(),
        nn.Conv2d(32, 32, 3, stride=2, padding=1),
        nn.ReLU(),
        nn.Flatten(),
        nn.Linear(32 * side * side, 128),
        nn.ReLU(),
        nn.Linear(128, cfg.bins * cfg.bins),
    )


def to_input(images: list[np.ndarray], size: int) -> torch.Tensor:
    """RGB uint8 images → ``(N, 3, size, size)`` floats in [0, 1]."""
    small = [cv2.resize(im, (size, size), interpolation=cv2.INTER_AREA) for im in images]
    return torch.from_numpy(np.stack(small)).permute(0, 3, 1, 2).float() / 255.0


@dataclass
class OffsetClassifier:
    """A trained classifier: :meth:`predict` the lateral offset ``R_P`` (m, board frame)."""

    cfg: OffsetClassifierConfig
    net: nn.Module
    meta: dict

    def predict(self, image: np.ndarray) -> np.ndarray:
        """The softmax-weighted mean of the class centres for one eye-in-hand image."""
        with torch.no_grad():
            p = torch.softmax(self.net.eval()(to_input([image], self.cfg.size)), -1)[0]
        return p.numpy() @ self.cfg.centres

    def save(self, path: Path) -> None:
        state = {k: v.detach().clone() for k, v in self.net.state_dict().items()}
        save_torch(
            {"schema": SCHEMA, "config": asdict(self.cfg), "state": state, "meta": self.meta},
            Path(path) / MODEL_FILE,
        )

    @staticmethod
    def load(path: Path) -> OffsetClassifier:
        path = Path(path)
        file = path / MODEL_FILE if path.is_dir() else path
        d = load_torch(file, "offset classifier (train one with cm4rasse policy train-classifier)")
        if d.get("schema") != SCHEMA:
            raise DetectorError(f"{file}: schema must be '{SCHEMA}', got {d.get('schema')!r}")
        try:
            cfg = OffsetClassifierConfig(**d["config"])
            net = offset_network(cfg)
            net.load_state_dict(d["state"])
        except (KeyError, TypeError, RuntimeError, ConfigError) as e:
            raise DetectorError(f"{file}: not a usable offset classifier ({e})") from None
        return OffsetClassifier(cfg, net, d.get("meta") or {})


def training_set(dataset: Dataset, cfg: OffsetClassifierConfig):
    """``(images, offsets (N, 2), placement index)`` of every eye-in-hand image."""
    images, offsets, placements = [], [], []
    for s in dataset.samples:
        images.append(load_image(dataset.path(s.images[EYE_IN_HAND])))
        offsets.append(s.offset[:2])
        placements.append(s.placement)
    _, groups = np.unique(np.array(placements), axis=0, return_inverse=True)
    return images, np.array(offsets), groups.ravel()


def _split(groups: np.ndarray, cfg: OffsetClassifierConfig) -> np.ndarray:
    """A boolean mask of the validation images: whole placements, ``val_fraction`` of them."""
    ids = np.unique(groups)
    n_val = int(round(cfg.val_fraction * len(ids)))
    val = np.random.default_rng(cfg.seed).choice(ids, size=n_val, replace=False)
    return np.isin(groups, val)


def _brighten(x: torch.Tensor, amount: float, g: torch.Generator) -> torch.Tensor:
    scale = 1.0 + amount * (2 * torch.rand(len(x), 1, 1, 1, generator=g) - 1)
    return (x * scale).clamp(0, 1)


def fit(net: nn.Module, x: torch.Tensor, y: torch.Tensor, cfg: OffsetClassifierConfig) -> None:
    """Cross-entropy with AdamW, brightness jitter per draw, seeded shuffling."""
    g = torch.Generator().manual_seed(cfg.seed)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=1e-4)
    net.train()
    for _ in range(cfg.epochs):
        order = torch.randperm(len(x), generator=g)
        for i in range(0, len(x), cfg.batch_size):
            b = order[i : i + cfg.batch_size]
            loss = nn.functional.cross_entropy(net(_brighten(x[b], cfg.brightness, g)), y[b])
            opt.zero_grad()
            loss.backward()
            opt.step()


def evaluate(model: OffsetClassifier, images: list[np.ndarray], offsets: np.ndarray) -> dict:
    """Class accuracy and the lateral error of the predicted offset (mm) on ``images``."""
    if not images:
        return {"images": 0}
    predicted = np.array([model.predict(im) for im in images])
    right = [
        model.cfg.label(p) == model.cfg.label(o) for p, o in zip(predicted, offsets, strict=False)
    ]
    error = 1000 * np.linalg.norm(predicted - offsets, axis=1)
    return {
        "images": len(images),
        "accuracy": float(np.mean(right)),
        "error_mm_mean": float(error.mean()),
        "error_mm_p95": float(np.percentile(error, 95)),
    }


def train_offset_classifier(root: Path, out: Path, cfg: OffsetClassifierConfig) -> dict:
    """Train on the dataset at ``root`` (placements held out for validation), save to
    ``out``, return the figures written into the model's ``meta``."""
    dataset = Dataset.load(root)
    images, offsets, groups = training_set(dataset, cfg)
    val = _split(groups, cfg)
    if val.all() or len(images) < 2:
        raise DetectorError(f"{root}: too few placements to train and validate on")
    torch.manual_seed(cfg.seed)
    net = offset_network(cfg)
    train_idx = np.flatnonzero(~val)
    x = to_input([images[i] for i in train_idx], cfg.size)
    y = torch.tensor([cfg.label(offsets[i]) for i in train_idx])
    fit(net, x, y, cfg)
    model = OffsetClassifier(cfg, net, {})
    pick = np.flatnonzero(val)
    model.meta = {
        "task": dataset.task,
        "dataset": str(root),
        "train": evaluate(model, [images[i] for i in train_idx], offsets[train_idx]),
        "val": evaluate(model, [images[i] for i in pick], offsets[pick]),
    }
    model.save(out)
    return model.meta
