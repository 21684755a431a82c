import os
import shutil
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture(scope="session")
def _staged_dataset(tmp_path_factory) -> Path:
    from perception.collection import plan_collection, write_staged_dataset
    from policy.task_spec import load_builtin
    from workcell.scene import BoardMode, SceneConfig
    from workcell.task_geometry import TaskKind
    from workcell.workcell import Workcell, WorkcellConfig

    spec = load_builtin(TaskKind.PEG)
    s = spec.s_uncon
    plan = plan_collection(((s.x.lo, s.x.hi), (s.y.lo, s.y.hi), (s.rz.lo, s.rz.hi)), 6, 2)
    root = tmp_path_factory.mktemp("staged") / "d"
    with Workcell(WorkcellConfig(scene=SceneConfig(board_mode=BoardMode.FREE))) as cell:
        write_staged_dataset(root, cell, plan, spec.key_poses["bottleneck"])
    return root


@pytest.fixture
def staged_dataset(_staged_dataset):
    """``copy(home, name)``: a small staged peg dataset (6 placements × 2 offsets, with ground
    truth) copied to ``home/datasets/name``, rendered once per session."""

    def copy(home: Path, name: str = "d") -> Path:
        return Path(shutil.copytree(_staged_dataset, Path(home) / "datasets" / name))

    return copy
