"""Physics fidelity figures (issue 2): penetration under 10 N (ours and MuJoCo's default
contact parameters), static stiffness, sensor vs contact truth, misaligned and aligned
insertion, step overshoot, sensor reading in free motion.

    python bench/physics_fidelity.py [--json OUT]

For each task the held object is pressed onto the board's face beside the fit (F = K·Δx with
K = 500 and 2000 N/m, about 10 N), once more with MuJoCo's default solref/solimp on every geom;
into the fit's face misaligned by lead-in + 0.5 mm and by the chamfer + 0.5 mm; into the fit
aligned within 0.03 mm with lateral compliance. In free space: a 20 mm step in X_d (K = 800
and 3000 N/m), and a 150 mm smoothstep move, straight and while turning the tool by 62°.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from workcell.controller import Setpoint
from workcell.maths.spatial import Pose
from workcell.probes import (
    B_CONTACT,
    depth_below_entry,
    free_motion_peak_force,
    go_above_entry,
    object_board_penetration,
    plate_face,
    push_down,
    step_response,
)
from workcell.scene import BoardMode, SceneConfig
from workcell.task_geometry import TaskKind
from workcell.workcell import Workcell, WorkcellConfig

MUJOCO_DEFAULT_SOLREF = (0.02, 1.0)
MUJOCO_DEFAULT_SOLIMP = (0.9, 0.95, 0.001, 0.5, 2.0)


def press_face(w: Workcell, task: TaskKind, K: float, case: str) -> dict:
    """Press the object on the board's face beside the fit with ``K`` (about 10 N)."""
    w.reset()
    go_above_entry(w, 0.003, (0.035, 0.0), frame=plate_face(w))
    X0 = w.tcp_pose()
    Xd = Pose(X0.p - np.array([0.0, 0.0, 0.003 + 10.0 / K]), X0.R)
    w.step(Setpoint(Xd, K=np.array([3000.0, 3000.0, K, 80, 80, 80]), B=B_CONTACT), 360)
    F, truth = w.wrench(), w.contact_force_on_tool()
    dx = w.tcp_pose().p[2] - Xd.p[2]
    return {
        "task": str(task),
        "case": case,
        "force_N": float(F[2]),
        "force_over_K_dx": float(F[2] / (K * dx)),
        "sensor_error_pct": float(100 * np.linalg.norm(F[:3] - truth) / np.linalg.norm(truth)),
        "penetration_mm": 1000 * object_board_penetration(w),
    }


def step_overshoot(w: Workcell, task: TaskKind, K: float) -> dict:
    """A 20 mm step in X_d in free space: the largest excursion past it, in % of the step."""
    step = 0.02
    xs = step_response(w, step, K)
    return {
        "task": str(task),
        "case": f"free step 20 mm, K={K:.0f} N/m",
        "overshoot_pct": 100 * (max(xs) - step) / step,
        "final_error_mm": 1000 * abs(xs[-1] - step),
    }


def free_motion(w: Workcell, task: TaskKind, turn) -> dict:
    """The zeroed sensor's peak |force| over a 150 mm smoothstep move turning by ``turn``."""
    peak, _ = free_motion_peak_force(w, turn)
    deg = np.degrees(np.linalg.norm(turn))
    return {
        "task": str(task),
        "case": f"free motion 150 mm, turning {deg:.0f}°",
        "peak_force_N": peak,
    }


def aligned(w: Workcell, task: TaskKind) -> dict:
    """Aligned within 0.03 mm, laterally compliant, pushed with 10 N: how deep it goes."""
    w.reset()
    go_above_entry(w, 0.003, (0.00003, 0.0))
    push_down(w, 10.0, K_lateral=300.0, seconds=4.0)
    seat_error = abs(w.object_pose().p[2] - w.fit_frames()[1].p[2])
    return {
        "task": str(task),
        "case": "aligned within 0.03 mm, 10 N",
        "depth_mm": 1000 * depth_below_entry(w),
        "fit_depth_mm": 1000 * w.cfg.scene.slave.fit.depth,
        "seat_error_mm": 1000 * seat_error,
    }


def misaligned(w: Workcell, task: TaskKind, beyond: str) -> dict:
    """Off the axis by the fit's ``beyond`` (``lead_in``: both chamfers + clearance; or
    ``chamfer``) + 0.5 mm, held stiffly, pushed with 10 N."""
    w.reset()
    offset = getattr(w.cfg.scene.slave.fit, beyond) + 0.0005
    go_above_entry(w, 0.003, (offset, 0.0))
    push_down(w, 10.0, K_lateral=20000.0, seconds=2.0, K_rot=60.0)
    case = f"misaligned {beyond} + 0.5 mm ({1e3 * offset:.3f} mm), 10 N"
    return {
        "task": str(task),
        "case": case,
        "force_N": float(w.wrench()[2]),
        "depth_mm": 1000 * depth_below_entry(w),
        "penetration_mm": 1000 * object_board_penetration(w),
    }


def measure(task: TaskKind) -> list[dict]:
    cfg = WorkcellConfig(scene=SceneConfig(task=task, board_mode=BoardMode.FIXTURED))
    with Workcell(cfg) as w:
        rows = [press_face(w, task, K, f"face, K={K:.0f} N/m") for K in (500.0, 2000.0)]
        rows += [step_overshoot(w, task, K) for K in (800.0, 3000.0)]
        rows += [free_motion(w, task, turn) for turn in ((0, 0, 0), (0.6, -0.4, 0.8))]
        rows += [aligned(w, task)] + [misaligned(w, task, b) for b in ("lead_in", "chamfer")]
    with Workcell(cfg) as w:  # MuJoCo's default contact parameters, for comparison
        w.model.geom_solref[:] = MUJOCO_DEFAULT_SOLREF
        w.model.geom_solimp[:] = MUJOCO_DEFAULT_SOLIMP
        rows.append(press_face(w, task, 2000.0, "face, K=2000 N/m, MuJoCo default solref/solimp"))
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
