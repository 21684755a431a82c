"""``cm4rasse label --simulated``, ``calibrate`` and ``autolabel`` on a workspace dataset, and
their refusals when inputs are missing or malformed."""

from __future__ import annotations

import json

import pytest

from perception.collection import plan_collection, write_staged_dataset
from policy.task_spec import load_builtin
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
    rc, _, err = run(home, capsys, "calibrate", "--dataset", "none")
    assert rc == 1 and "no such dataset manifest (collect one first)" in err
    rc, _, err = run(home, capsys, "calibrate", "--dataset", "d")
    assert rc == 1 and "labels/manual.json: no such label file" in err
    rc, _, err = run(home, capsys, "autolabel", "--dataset", "d")
    assert rc == 1 and "run cm4rasse calibrate first" in err
    rc, _, err = run(home, capsys, "label", "--dataset", "d")
    assert rc == 2 and "browser labelling page" in err


def test_label_calibrate_autolabel(home, capsys) -> None:
    rc, out, _ = run(home, capsys, "label", "--dataset", "d", "--simulated", "--k", "6", "--json")
    assert rc == 0 and len(json.loads(out)["images"]["eye_to_hand"]) == 6
    rc, out, _ = run(home, capsys, "calibrate", "--dataset", "d", "--json")
    std = json.loads(out)["std"]
    assert rc == 0 and std["all"]["cTr_px"] < 3.0 and std["all"]["J_px"] < 3.0
    rc, out, _ = run(home, capsys, "autolabel", "--dataset", "d", "--json")
    assert rc == 0 and json.loads(out)["images"] == {"train": 10, "val": 2}
    assert (home / "datasets/d/export/global/coco/val.json").exists()
    labels = home / "datasets/d/labels/manual.json"
    d = json.loads(labels.read_text())
    first = next(iter(d["images"]))
    d["images"][first]["size"] = "640x480"
    labels.write_text(json.dumps(d))
    rc, _, err = run(home, capsys, "calibrate", "--dataset", "d")
    assert rc == 1 and f"images['{first}'].size must be 2 integers" in err
