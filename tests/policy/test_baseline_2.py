"""Baseline 2 as the paper defines it: the taught pose, the eye-in-hand classifier's
correction at the bottleneck, then the spiral search."""

from __future__ import annotations

import math

import numpy as np
import pytest

from policy.experiments.evaluation import EvalConfig, _cell, run_trial, trial_setup
from policy.skills.baselines import SpiralSearch, TaughtPose
from policy.task.task_spec import load_builtin
from workcell.errors import ConfigError
from workcell.task_geometry import TaskKind


class KnownOffset:
    """A classifier that reads the tool's true offset from the bottleneck (set per trial):
    what a perfect eye-in-hand classifier would say, to check the correction's geometry."""

    def __init__(self, scale: float) -> None:
        self.scale, self.offset = scale, np.zeros(2)

    def predict(self, image: np.ndarray) -> np.ndarray:
        assert image.ndim == 3  # it is shown the hand camera's image
        return self.scale * self.offset


def _seated(scale: float, trials: range, seed: int = 3) -> list[bool]:
    """Classroom trials (board fixtured where it was taught) 5 mm off, past the spiral's reach
    in its step budget; the classifier says ``scale`` × the true offset."""
    cfg = EvalConfig(
        task="peg",
        method="b2",
        pose_source="taught",
        model="stand-in",
        error_mm=5.0,
        trials=len(trials),
        seed=seed,
        cell="classroom",
    )
    spec, classifier = load_builtin(TaskKind.PEG), KnownOffset(scale)
    residual = SpiralSearch(name="b2", classifier=classifier)
    out = []
    with _cell(cfg, spec) as cell:
        for i in trials:
            _, direction = trial_setup(cfg, spec, i)
            classifier.offset = 0.005 * np.array([math.cos(direction), math.sin(direction)])
            r = run_trial(cell, spec, cfg, i, residual=residual, pose_source=TaughtPose())
            out.append(r.success)
    return out


@pytest.mark.slow
def test_the_classifiers_offset_corrects_the_taught_pose():
    """With the true offset the peg seats; with none, the spiral alone does not get there."""
    assert sum(_seated(1.0, range(4))) >= 3
    assert sum(_seated(0.0, range(4))) <= 1


def test_b2_is_the_taught_pose_with_a_classifier():
    with pytest.raises(ConfigError, match="taught pose"):
        EvalConfig(task="peg", method="b2", model="m", pose_source="oracle")
    with pytest.raises(ConfigError, match="need their model"):
        EvalConfig(task="peg", method="b2", pose_source="taught")
    with pytest.raises(ConfigError, match="taught pose"):
        EvalConfig(task="peg", method="spiral", pose_source="taught")
    spec = load_builtin(TaskKind.PEG)
    x, y, _, _, _, rz = TaughtPose().estimate(None, spec).to_xyzrpy()
    assert (x, y, rz) == pytest.approx((0.5, 0.0, 0.0))  # S_uncon's centre, as taught


@pytest.mark.slow
def test_a_model_that_does_not_load_stops_a_pool_of_workers_with_its_error(tmp_path):
    """A worker that cannot build its trials raises in the parent: a pool whose initializer
    raised would start new workers for ever."""
    from perception.errors import DetectorError
    from policy.experiments.evaluation import run_trials

    cfg = EvalConfig(
        task="peg", method="b2", pose_source="taught", model=str(tmp_path / "none"), trials=4
    )
    with pytest.raises(DetectorError, match="no such offset classifier"):
        list(run_trials(cfg, workers=2))
