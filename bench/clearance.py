"""The fit's free lateral play, as built (issue 21, item 6: ≤ the declared gap + 10 %).

For the peg in its hole and the gear on its shaft: the MuJoCo clearance probe
(``workcell.probes.probe_play``: the part held axis-aligned half-way into its fit, centred,
pushed with 0.05 N along ``--directions`` evenly spaced angles in turn) and its analytic
counterpart from the bore's primitives (``workcell.task_geometry.AxisPolygon``: the exact
largest play, and the travel along the same angles). Also the closed form ``gap / cos(π/n)``
and, for the record, the gap between a centred part and the bore's corners (the 0.184 mm the
issue quoted: the part touches two flats before it reaches a corner, so that is not play).

    python bench/clearance.py [--directions 48] [--out bench/results]

Writes ``clearance.json`` to ``--out``: per task the per-direction travel and play (mm),
their max and min, the declared gap and the limit.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from importlib.metadata import version
from pathlib import Path

from workcell.probes import PROBE_FORCE, analytic_play, fit_axis_polygon, probe_play
from workcell.scene import SceneConfig
from workcell.task_geometry import TaskKind

#: The issue's bound on the largest play: the declared diametral gap + 10 %.
TOLERANCE = 1.10


def measure(task: TaskKind, directions: int) -> dict:
    """Probe and analytic figures of one task's fit (mm)."""
    cfg = SceneConfig(task=task)
    fit = cfg.slave.fit
    t0 = time.perf_counter()
    probe = probe_play(cfg, directions)
    wall = time.perf_counter() - t0
    corner_gap = 2.0 * (fit.hole_radius / math.cos(math.pi / fit.facets) - fit.peg_radius)
    return {
        "facets": fit.facets,
        "declared_gap_mm": round(1e3 * fit.gap, 6),
        "limit_mm": round(1e3 * fit.gap * TOLERANCE, 6),
        "formula_max_play_mm": round(1e3 * fit.largest_play, 6),
        "analytic_max_play_mm": round(1e3 * fit_axis_polygon(cfg).largest_play(), 6),
        "centred_corner_gap_mm": round(1e3 * corner_gap, 6),
        "probe_depth_mm": 1e3 * fit.depth / 2.0,
        "probe": probe.to_json(),
        "analytic": analytic_play(cfg, directions).to_json(),
        "probe_wall_s": round(wall, 2),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--directions", type=int, default=48)
    ap.add_argument("--out", type=Path, default=Path("bench/results"))
    args = ap.parse_args()
    out: dict = {
        "mujoco": version("mujoco"),
        "directions": args.directions,
        "probe_force_N": PROBE_FORCE,
        "tasks": {},
    }
    for task in TaskKind:
        out["tasks"][str(task)] = row = measure(task, args.directions)
        print(
            f"{task}: probe max {row['probe']['max_play_mm']:.4f} mm, "
            f"min {row['probe']['min_play_mm']:.4f} mm, analytic max "
            f"{row['analytic_max_play_mm']:.4f} mm, limit {row['limit_mm']:.4f} mm",
            flush=True,
        )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "clearance.json").write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
