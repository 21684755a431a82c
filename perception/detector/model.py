"""A trained detector: eq. 2 on a camera image, and its model file.

The model file (``HOME/models/NAME/model.pt``, schema ``cm4rasse.detector/1``) holds the
network's weights, the :class:`DetectorConfig` that makes the network, and how it was made
(data, training config, initial weights). Loading checks all of it and says what is wrong
with a missing, truncated or foreign file.
"""

from __future__ import annotations

import functools
import os
import warnings
from pathlib import Path

import numpy as np
import torch

from perception.detector.data import input_affine, to_tensor, warp
from perception.detector.network import STRIDE, CenterNetLite, DetectorConfig
from perception.detector.targets import Detection, decode
from perception.errors import DetectorError

SCHEMA = "cm4rasse.detector/1"
MODEL_FILE = "model.pt"


def save_torch(obj: object, path: Path) -> None:
    """``torch.save`` that a reader sees whole or not at all (temporary file, then rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        torch.save(obj, tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def load_torch(path: Path, what: str) -> dict:
    """A dict saved by :func:`save_torch`, or a :class:`DetectorError` naming the problem."""
    try:
        d = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise DetectorError(f"{path}: no such {what}") from None
    except Exception as e:  # torch raises many kinds for a damaged file
        raise DetectorError(f"{path}: not a readable {what} ({type(e).__name__}: {e})") from None
    if not isinstance(d, dict):
        raise DetectorError(f"{path}: not a {what}")
    return d


def best_per_class(
    detections: list[Detection], classes: tuple[str, ...], min_score: float
) -> dict[str, Detection]:
    """Class name → its highest-scoring detection at or above ``min_score`` (detections come
    best first)."""
    best: dict[str, Detection] = {}
    for d in detections:
        if d.score >= min_score:
            best.setdefault(classes[d.cls], d)
    return best


class Detector:
    """A network in evaluation mode with its config: images in, detections in image pixels."""

    def __init__(self, cfg: DetectorConfig, net: CenterNetLite | None = None, meta=None) -> None:
        self.cfg = cfg
        self.net = (net or CenterNetLite(cfg)).eval()
        self.meta = meta or {}
        self._to_image = np.linalg.inv(np.vstack([input_affine(cfg), [0, 0, 1]]))[:2]

    @torch.no_grad()
    def detect(self, image: np.ndarray, min_score: float = 0.01) -> list[Detection]:
        """Eq. 2 on one RGB image ``(H, W, 3)``: detections best first, boxes in image px."""
        return self.detect_batch([image], min_score)[0]

    @functools.cached_property
    def inference_net(self) -> torch.nn.Module:
        """The network frozen by TorchScript for inference: batch norm folded into the
        convolutions, weights prepacked as constants. The same outputs to float precision, and
        about 3 ms (18 %) faster on the 448 × 448 global view (``bench/detector_inference.py``).
        TorchScript is deprecated from torch 2.13 on (pinned here) but works; should it go, the
        eager ``self.net`` gives the same detections, slower."""
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            return torch.jit.freeze(torch.jit.script(self.net.eval()))

    @torch.no_grad()
    def detect_batch(self, images: list[np.ndarray], min_score: float = 0.01):
        M = input_affine(self.cfg)
        heat, size, offset = self.inference_net(to_tensor([warp(im, self.cfg, M) for im in images]))
        return [
            [self._in_image(d) for d in dets]
            for dets in decode(heat, size, offset, STRIDE, max_objects=20, min_score=min_score)
        ]

    def _in_image(self, d: Detection) -> Detection:
        A = self._to_image
        u0, v0 = A[:, :2] @ d.box[:2] + A[:, 2]
        u1, v1 = A[:, :2] @ d.box[2:] + A[:, 2]
        return Detection(d.cls, d.score, (float(u0), float(v0), float(u1), float(v1)))

    def best_per_class(self, image: np.ndarray, min_score: float) -> dict[str, Detection]:
        """The highest-scoring detection of each class at or above ``min_score``."""
        return best_per_class(self.detect(image, min_score), self.cfg.classes, min_score)

    # ------------------------------------------------------------------ model file
    def save(self, path: Path) -> None:
        state = {k: v.detach().clone() for k, v in self.net.state_dict().items()}
        save_torch(
            {"schema": SCHEMA, "config": self.cfg.to_json(), "state": state, "meta": self.meta},
            path,
        )

    @staticmethod
    def load(path: Path) -> Detector:
        path = Path(path)
        if path.is_dir():
            path = path / MODEL_FILE
        d = load_torch(path, "detector model (train one with cm4rasse detector train)")
        if d.get("schema") != SCHEMA:
            raise DetectorError(f"{path}: schema must be '{SCHEMA}', got {d.get('schema')!r}")
        cfg = DetectorConfig.from_json(d.get("config") or {})
        net = CenterNetLite(cfg)
        try:
            net.load_state_dict(d["state"])
        except (KeyError, RuntimeError) as e:
            raise DetectorError(f"{path}: weights do not fit the config ({e})") from None
        return Detector(cfg, net, d.get("meta"))
