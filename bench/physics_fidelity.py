"""Physics fidelity figures: penetration under 10 N, static stiffness, sensor vs contact truth.

    python bench/physics_fidelity.py [--json OUT]

For each task the held object is pressed onto the board's face beside the fit (F = K·Δx with
K = 500 and 2000 N/m, about 10 N) and into the fit's face misaligned by lead-in + 0.5 mm.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from workcell.controller import Setpoint
from workcell.probes import (
    B_CONTACT,
    depth_below_entry,
    go_above_entry,
    object_board_penetration,
    plate_face,
    push_down,
)
from workcell.scene import BoardMode, SceneConfig
from workcell.spatial import Pose
from workcell.task_geometry import TaskKind
from workcell.workcell import Workcell, WorkcellConfig


def measure(task: TaskKind) -> list[dict]:
    rows = []
    cfg = WorkcellConfig(scene=SceneConfig(task=task, board_mode=BoardMode.FIXTURED))
    with Workcell(cfg) as w:
        for K in (500.0, 2000.0):
            w.reset()
            go_above_entry(w, 0.003, (0.035, 0.0), frame=plate_face(w))
            X0 = w.tcp_pose()
            Xd = Pose(X0.p - np.array([0.0, 0.0, 0.003 + 10.0 / K]), X0.R)
            w.step(Setpoint(Xd, K=np.array([3000.0, 3000.0, K, 80, 80, 80]), B=B_CONTACT), 360)
            F, truth = w.wrench(), w.contact_force_on_tool()
            dx = w.tcp_pose().p[2] - Xd.p[2]
            rows.append(
                {
                    "task": str(task),
                    "case": f"face, K={K:.0f} N/m",
                    "force_N": float(F[2]),
                    "force_over_K_dx": float(F[2] / (K * dx)),
                    "sensor_error_pct": float(
                        100 * np.linalg.norm(F[:3] - truth) / np.linalg.norm(truth)
                    ),
                    "penetration_mm": 1000 * object_board_penetration(w),
                }
            )
        w.reset()
        go_above_entry(w, 0.003, (cfg.scene.slave.fit.lead_in + 0.0005, 0.0))
        push_down(w, 10.0, K_lateral=20000.0, seconds=2.0, K_rot=60.0)
        rows.append(
            {
                "task": str(task),
                "case": "misaligned lead-in + 0.5 mm, 10 N",
                "force_N": float(w.wrench()[2]),
                "depth_mm": 1000 * depth_below_entry(w),
                "penetration_mm": 1000 * object_board_penetration(w),
            }
        )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    rows = [r for t in TaskKind for r in measure(t)]
    for r in rows:
        print(
            " · ".join(f"{k}={v:.4f}" if isinstance(v, float) else f"{k}={v}" for k, v in r.items())
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()
