"""Scene-variation files: validated with the bad field named; an evaluation under one varies
the cell's looks between trials, adds camera noise, and leaves placements and physics alone."""

from __future__ import annotations

import json

import numpy as np
import pytest

from policy.experiments.evaluation import EvalConfig, _slots, run_trial, trial_setup
from policy.task.scene_file import SceneFileError, load_scene
from workcell.scene import EYE_TO_HAND


def test_builtin_scenes_load_and_match_the_taught_workspace() -> None:
    s = load_scene("semi_structured")
    assert s.workspace_size == 0.35 and s.rz_deg == 30.0 and s.variation.distractors == 6
    assert load_scene("clean").variation.camera_noise == 0


@pytest.mark.parametrize(
    "patch, message",
    [
        ({"schema": "x"}, "schema must be"),
        ({"lights": 3}, "unknown field 'lights'"),
        ({"workspace_size": 2.0}, "workspace_size = 2.0 m"),
        ({"rz_deg": 120}, "rz_deg = 120"),
        ({"variation": {"distractors": 99}}, "out of range"),
        ({"variation": {"fog": 1}}, "variation: unknown field 'fog'"),
    ],
)
def test_a_bad_scene_file_names_what_is_wrong(tmp_path, patch, message) -> None:
    d = json.loads(json.dumps(load_scene("semi_structured").to_json()))
    d.update(patch)
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(d))
    with pytest.raises(SceneFileError, match=message):
        load_scene(str(path))


def test_missing_and_malformed_files_get_clear_errors(tmp_path) -> None:
    with pytest.raises(SceneFileError, match="built-in: clean, semi_structured"):
        load_scene(str(tmp_path / "nope.json"))
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(SceneFileError, match="not JSON"):
        load_scene(str(tmp_path / "bad.json"))


@pytest.mark.slow
def test_trials_under_a_scene_vary_looks_but_not_placements_or_physics() -> None:
    plain = EvalConfig(task="peg", trials=2, seed=4)
    varied = EvalConfig(task="peg", trials=2, seed=4, scene="semi_structured")
    spec = plain.spec()
    assert trial_setup(plain, spec, 1) == trial_setup(varied, spec, 1, varied.scene_file())
    slots = _slots(varied)
    cell = slots["cell"]
    images = []
    for i in range(2):
        result = run_trial(
            cell, spec, varied, i, pose_source=slots["pose_source"], variator=slots["variator"]
        )
        assert result.success, result.outcome  # the oracle pose: looks do not matter
        images.append((cell.render(EYE_TO_HAND), cell.render(EYE_TO_HAND)))
    (a1, a2), (b1, _) = images
    assert not np.array_equal(a1, a2)  # camera noise on every image
    assert np.abs(a1.astype(int) - b1.astype(int)).mean() > 5  # another draw per trial
