"""Board localisation in the semi-structured cell: the paper's eq. 3–4 against the joint fit of
every box (issue 4), on the very boards and scenes that ``cm4rasse policy evaluate`` deploys on.

    python bench/localisation.py --detector HOME/models/D-global \
        --calibration HOME/datasets/D/calibration.json [--task peg] [--trials 100] [--seed 11]
        [--scene semi_structured] [--out bench/results]

For trial i of the evaluation with this seed and scene (board placement, distractors, light,
camera noise: ``trial_setup`` and ``vary_scene``), the eye-to-hand image is rendered once and
the detector run once; both fits then read the same boxes. Per fit: boards not found, position
error (mm) and rz error (°) against the simulator, mean / p95 / max. Writes
``localisation_TASK.json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from perception.calibration.fits import wrap_angle
from perception.detector.model import best_per_class
from perception.localisation import MIN_SCORE, pose_from_detections
from policy.experiments.evaluation import LOCALISATIONS, EvalConfig, _slots, trial_setup, vary_scene
from workcell.scene import EYE_TO_HAND


def errors(cfg: EvalConfig) -> dict[str, dict[str, list[float] | int]]:
    slots = _slots(cfg)
    cell, spec, source, scene = slots["cell"], slots["spec"], slots["pose_source"], cfg.scene_file()
    out = {fit: {"mm": [], "deg": [], "not_found": 0} for fit in LOCALISATIONS}
    for i in range(cfg.trials):
        board, _ = trial_setup(cfg, spec, i, scene)
        cell.reset(board)
        vary_scene(cell, slots["variator"], scene, cfg, i)
        dets = source.detector.detect(cell.render(EYE_TO_HAND), MIN_SCORE)
        best = best_per_class(dets, source.detector.cfg.classes, MIN_SCORE)
        x, y, _, _, _, rz = cell.board_pose().to_xyzrpy()
        for fit, e in out.items():
            est = pose_from_detections(best, source.calibration, fit)
            if est is None:
                e["not_found"] += 1
                continue
            e["mm"].append(1000 * float(np.hypot(est[0] - x, est[1] - y)))
            e["deg"].append(abs(float(np.degrees(wrap_angle(est[2] - rz)))))
    return out


def stats(v: list[float]) -> dict[str, float]:
    a = np.asarray(v)
    return {"mean": float(a.mean()), "p95": float(np.percentile(a, 95)), "max": float(a.max())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="peg")
    ap.add_argument("--detector", required=True)
    ap.add_argument("--calibration", required=True)
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--scene", default="semi_structured")
    ap.add_argument("--out", type=Path, default=Path("bench/results"))
    a = ap.parse_args()
    cfg = EvalConfig(
        task=a.task,
        pose_source="detector",
        trials=a.trials,
        seed=a.seed,
        scene=a.scene,
        detector=a.detector,
        calibration=a.calibration,
    )
    result = {
        "task": a.task,
        "trials": a.trials,
        "seed": a.seed,
        "scene": a.scene,
        "detector": a.detector,
        "calibration": a.calibration,
        "fits": {},
    }
    for fit, e in errors(cfg).items():
        result["fits"][fit] = {
            "not_found": e["not_found"],
            "mm": stats(e["mm"]),
            "deg": stats(e["deg"]),
        }
        r = result["fits"][fit]
        print(
            f"{fit:6} not found {r['not_found']:3d}/{a.trials}  position "
            f"{r['mm']['mean']:.2f} / {r['mm']['p95']:.2f} / {r['mm']['max']:.2f} mm  rz "
            f"{r['deg']['mean']:.2f} / {r['deg']['p95']:.2f} / {r['deg']['max']:.2f}° "
            "(mean / p95 / max)"
        )
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / f"localisation_{a.task}.json").write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
