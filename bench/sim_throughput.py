"""Simulation throughput: physics, controller and policy steps per second, real-time factor.

One trial as the deployment loop runs it: a contact-free smoothstep approach to 5 mm above the
fit (3 s) and a 0.6 s settle, then a compliant 10 N push until the object is seated (within
0.2 mm of full depth with F_z ≥ 9 N, the c4 condition of eq. A-1) or 4 s have passed. Measured
without cameras and with the eye-in-hand camera rendered at every policy step; each phase is
reported on its own too, since contact inside the bore is the dearest part. The camera renders
at 128 × 128 (the issue's goal) and at 256 × 256 (the size the policy's crops are cut from).
The machine is noisy: each row is the median of ``--repeats`` runs, all of which are printed.
``--ls-iterations 20,100`` compares line-search budgets (``PhysicsConfig.ls_iterations``) side by
side: each repeat runs every budget in turn, in alternating order.

    python bench/sim_throughput.py [--task peg|gear] [--episodes 5] [--repeats 3]
                                   [--eye-in-hand-px 128,256] [--ls-iterations N,...]
                                   [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from importlib.metadata import version

import numpy as np

from workcell.controller import Setpoint
from workcell.maths.spatial import Pose
from workcell.probes import B_CONTACT, K_STIFF, object_above
from workcell.scene import EYE_IN_HAND, BoardMode, PhysicsConfig, SceneConfig
from workcell.task_geometry import TaskKind
from workcell.workcell import Workcell, WorkcellConfig

PUSH = dict(F_d=np.array([0, 0, 10.0, 0, 0, 0]), K=np.array([300.0, 300, 0, 3, 3, 3]), B=B_CONTACT)


def approach_setpoints(w: Workcell) -> list[Setpoint]:
    """One setpoint per policy step: 3 s smoothstep to 5 mm above the fit, 0.6 s settle."""
    entry, _ = w.fit_frames()
    start, goal = w.tcp_pose(), w.tcp_for_object(object_above(entry, 0.005))
    sps = []
    for k in range(15):
        s = min(1.0, (k + 1) / 15)
        s = s * s * (3 - 2 * s)
        sps.append(Setpoint(Pose(start.p + (goal.p - start.p) * s, goal.R), K=K_STIFF))
    return sps + [Setpoint(goal, K=K_STIFF)] * 3


def seated(w: Workcell) -> bool:
    _, seat = w.fit_frames()
    return abs(w.object_pose().p[2] - seat.p[2]) < 0.0002 and w.wrench()[2] >= 9.0


class Meter:
    """Wall and simulated time, policy steps, per phase."""

    def __init__(self) -> None:
        self.wall, self.sim, self.steps = {}, {}, {}

    def step(self, w: Workcell, phase: str, sp: Setpoint, camera_px: int | None) -> None:
        t0, s0 = time.perf_counter(), w.time
        w.step_policy(sp)
        if camera_px:
            w.render(EYE_IN_HAND, camera_px, camera_px)
        for key, d, v in (
            (phase, self.wall, time.perf_counter() - t0),
            (phase, self.sim, w.time - s0),
        ):
            d[key] = d.get(key, 0.0) + v
        self.steps[phase] = self.steps.get(phase, 0) + 1


def run(task: TaskKind, episodes: int, camera_px: int | None, physics: PhysicsConfig) -> dict:
    scene = SceneConfig(task=task, board_mode=BoardMode.FIXTURED, physics=physics)
    cfg = WorkcellConfig(scene=scene)
    meter, successes = Meter(), 0
    with Workcell(cfg) as w:
        for e in range(episodes):
            w.reset((0.5 + 0.02 * e, 0.0, 0.1 * e))
            for sp in approach_setpoints(w):
                meter.step(w, "contact_free", sp, camera_px)
            push = Setpoint(w.tcp_pose(), **PUSH)
            for _ in range(20):
                meter.step(w, "contact_rich", push, camera_px)
                if seated(w):
                    successes += 1
                    break
    wall, sim, steps = (sum(d.values()) for d in (meter.wall, meter.sim, meter.steps))
    ticks = steps * cfg.ticks_per_policy_step
    return {
        "task": str(task),
        "camera": f"eye_in_hand {camera_px}x{camera_px} every policy step" if camera_px else "none",
        "physics_steps_per_s": ticks * cfg.substeps / wall,
        "controller_steps_per_s": ticks / wall,
        "policy_steps_per_s": steps / wall,
        "real_time_factor": sim / wall,
        "rtf_contact_free": meter.sim["contact_free"] / meter.wall["contact_free"],
        "rtf_contact_rich": meter.sim["contact_rich"] / meter.wall["contact_rich"],
        "seated": f"{successes}/{episodes}",
        "physics_hz": 1.0 / cfg.scene.physics.timestep,
        "ls_iterations": physics.ls_iterations,
        "sim_seconds": sim,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", choices=[*map(str, TaskKind), "all"], default="all")
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=3, help="report the median run of each row")
    ap.add_argument("--eye-in-hand-px", default="128,256", help="camera sizes, comma-separated")
    ap.add_argument(
        "--ls-iterations",
        default=str(PhysicsConfig().ls_iterations),
        help="line-search budgets to compare, comma-separated",
    )
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    sizes = [None, *(int(px) for px in args.eye_in_hand_px.split(","))]
    tasks = list(TaskKind) if args.task == "all" else [TaskKind(args.task)]
    budgets = [PhysicsConfig(ls_iterations=int(n)) for n in args.ls_iterations.split(",")]
    rows = []
    for t in tasks:
        for px in sizes:
            runs: list[list[dict]] = [[] for _ in budgets]
            for k in range(args.repeats):  # every budget in turn, the order alternating
                arms = list(zip(runs, budgets, strict=True))
                for arm, physics in arms[:: -1 if k % 2 else 1]:
                    arm.append(run(t, args.episodes, px, physics))
            for arm in runs:
                arm.sort(key=lambda r: r["real_time_factor"])
                rtfs = [r["real_time_factor"] for r in arm]
                rows.append(arm[len(arm) // 2] | {"rtf_all_runs": rtfs})
    meta = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "mujoco": version("mujoco"),
        "date": time.strftime("%Y-%m-%d"),
    }
    print(
        f"{'task':5} {'camera':40} {'ls':>4} {'physics/s':>10} {'ctrl/s':>8} {'policy/s':>9}"
        f" {'RTF':>6}"
        f" {'free':>6} {'contact':>7} seated"
    )
    for r in rows:
        print(
            f"{r['task']:5} {r['camera']:40} {r['ls_iterations']:4d} "
            f"{r['physics_steps_per_s']:10.0f} "
            f"{r['controller_steps_per_s']:8.0f} "
            f"{r['policy_steps_per_s']:9.1f} {r['real_time_factor']:6.1f}"
            f" {r['rtf_contact_free']:6.1f} {r['rtf_contact_rich']:7.1f} {r['seated']}"
            f"  (runs: {', '.join(f'{x:.1f}' for x in r['rtf_all_runs'])})"
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"meta": meta, "rows": rows}, f, indent=2)


if __name__ == "__main__":
    main()
