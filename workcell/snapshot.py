"""Camera snapshots at the home and bottleneck poses (``cm4rasse snapshot``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from workcell.maths.spatial import Pose
from workcell.probes import BOTTLENECK_CLEARANCE
from workcell.scene import EYE_IN_HAND, EYE_TO_HAND, BoardMode, SceneConfig
from workcell.task_geometry import TaskKind
from workcell.workcell import Workcell, WorkcellConfig


def nominal_bottleneck(w: Workcell, clearance: float = BOTTLENECK_CLEARANCE) -> Pose:
    """TCP pose with the held object aligned, ``clearance`` above the fit's true entry.

    A stand-in until a task spec is taught (policy/ derives the real one from taught poses).
    """
    entry, _ = w.fit_frames()
    return w.tcp_for_object(entry @ Pose(np.array([0.0, 0.0, clearance]), np.eye(3)))


def write_snapshots(
    out: Path,
    task: TaskKind,
    board_xyrz: tuple[float, float, float] = (0.5, 0.0, 0.3),
    eih_size: int = 256,
) -> list[Path]:
    """Render both cameras at home and at the bottleneck pose; returns the PNG paths."""
    out.mkdir(parents=True, exist_ok=True)
    cfg = WorkcellConfig(scene=SceneConfig(task=task, board_mode=BoardMode.FREE))
    paths: list[Path] = []
    with Workcell(cfg) as w:
        w.reset(board_xyrz)
        for pose_name in ("home", "bottleneck"):
            if pose_name == "bottleneck":
                w.teleport_tcp(nominal_bottleneck(w))
            for cam, size in ((EYE_TO_HAND, None), (EYE_IN_HAND, eih_size)):
                img = w.render(cam, size, size) if size else w.render(cam)
                path = out / f"{task}_{pose_name}_{cam}.png"
                Image.fromarray(img).save(path)
                paths.append(path)
    return paths
