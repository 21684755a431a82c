"""Every shipped part file, measured as a user gets it (issue 24): the fit as built, and the
base policy's trials on a task taught from the file alone.

For each part of ``workcell/parts`` (peg, gear, key, dshaft):

- **the fit**: the MuJoCo clearance probe (16 directions) against the primitives' prediction,
  the play along the profile's sides and its largest, the walls' penetration;
- **contact**: held aligned it seats (depth below the entry), held 0.5 mm beyond its lead-in
  it rests on the face (depth, penetration under 10 N), turned about its axis (2° for the key,
  3° for the D) it jams (depth);
- **a task from the file**: ``cm4rasse teach --part FILE`` in a scratch workspace, then
  ``cm4rasse policy evaluate --spec … --method base --pose-source oracle`` on ``--trials`` trials of
  the development seed and of the release's report seed (the simulator's board pose: this
  measures the part and the skill graph, not perception).

    python bench/parts.py --home SCRATCH [--trials 20] [--workers 2] [--out bench/results]

Writes ``parts.json`` to ``--out`` (lengths in mm; no absolute paths).
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from workcell.maths.spatial import Pose, rpy_to_matrix
from workcell.parts import BUILTIN_PARTS, builtin_part, builtin_part_path
from workcell.probes import (
    analytic_play,
    depth_below_entry,
    go_above_entry,
    object_board_penetration,
    probe_play,
    push_down,
)
from workcell.scene import BoardMode, SceneConfig
from workcell.workcell import Workcell, WorkcellConfig

ROOT = Path(__file__).resolve().parent.parent
#: The turn about the axis at which a part that is not round must jam.
TURN_DEG = {"rectangle": 2.0, "d": 3.0}


def fit_figures(cfg: SceneConfig) -> dict:
    """The probe against the primitives (mm)."""
    probe, analytic = probe_play(cfg, 16), analytic_play(cfg, 16)
    sides = probe.play[::4] if cfg.fit.profile.shape == "rectangle" else probe.play
    return {
        "clearance": cfg.fit.gap * 1e3,
        "probe_play": (probe.play * 1e3).round(5).tolist(),
        "analytic_play": (analytic.play * 1e3).round(5).tolist(),
        "largest_probe_vs_analytic": float(np.abs(probe.play - analytic.play).max() * 1e3),
        "play_along_sides_max": float(sides.max() * 1e3),
        "largest_play": float(probe.play.max() * 1e3),
        "penetration": probe.penetration * 1e3,
    }


def _push(cell: Workcell, lateral=(0.0, 0.0), turn: float = 0.0, stiff: bool = False) -> dict:
    cell.reset()
    entry, _ = cell.fit_frames()
    frame = entry @ Pose(np.zeros(3), rpy_to_matrix(0.0, 0.0, math.radians(turn)))
    go_above_entry(cell, 0.003, lateral, frame=frame)
    K_lateral, K_rot, seconds = (20000.0, 60.0, 2.0) if stiff else (300.0, 60.0, 4.0)
    push_down(cell, 10.0, K_lateral=K_lateral, seconds=seconds, K_rot=K_rot)
    return {
        "depth": depth_below_entry(cell) * 1e3,
        "fz": float(cell.wrench()[2]),
        "penetration": object_board_penetration(cell) * 1e3,
    }


def contact_figures(cfg: SceneConfig) -> dict:
    """Aligned, beyond the lead-in, and turned (mm, N)."""
    fixtured = SceneConfig(part=cfg.part, board_mode=BoardMode.FIXTURED)
    with Workcell(WorkcellConfig(scene=fixtured)) as cell:
        out = {
            "fit_depth": cfg.fit.depth * 1e3,
            "aligned": _push(cell, (0.00003, 0.0)),
            "beyond_lead_in": _push(cell, (cfg.fit.lead_in + 0.0005, 0.0), stiff=True),
        }
        turn = TURN_DEG.get(cfg.fit.profile.shape)
        if turn is not None:
            out["turned"] = {"deg": turn, **_push(cell, turn=turn)}
    return out


def cli(home: Path, *argv: str) -> str:
    cmd = [sys.executable, "-m", "server.cli", "--home", str(home), *argv]
    return subprocess.run(cmd, check=True, cwd=ROOT, capture_output=True, text=True).stdout


def trial_figures(home: Path, name: str, trials: int, workers: int) -> dict:
    """Teach the part from its file, then the base policy's trials on both seeds."""
    taught = json.loads(cli(home, "teach", "--part", str(builtin_part_path(name)), "--json"))
    out = {}
    for seed in ("dev", "report"):
        argv = [
            "policy",
            "evaluate",
            "--task",
            str(builtin_part(name).kind),
            "--spec",
            taught["written"],
        ]
        argv += ["--method", "base", "--pose-source", "oracle", "--trials", str(trials)]
        t0 = time.perf_counter()
        s = json.loads(cli(home, *argv, "--seed", seed, "--workers", str(workers), "--json"))
        keys = ("success_rate", "success_ci95", "steps_mean", "peak_force_max", "failures")
        out[seed] = {k: s[k] for k in keys} | {"seed": s["protocol"]["seed"]}
        out[seed]["wall_s"] = time.perf_counter() - t0
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--home", type=Path, required=True, help="a scratch workspace")
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results")
    a = ap.parse_args()
    result = {"trials": a.trials, "parts": {}}
    for name in BUILTIN_PARTS:
        cfg = SceneConfig(part=builtin_part(name))
        result["parts"][name] = {
            "profile": cfg.fit.profile.shape,
            "bore_on": "board" if str(cfg.task) == "peg" else "part",
            "sha256": cfg.part.digest,
            "fit": fit_figures(cfg),
            "contact": contact_figures(cfg),
            "base_oracle": trial_figures(a.home, name, a.trials, a.workers),
        }
        print(name, json.dumps(result["parts"][name]["base_oracle"]), flush=True)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "parts.json").write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
