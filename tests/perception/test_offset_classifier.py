"""Baseline 2's eye-in-hand offset classifier: the class grid, learning where a hole is in
the image, and its model file."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from perception.errors import DetectorError
from perception.offset_classifier import (
    OffsetClassifier,
    OffsetClassifierConfig,
    evaluate,
    fit,
    offset_network,
    to_input,
)
from workcell.errors import ConfigError

CFG = OffsetClassifierConfig(epochs=25, size=32, seed=1)
torch.set_num_threads(1)  # one per test worker: oversubscribed, the training takes 50× longer


def test_the_grid_of_offset_classes():
    c = OffsetClassifierConfig()
    assert c.centres.shape == (25, 2)
    assert np.allclose(c.centres[c.label(np.zeros(2))], 0)
    assert np.allclose(c.centres[c.label(np.array([0.0061, -0.0059]))], [0.006, -0.006])
    assert c.label(np.array([0.02, 0.02])) == 24  # beyond the grid: its corner
    assert c.label(np.array([0.0014, -0.0016])) == c.label(np.array([0.0, -0.003]))
    for bad in (dict(bins=4), dict(step=0.0), dict(size=30), dict(val_fraction=1.0)):
        with pytest.raises(ConfigError):
            OffsetClassifierConfig(**bad)


def _view(offset: np.ndarray, rng: np.random.Generator, side: int = 64) -> np.ndarray:
    """A hand camera's image of a dark hole on a grey board: the hole moves against the
    tool's offset (8 px per 3 mm), the light and the noise vary."""
    image = np.full((side, side, 3), 150.0) * rng.uniform(0.7, 1.3)
    v, u = np.mgrid[0:side, 0:side]
    cu, cv = side / 2 - offset[0] * 8 / 0.003, side / 2 - offset[1] * 8 / 0.003
    image[(u - cu) ** 2 + (v - cv) ** 2 < 30] = 30
    return np.clip(image + rng.normal(0, 6, image.shape), 0, 255).astype(np.uint8)


def _draws(n: int, seed: int) -> tuple[list[np.ndarray], np.ndarray]:
    rng = np.random.default_rng(seed)
    offsets = rng.uniform(-0.0065, 0.0065, (n, 2))
    return [_view(o, rng) for o in offsets], offsets


def test_it_learns_where_the_hole_is_and_predicts_between_the_classes():
    torch.manual_seed(CFG.seed)
    net = offset_network(CFG)
    images, offsets = _draws(300, 0)
    y = torch.tensor([CFG.label(o) for o in offsets])
    fit(net, to_input(images, CFG.size), y, CFG)
    model = OffsetClassifier(CFG, net, {"task": "peg"})
    held_out = evaluate(model, *_draws(60, 1))
    assert held_out["accuracy"] >= 0.7, held_out
    assert held_out["error_mm_mean"] <= 1.5, held_out  # half a class is 1.5 mm


def test_the_model_file_round_trip_and_bad_files(tmp_path):
    net = offset_network(CFG)
    model = OffsetClassifier(CFG, net, {"task": "gear"})
    model.save(tmp_path)
    loaded = OffsetClassifier.load(tmp_path)
    image = _draws(1, 2)[0][0]
    assert np.allclose(loaded.predict(image), model.predict(image))
    assert loaded.meta == {"task": "gear"} and loaded.cfg == CFG
    with pytest.raises(DetectorError, match="no such offset classifier"):
        OffsetClassifier.load(tmp_path / "missing")
    (tmp_path / "classifier.pt").write_bytes(b"not torch")
    with pytest.raises(DetectorError, match="not a readable offset classifier"):
        OffsetClassifier.load(tmp_path)
