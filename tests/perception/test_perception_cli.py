"""``cm4rasse dataset label``, ``dataset calibrate`` and ``dataset autolabel`` on a workspace
dataset, and their refusals when inputs are missing or malformed."""

from __future__ import annotations

import json

import pytest

from perception.dataset.collection_plan import plan_collection, write_staged_dataset
from policy.task.task_spec import load_builtin
from server.cli import main
from workcell.scene import BoardMode, SceneConfig
from workcell.task_geometry import TaskKind
from workcell.workcell import Workcell, WorkcellConfig

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def home(tmp_path_factory):
    home = tmp_path_factory.mktemp("home")
    spec = load_builtin(TaskKind.PEG)
    s = spec.s_uncon
    plan = plan_collection(((s.x.lo, s.x.hi), (s.y.lo, s.y.hi), (s.rz.lo, s.rz.hi)), 6, 2)
    with Workcell(WorkcellConfig(scene=SceneConfig(board_mode=BoardMode.FREE))) as cell:
        write_staged_dataset(home / "datasets" / "d", cell, plan, spec.key_poses["bottleneck"])
    return home


def run(home, capsys, *argv: str) -> tuple[int, str, str]:
    rc = main(["--home", str(home), *argv])
    out, err = capsys.readouterr()
    return rc, out, err


def test_steps_refuse_missing_inputs(home, capsys) -> None:
    rc, _, err = run(home, capsys, "dataset", "calibrate", "--dataset", "none")
    assert rc == 1 and "no such dataset manifest (collect one first)" in err
    rc, _, err = run(home, capsys, "dataset", "calibrate", "--dataset", "d")
    assert rc == 1 and "labels/manual.json: no such label file" in err
    rc, _, err = run(home, capsys, "dataset", "autolabel", "--dataset", "d")
    assert rc == 1 and "run cm4rasse dataset calibrate first" in err
    rc, _, err = run(home, capsys, "dataset", "label", "--dataset", "d", "--no-simulated")
    assert rc == 2 and "manual labels come from the dashboard's Labelling page" in err


def test_label_calibrate_autolabel(home, capsys) -> None:
    rc, out, _ = run(
        home, capsys, "dataset", "label", "--dataset", "d", "--simulated", "--k", "6", "--json"
    )
    assert rc == 0 and len(json.loads(out)["images"]["eye_to_hand"]) == 6
    rc, out, _ = run(home, capsys, "dataset", "calibrate", "--dataset", "d", "--json")
    std = json.loads(out)["std"]
    assert rc == 0 and std["all"]["cTr_px"] < 3.0 and std["all"]["J_px"] < 3.0
    rc, out, _ = run(home, capsys, "dataset", "autolabel", "--dataset", "d", "--json")
    assert rc == 0 and json.loads(out)["images"] == {"train": 10, "val": 2}
    assert (home / "datasets/d/export/global/coco/val.json").exists()
    labels = home / "datasets/d/labels/manual.json"
    d = json.loads(labels.read_text())
    first = next(iter(d["images"]))
    d["images"][first]["size"] = "640x480"
    labels.write_text(json.dumps(d))
    rc, _, err = run(home, capsys, "dataset", "calibrate", "--dataset", "d")
    assert rc == 1 and f"images['{first}'].size must be 2 integers" in err


def test_a_refit_is_kept_only_where_it_agrees_with_the_clicks(home, monkeypatch, tmp_path):
    """Self-calibration on a detector's boxes: exact boxes refit every map better than the
    clicks do, and are kept; boxes 6 px off disagree with the clicks and are refused, so the
    clicks' maps stay."""
    import shutil

    import numpy as np

    from perception.calibration.calibration_file import CALIBRATION, Calibration
    from perception.detector import model as detector
    from perception.detector.targets import Detection
    from perception.labelling.autolabel import ATTENTION_CLASSES, GLOBAL_CLASSES, true_boxes
    from perception.workflow import labelling_steps as workflow
    from workcell.scene import EYE_TO_HAND

    root = home / "datasets" / "selfcal"
    shutil.copytree(home / "datasets" / "d", root)
    workflow.label_simulated(root, k=8)
    clicks = workflow.calibrate_dataset(root)["std"]["all"]
    first = Calibration.load(root / CALIBRATION)
    monkeypatch.setattr(detector.Detector, "load", staticmethod(lambda path: path))

    def detector_off_by(shift: float):
        def best_boxes(_, dataset, camera, min_score, tick):
            names = GLOBAL_CLASSES if camera == EYE_TO_HAND else ATTENTION_CLASSES
            found = []
            for s in dataset.samples:
                boxes = true_boxes(s.truth[camera])
                found.append(
                    {
                        names[b.cls]: Detection(
                            b.cls, 1.0, (b.u0 + shift, b.v0 + shift, b.u1 + shift, b.v1 + shift)
                        )
                        for b in boxes
                    }
                )
                tick()
            return found

        return best_boxes

    monkeypatch.setattr(workflow, "_best_boxes", detector_off_by(0.0))
    exact = workflow.refine_calibration(root, "g", "a", out=tmp_path / "exact.json")
    assert all(v["kept"] for v in exact["refined_with"]["agreement"].values())
    assert exact["std"]["all"]["cTr_px"] < 0.1 < clicks["cTr_px"]
    assert exact["std"]["all"]["J_px"] < 0.1 < clicks["J_px"]
    monkeypatch.setattr(workflow, "_best_boxes", detector_off_by(6.0))
    off = workflow.refine_calibration(root, "g", "a", out=tmp_path / "off.json")
    assert not any(v["kept"] for v in off["refined_with"]["agreement"].values())
    kept = Calibration.load(tmp_path / "off.json")
    np.testing.assert_array_equal(kept.eye_to_hand.cTr.matrix, first.eye_to_hand.cTr.matrix)
    np.testing.assert_array_equal(kept.J.matrix, first.J.matrix)
    assert kept.refined_with["maps"] == {"eye_to_hand": "clicks", "J": "clicks"}
    assert Calibration.load(tmp_path / "exact.json").refined_with["maps"] == {
        "eye_to_hand": "g",
        "J": "a",
    }
    # Four clicks per camera cannot tell a good refit from a bad one: none is used.
    workflow.label_simulated(root, k=4)
    workflow.calibrate_dataset(root)
    monkeypatch.setattr(workflow, "_best_boxes", detector_off_by(0.0))
    few = workflow.refine_calibration(root, "g", "a", out=tmp_path / "few.json")
    for verdict in few["refined_with"]["agreement"].values():
        assert not verdict["kept"] and "too few clicks" in verdict["why"]
