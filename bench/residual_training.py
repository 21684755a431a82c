"""Fig. 7 of the paper: training curves (episode reward, curriculum error range E_r) of our
residual and baselines 3, 4, 5 on the same environment and budget (issue 5).

    python bench/residual_training.py [--task gear] [--methods ours,b3,b4,b5] [--seeds 0,1]
                                      [--episodes 300] [--workers 2] [--home cm4rasse-home]
                                      [--out bench/results] [--plot-only]
                                      [--attention-detector MODEL]

Each (method, seed) is one ``cm4rasse policy train`` run in HOME/policies/, ``workers`` at a
time, each on one torch thread, its SAC updates beside its episodes (in a learner process;
so one run alone keeps both cores busy). Runs resume from their last checkpoint, so an interrupted
benchmark continues where it stopped when started again. Writes ``residual_training_TASK.json``
(per run: episodes, wall-clock, first episode at E_r ≥ 20 mm, replay-buffer memory) and
``residual_training_TASK.png`` to ``--out`` from every run of the task that has an episode
log, whether or not this invocation trained it. With ``--attention-detector``, our residual
trains on that detector's crops, as it is deployed (the paper's setting); without, on the
simulator's box.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from policy.residual.methods import method as method_spec  # noqa: E402
from policy.residual.observation import ImageInput  # noqa: E402
from policy.residual.training import trailing_mean  # noqa: E402

TARGET_E_R = 0.020  # m: the goal, reached within 200 episodes
COLOURS = {"ours": "tab:red", "b3": "tab:gray", "b4": "tab:blue", "b5": "tab:green"}
LABELS = {
    "ours": "ours (attention)",
    "b3": "baseline 3 (pure RL)",
    "b4": "baseline 4 (force only)",
    "b5": "baseline 5 (raw image)",
}


def run_dir(home: Path, task: str, method: str, seed: int) -> Path:
    return home / "policies" / f"{task}_{method}_s{seed}"


def train(
    home: Path,
    task: str,
    method: str,
    seed: int,
    episodes: int,
    attention_detector: str | None = None,
    out: Path | None = None,
    extra: tuple[str, ...] = (),
) -> int:
    """One ``cm4rasse policy train`` run into ``out`` (default :func:`run_dir`), with the
    ``extra`` flags; its exit status."""
    out = out or run_dir(home, task, method, seed)
    cmd = [
        sys.executable,
        "-m",
        "server.cli",
        "--home",
        str(home),
        "policy",
        "train",
        "--task",
        task,
        "--method",
        method,
        "--seed",
        str(seed),
        "--episodes",
        str(episodes),
        "--out",
        str(out),
        "--progress",
        "json",
        *extra,
    ]
    if attention_detector and method_spec(method).image is ImageInput.ATTENTION:
        cmd += ["--attention-detector", attention_detector]
    out.mkdir(parents=True, exist_ok=True)
    with (out / "train.log").open("a") as log:
        env = {"LP_NUM_THREADS": "1", **os.environ}  # one core per run, renderer included
        rc = subprocess.call(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
    print(f"{out.name}: exit {rc}", flush=True)
    return rc


def logged_runs(home: Path, task: str) -> dict[str, list[int]]:
    """method → seeds of the runs in HOME/policies that have an episode log, in the plot's
    method order."""
    found: dict[str, list[int]] = {}
    for csv_path in sorted((home / "policies").glob(f"{task}_*_s*/episodes.csv")):
        method, _, seed = csv_path.parent.name[len(task) + 1 :].rpartition("_s")
        if method in LABELS and seed.isdigit():
            found.setdefault(method, []).append(int(seed))
    return {m: sorted(found[m]) for m in LABELS if m in found}


def read_rows(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(path.open())]


def run_summary(rows: list[dict], out: Path) -> dict:
    reached = [r["episode"] for r in rows if r["E_r"] >= TARGET_E_R - 1e-9]
    final = (
        json.loads(out.joinpath("summary.json").read_text())
        if out.joinpath("summary.json").is_file()
        else {}
    )
    return {
        "episodes": len(rows),
        "complete": bool(final),
        "wall_s": rows[-1]["wall_s"] if rows else None,
        "max_E_r_mm": 1000 * max((r["E_r"] for r in rows), default=0.0),
        "first_episode_at_20mm": int(reached[0]) if reached else None,
        "success_rate_last_50": float(np.mean([r["success"] for r in rows[-50:]]))
        if rows
        else None,
        "replay_buffer_bytes_used": final.get("replay_buffer_bytes_used"),
    }


def plot(curves: dict[str, list[list[dict]]], task: str, path: Path) -> None:
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    for method, runs in curves.items():
        for i, rows in enumerate(r for r in runs if r):
            ep = np.array([r["episode"] for r in rows])
            kw = {
                "color": COLOURS[method],
                "alpha": 0.85,
                "lw": 1.4,
                "label": LABELS[method] if i == 0 else None,
            }
            a1.plot(ep, trailing_mean(np.array([r["reward"] for r in rows])), **kw)
            a2.plot(ep, 1000 * np.array([r["E_r"] for r in rows]), **kw)
    a1.set(xlabel="episode", ylabel="episode reward (10-episode mean)", title=f"{task}: reward")
    a2.axhline(1000 * TARGET_E_R, color="k", ls=":", lw=1)
    a2.set(xlabel="episode", ylabel="curriculum error range E_r (mm)", title=f"{task}: E_r")
    for a in (a1, a2):
        a.grid(alpha=0.3)
    a2.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="gear")
    p.add_argument("--methods", default="ours,b3,b4,b5")
    p.add_argument("--seeds", default="0,1")
    p.add_argument("--episodes", type=int, default=300)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--home", type=Path, default=Path("cm4rasse-home"))
    p.add_argument("--out", type=Path, default=Path("bench/results"))
    p.add_argument("--plot-only", action="store_true", help="do not train, plot what exists")
    p.add_argument(
        "--attention-detector",
        default=None,
        metavar="MODEL",
        help="our residual crops with this detector (default: the simulator's box)",
    )
    a = p.parse_args()
    methods, seeds = a.methods.split(","), [int(s) for s in a.seeds.split(",")]
    jobs = [(m, s) for s in seeds for m in methods]
    if not a.plot_only:
        with ThreadPoolExecutor(a.workers) as pool:
            list(
                pool.map(
                    lambda j: train(a.home, a.task, *j, a.episodes, a.attention_detector), jobs
                )
            )
    logged = logged_runs(a.home, a.task)  # every run of the task, not only those asked for
    curves = {
        m: [read_rows(run_dir(a.home, a.task, m, s) / "episodes.csv") for s in ss]
        for m, ss in logged.items()
    }
    result = {
        "task": a.task,
        "episodes": a.episodes,
        "runs": {
            f"{m}_s{s}": run_summary(curves[m][i], run_dir(a.home, a.task, m, s))
            for m, ss in logged.items()
            for i, s in enumerate(ss)
        },
    }
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / f"residual_training_{a.task}.json").write_text(json.dumps(result, indent=2) + "\n")
    plot(curves, a.task, a.out / f"residual_training_{a.task}.png")
    for name, r in result["runs"].items():
        print(
            f"{name:10} {r['episodes']:4d} episodes  max E_r {r['max_E_r_mm']:5.1f} mm  "
            f"20 mm at episode {r['first_episode_at_20mm']}  wall {r['wall_s']} s"
        )


if __name__ == "__main__":
    main()
