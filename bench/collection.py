"""Embodied data collection (eq. 9): simulated and wall-clock seconds per sample, and how far
the board lies from where the robot believes it put it; Table I's calibration STDs on the
embodied dataset next to a staged one (board teleported) with the same plan and variation;
and why the handle is gripped across its thickness (the board's turn in the hand, both ways).

    python bench/collection.py [--task peg] [--points 12] [--poses 4] [--seeds 5]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from calibration_std import FIGURES, std_rows
from PIL import Image

from perception.dataset.collection_plan import plan_collection, write_staged_dataset
from perception.dataset.directory import Dataset
from policy.experiments.embodied_collection import (
    CollectionConfig,
    collect,
    collection_cell,
    placement_errors,
)
from policy.skills.deployment import SafetyLimits
from policy.skills.pick_place import Grip, MotionConfig, Move, raised
from policy.skills.skill_graph import SkillGraph
from policy.task.scene_file import load_scene
from policy.task.task_spec import load_builtin
from policy.task.teaching import HANDLE_GRASP
from workcell.controller import Setpoint
from workcell.maths.spatial import Pose
from workcell.scene import EYE_IN_HAND, EYE_TO_HAND
from workcell.task_geometry import TaskKind
from workcell.workcell import TOOL_DOWN

RESULTS = Path("bench/results")


def grasp_turn(task: TaskKind, grasp: np.ndarray) -> tuple[float, float]:
    """Grip the board at its start pose with ``grasp`` (tool orientation in the board frame),
    lift it by 8 cm: how far it moved (mm) and turned (deg) in the hand."""
    cfg = CollectionConfig(1, 1, motion=MotionConfig(open_stroke=0.75))
    with collection_cell(task, cfg) as cell:
        cell.reset(cfg.start)
        cell.set_object_pose(Pose(np.array([0.1, 0.35, 0.01]), np.eye(3)))  # put aside
        ctx = SimpleNamespace(
            cell=cell,
            motion=cfg.motion,
            holding=None,
            contacts={},
            grip_ref=None,
            limits=SafetyLimits(),
            peak_force=0.0,
        )
        handle = cell.board_pose() @ Pose(np.zeros(3), grasp)
        nodes = [
            Grip("open", False, "object"),
            Move("over", lambda c: handle, approach=cfg.motion.lift),
            Grip("grip", True, "board"),
            Move("lift", lambda c: raised(handle, cfg.motion.lift), precise=False),
        ]
        SkillGraph(nodes).run(ctx, clock=lambda: cell.time)
        cell.step_policy(Setpoint(cell.tcp_pose()))  # hang still for a moment
        dp, dr = ctx.grip_ref.distance(cell.tcp_pose().inverse() @ cell.board_pose())
        return 1e3 * dp, float(np.degrees(dr))


def embodied(root: Path, task: TaskKind, m: int, n: int, variation) -> tuple[Dataset, dict]:
    cfg = CollectionConfig(m, n, seed=0, variation=variation)
    t0 = time.perf_counter()
    dataset = collect(root, load_builtin(task), cfg, root.parent / "collection.mcap")
    wall = time.perf_counter() - t0
    k = len(dataset.samples)
    return dataset, {
        "sim_s_per_sample": dataset.collection["sim_time"] / k,
        "wall_s_per_sample": wall / k,
        **placement_errors(dataset),
    }


def staged(root: Path, task: TaskKind, m: int, n: int, variation) -> Dataset:
    spec = load_builtin(task)
    plan = plan_collection(spec.s_uncon.bounds, m, n, seed=0)
    with collection_cell(task, CollectionConfig(m, n, variation=variation)) as cell:
        return write_staged_dataset(root, cell, plan, spec.key_poses["bottleneck"], 0, variation)


def montage(dataset: Dataset, out: Path, count: int = 4) -> None:
    """The first ``count`` placements' first samples: eye-to-hand above, eye-in-hand below."""
    step = max(1, len(dataset.samples) // count)
    picks = dataset.samples[::step][:count]
    sheet = Image.new("RGB", (320 * count, 240 + 256), "white")
    for i, s in enumerate(picks):
        eth = Image.open(dataset.path(s.images[EYE_TO_HAND])).resize((320, 240))
        sheet.paste(eth, (320 * i, 0))
        sheet.paste(Image.open(dataset.path(s.images[EYE_IN_HAND])), (320 * i + 32, 240))
    sheet.save(out)


def _table(rows: list[dict]) -> None:
    columns = [f"{part}.{f}" for part in ("manual", "all") for f in FIGURES]
    print(f"| dataset | k | {' | '.join(columns)} |")
    print("|---" * (2 + len(columns)) + "|")
    for r in rows:
        cells = " | ".join(f"{r[c][0]:.2f} ± {r[c][1]:.2f}" for c in columns)
        print(f"| {r['dataset']} | {r['k']} | {cells} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", choices=list(map(str, TaskKind)), default="peg")
    ap.add_argument("--points", type=int, default=12)
    ap.add_argument("--poses", type=int, default=4)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--ks", type=int, nargs="+", default=[8, 19, 38])
    args = ap.parse_args()
    task, m, n = TaskKind(args.task), args.points, args.poses
    variation = load_scene("semi_structured").variation
    turn = {
        name: grasp_turn(TaskKind.PEG, R)
        for name, R in (("across the handle", HANDLE_GRASP), ("along the handle", TOOL_DOWN))
    }
    with tempfile.TemporaryDirectory() as tmp:
        ds, figures = embodied(Path(tmp) / "embodied", task, m, n, variation)
        RESULTS.mkdir(parents=True, exist_ok=True)
        montage(ds, RESULTS / "collection_samples.png")
        rows = [{"dataset": "embodied", **r} for r in std_rows(ds, args.ks, args.seeds, ("fps",))]
        st = staged(Path(tmp) / "staged", task, m, n, variation)
        rows += [{"dataset": "staged", **r} for r in std_rows(st, args.ks, args.seeds, ("fps",))]
    result = {
        "task": args.task,
        "points": m,
        "poses": n,
        "seeds": args.seeds,
        "collection": figures,
        "grasp_turn": turn,
        "table_I": rows,
    }
    (RESULTS / "collection.json").write_text(json.dumps(result, indent=1) + "\n")
    print(f"{args.task}: {m} × {n} = {m * n} embodied samples, semi-structured variation")
    print(json.dumps(figures, indent=1))
    for name, (dp, dr) in turn.items():
        print(f"2 kg board gripped {name}, lifted 8 cm: {dp:.2f} mm, {dr:.2f}° in the hand")
    _table(rows)


if __name__ == "__main__":
    main()
