"""Same seeds, same results: re-run a finished ``reproduce`` run's Table III evaluation on
today's code and compare it with what the run recorded, method by method.

A refactor that claims no behaviour change (the layout, the command line generated from the
command models, type annotations) must give every trial the same outcome: the same success
rate, mean steps and failure counts, to the last digit, on the same machine. Each method is
one ``cm4rasse policy evaluate`` with the stored configuration (its models, detector, scene,
trials and seed), so the command line is exercised too. Writes ``bench/results/
same_results_TASK.json``::

    python bench/same_results.py --home SCRATCH --task peg --budget hour
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COMPARED = ("success_rate", "steps_mean", "steps_std", "failures", "trials")


def argv_of(config: dict) -> list[str]:
    """The ``policy evaluate`` options that give the stored ``EvalConfig`` back."""
    argv = ["--task", config["task"], "--method", config["method"]]
    argv += ["--pose-source", config["pose_source"], "--cell", config["cell"]]
    argv += ["--trials", str(config["trials"]), "--seed", str(config["seed"])]
    argv += ["--error-mm", str(config["error_mm"]), "--localisation", config["localisation"]]
    model = "--classifier" if config["method"] == "b2" else "--policy"
    flags = {"detector": "--detector", "calibration": "--calibration", "model": model}
    flags |= {"attention_detector": "--attention-detector", "scene": "--scene"}
    for field, flag in flags.items():
        if config.get(field) is not None:
            argv += [flag, str(config[field])]
    return argv


def rerun(home: Path, config: dict, workers: int) -> dict:
    cmd = [sys.executable, "-m", "server.cli", "--home", str(home), "policy", "evaluate"]
    cmd += [*argv_of(config), "--workers", str(workers), "--json"]
    out = subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--home", type=Path, required=True, help="the workspace of the reproduce run")
    ap.add_argument("--task", default="peg")
    ap.add_argument("--budget", default="hour")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results")
    a = ap.parse_args()
    recorded = a.home / "reports" / f"reproduce-{a.task}-{a.budget}" / "results.json"
    evaluations = json.loads(recorded.read_text())["results"]["evaluate"]
    rows = {}
    for method, before in evaluations.items():
        t0 = time.perf_counter()
        now = rerun(a.home, before["config"], a.workers)
        same = {k: before[k] == now[k] for k in COMPARED}
        rows[method] = {
            "same": all(same.values()),
            "fields": same,
            "recorded": {k: before[k] for k in COMPARED},
            "now": {k: now[k] for k in COMPARED},
            "wall_s": round(time.perf_counter() - t0, 1),
        }
        print(f"{method}: {'same' if rows[method]['same'] else 'DIFFERENT'} {rows[method]['now']}")
    git = ["git", "rev-parse", "--short", "HEAD"]
    commit = subprocess.run(
        git, cwd=ROOT, text=True, capture_output=True, check=True
    ).stdout.strip()
    result = {"recorded": str(recorded.relative_to(a.home)), "commit": commit, "methods": rows}
    result["date"] = time.strftime("%Y-%m-%d %H:%M")
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / f"same_results_{a.task}.json").write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
