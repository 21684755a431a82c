"""The fit's free lateral play is the declared gap within 10 % (issue 21, item 6), from the
bore's primitives and in the MuJoCo scene, and the probe reads a wider bore as wider."""

from __future__ import annotations

import math

import numpy as np
import pytest

from workcell.errors import ConfigError
from workcell.probes import analytic_play, fit_axis_polygon, probe_angles, probe_play
from workcell.scene import SceneConfig
from workcell.task_geometry import AxisPolygon, FitGeometry, TaskKind, ring_boxes

#: The goal: the largest free play ≤ 0.125 mm (the declared 0.114 mm + 10 %).
LIMIT = 0.125e-3
TASKS = pytest.mark.parametrize("task", list(TaskKind), ids=str)


@TASKS
def test_built_bore_plays_within_the_limit(task: TaskKind) -> None:
    """From the primitives: the play is the declared gap across the flats and gap / cos(π/n)
    across the corners, which is ≤ 0.125 mm."""
    cfg = SceneConfig(task=task)
    fit = cfg.slave.fit
    profile = analytic_play(cfg, 48)
    assert profile.play.min() == pytest.approx(fit.gap, abs=1e-9)
    assert fit_axis_polygon(cfg).largest_play() == pytest.approx(fit.largest_play, abs=1e-9)
    assert fit.largest_play <= LIMIT


def test_largest_play_is_the_maximum_over_all_directions() -> None:
    """``largest_play`` is exact: no sampled direction plays more, and the densest sampling
    comes within a nanometre; a square ring plays √2 × its gap across the corners."""
    ring = ring_boxes(0.004, 0.006, 0.0, 0.01, 13)
    polygon = AxisPolygon.of(ring, 0.0039)
    sampled = [polygon.play(a) for a in np.linspace(0.0, math.pi, 20001)]
    assert max(sampled) <= polygon.largest_play() + 1e-12
    assert max(sampled) == pytest.approx(polygon.largest_play(), abs=1e-9)
    square = AxisPolygon.of(ring_boxes(0.004, 0.006, 0.0, 0.01, 4), 0.0039)
    assert square.largest_play() == pytest.approx(0.0002 * math.sqrt(2.0), rel=1e-9)


@TASKS
def test_probe_in_the_scene_plays_within_the_limit(task: TaskKind) -> None:
    """MuJoCo, 16 directions: every play ≤ 0.125 mm, each within 1 µm of the primitives'."""
    cfg = SceneConfig(task=task)
    probe = probe_play(cfg, 16)
    assert len(probe.play) == 8
    assert probe.play.max() <= LIMIT
    np.testing.assert_allclose(probe.play, analytic_play(cfg, 16).play, atol=1e-6)
    assert probe.penetration < 1e-6


@TASKS
def test_probe_reads_a_wider_bore_as_wider(task: TaskKind) -> None:
    """A scene built with an 8.2 mm bore (0.214 mm gap) reads its play, over the limit."""
    cfg = SceneConfig(task=task, fit=FitGeometry(hole_diameter=0.0082))
    probe = probe_play(cfg, 16)
    assert probe.play.max() > LIMIT
    assert probe.play.max() == pytest.approx(cfg.slave.fit.largest_play, abs=1e-6)


@pytest.mark.parametrize("directions", [8, 17])
def test_probe_needs_an_even_number_of_at_least_16_directions(directions: int) -> None:
    with pytest.raises(ConfigError):
        probe_angles(directions)
