"""Does DrQ's shared encoder learn what per-network extractors learn, and how much sooner
(issue 25)? Our residual trained both ways, side by side: ``per-network`` (the actor and the
critics each their own extractor, each trained by its own loss: the default) and ``shared``
(``train-policy --shared-encoder``: one extractor trained by the TD loss, read detached by the
actor, run three times per update instead of five).

    python bench/shared_encoder.py --home HOME [--task peg] [--seeds 0] [--episodes 150]
                                   [--attention-detector MODEL] [--workers 2]
                                   [--out bench/results]

Each (arrangement, seed) is one ``cm4rasse policy train`` run in
``HOME/policies/TASK_ours_ARRANGEMENT_sSEED`` (resumed if there), ``workers`` at a time, each
pipelined as training is by default. With ``--attention-detector`` the crops are that
detector's, as deployed; without, the simulator's box. Writes ``shared_encoder_TASK.json``
(per run: the episode E_r first reaches 20 mm, the largest E_r, the success rate of the last 50
episodes, wall-clock and seconds per episode) and ``shared_encoder_TASK.png`` (E_r against the
episode and against wall-clock time).
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from residual_training import TARGET_E_R, read_rows, run_summary, train  # noqa: E402

ARMS = {"per-network": (), "shared": ("--shared-encoder",)}
COLOURS = {"per-network": "tab:red", "shared": "tab:blue"}


def run_dir(home: Path, task: str, arm: str, seed: int) -> Path:
    return home / "policies" / f"{task}_ours_{arm}_s{seed}"


def plot(curves: dict[tuple[str, int], list[dict]], task: str, path: Path) -> None:
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    for (arm, seed), rows in curves.items():
        if not rows:
            continue
        e_r = 1000 * np.array([r["E_r"] for r in rows])
        kw = {"color": COLOURS[arm], "lw": 1.4, "label": f"{arm}, seed {seed}"}
        a1.plot([r["episode"] for r in rows], e_r, **kw)
        a2.plot([r["wall_s"] / 60 for r in rows], e_r, **kw)
    a1.set(xlabel="episode", ylabel="curriculum error range E_r (mm)", title=f"{task}: E_r")
    a2.set(xlabel="wall-clock (min)", ylabel="E_r (mm)", title=f"{task}: E_r against time")
    for a in (a1, a2):
        a.axhline(1000 * TARGET_E_R, color="k", ls=":", lw=1)
        a.grid(alpha=0.3)
        a.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--home", type=Path, required=True)
    p.add_argument("--task", default="peg")
    p.add_argument("--seeds", default="0")
    p.add_argument("--episodes", type=int, default=150)
    p.add_argument("--attention-detector", default=None, metavar="MODEL")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", type=Path, default=Path("bench/results"))
    a = p.parse_args()
    jobs = [(arm, int(s)) for s in a.seeds.split(",") for arm in ARMS]

    def one(job: tuple[str, int]) -> int:
        arm, seed = job
        out = run_dir(a.home, a.task, arm, seed)
        detector = a.attention_detector or "oracle"
        return train(a.home, a.task, "ours", seed, a.episodes, detector, out, ARMS[arm])

    with ThreadPoolExecutor(a.workers) as pool:
        codes = list(pool.map(one, jobs))
    curves = {j: read_rows(run_dir(a.home, a.task, *j) / "episodes.csv") for j in jobs}
    runs = {}
    for (arm, seed), rows in curves.items():
        found = run_summary(rows, run_dir(a.home, a.task, arm, seed))
        found["seconds_per_episode"] = found["wall_s"] / len(rows) if rows else None
        runs[f"{arm}_s{seed}"] = found
    result = {
        "task": a.task,
        "episodes": a.episodes,
        "attention_detector": a.attention_detector or "oracle",
        "workers": a.workers,
        "exit_codes": codes,
        "runs": runs,
    }
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / f"shared_encoder_{a.task}.json").write_text(json.dumps(result, indent=2) + "\n")
    plot(curves, a.task, a.out / f"shared_encoder_{a.task}.png")
    for name, r in runs.items():
        print(
            f"{name:16} {r['episodes']:4d} episodes  max E_r {r['max_E_r_mm']:5.1f} mm  "
            f"20 mm at episode {r['first_episode_at_20mm']}  {r['seconds_per_episode']} s/episode"
        )


if __name__ == "__main__":
    main()
