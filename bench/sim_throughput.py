"""Simulation throughput: physics, controller and policy steps per second, real-time factor.

Runs a representative insertion episode (contact-free approach, then a 10 N compliant push into
the fit) without cameras and with the eye-in-hand camera rendered at every policy step.

    python bench/sim_throughput.py [--task peg|gear] [--episodes 3] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from workcell.controller import Setpoint  # noqa: E402
from workcell.probes import B_CONTACT, K_STIFF, object_above  # noqa: E402
from workcell.scene import EYE_IN_HAND, BoardMode, SceneConfig  # noqa: E402
from workcell.spatial import Pose  # noqa: E402
from workcell.task_geometry import TaskKind  # noqa: E402
from workcell.workcell import Workcell, WorkcellConfig  # noqa: E402


def episode_setpoints(w: Workcell) -> list[Setpoint]:
    """One setpoint per policy step: 3 s smoothstep approach, 0.6 s settle, 4 s 10 N push."""
    entry, _ = w.fit_frames()
    start, goal = w.tcp_pose(), w.tcp_for_object(object_above(entry, 0.005))
    sps = []
    for k in range(15):
        s = min(1.0, (k + 1) / 15)
        s = s * s * (3 - 2 * s)
        sps.append(Setpoint(Pose(start.p + (goal.p - start.p) * s, goal.R), K=K_STIFF))
    sps += [Setpoint(goal, K=K_STIFF)] * 3
    push = Setpoint(
        goal, F_d=np.array([0, 0, 10.0, 0, 0, 0]), K=np.array([300.0, 300, 0, 3, 3, 3]), B=B_CONTACT
    )
    return sps + [push] * 20


def run(task: TaskKind, episodes: int, camera: bool) -> dict:
    cfg = WorkcellConfig(scene=SceneConfig(task=task, board_mode=BoardMode.FIXTURED))
    with Workcell(cfg) as w:
        steps = ticks = 0
        wall = sim = 0.0
        for e in range(episodes):
            w.reset((0.5 + 0.02 * e, 0.0, 0.1 * e))
            sps = episode_setpoints(w)
            t0, s0 = time.perf_counter(), w.time
            for sp in sps:
                w.step_policy(sp)
                if camera:
                    w.render(EYE_IN_HAND)
            wall += time.perf_counter() - t0
            sim += w.time - s0
            steps += len(sps)
            ticks += len(sps) * cfg.ticks_per_policy_step
        physics = ticks * cfg.substeps
        return {
            "task": str(task),
            "camera": "eye_in_hand 128x128 every policy step" if camera else "none",
            "physics_steps_per_s": physics / wall,
            "controller_steps_per_s": ticks / wall,
            "policy_steps_per_s": steps / wall,
            "real_time_factor": sim / wall,
            "physics_hz": 1.0 / cfg.scene.physics.timestep,
            "episodes": episodes,
            "sim_seconds": sim,
        }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", choices=[*map(str, TaskKind), "all"], default="all")
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    tasks = list(TaskKind) if args.task == "all" else [TaskKind(args.task)]
    rows = [run(t, args.episodes, cam) for t in tasks for cam in (False, True)]
    meta = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "mujoco": mujoco.__version__,
        "date": time.strftime("%Y-%m-%d"),
    }
    print(f"{'task':5} {'camera':40} {'physics/s':>10} {'ctrl/s':>8} {'policy/s':>9} {'RTF':>6}")
    for r in rows:
        print(
            f"{r['task']:5} {r['camera']:40} {r['physics_steps_per_s']:10.0f} "
            f"{r['controller_steps_per_s']:8.0f} "
            f"{r['policy_steps_per_s']:9.1f} {r['real_time_factor']:6.1f}"
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"meta": meta, "rows": rows}, f, indent=2)


if __name__ == "__main__":
    main()
