"""Every headline figure re-measured on today's code, with the paper's beside it: one command
(issue 21).

    python bench/headline.py --home SCRATCH [--tasks peg,gear] [--budget hour|full|quick]
        [--seeds 0,1,2] [--baselines b4,b5,b3] [--no-throughput] [--out bench/results/headline]

For each task, ``cm4rasse reproduce --seeds S`` runs the whole pipeline once per pipeline seed
(collection, clicks, calibration, detectors, baseline 2's classifier, the residual on the
attention detector's crops) and evaluates base, b1, spiral, b2 and ours on the release's
report seed. The residual baselines (``--baselines``) are then trained with each seed's own
pipeline budget and evaluated on the same trials, with that seed's detector and calibration
(b3 and b5 crop with its attention detector or see the raw image, as the paper's do). With
throughput, ``bench/sim_throughput.py`` runs too. A stage already done in ``--home`` is reused
(reproduce's and train-policy's own resumption), so an interrupted run continues.

Writes ``OUT.json`` (every figure, per seed, and their mean and range; no absolute paths)
and ``OUT.md`` (Tables I–III, Fig. 7's episode to 20 mm, the time to a deployed policy, the
throughput), each figure next to the paper's.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
from pathlib import Path

from policy.experiments.report_seeds import REPORT_SEED, protocol
from policy.experiments.reproduce import BUDGETS, PAPER, Names
from policy.method_names import REPRODUCIBLE

PIPELINE_METHODS = ",".join(REPRODUCIBLE)
ROOT = Path(__file__).resolve().parent.parent


def cli(home: Path, *argv: str) -> None:
    """One ``cm4rasse`` command, as a user runs it; a failure stops the run with its status."""
    cmd = [sys.executable, "-m", "server.cli", "--home", str(home), *argv]
    print("+", " ".join(cmd[2:]), flush=True)
    subprocess.run(cmd, check=True, cwd=ROOT)


def residual_baseline(home: Path, task: str, budget: str, seed: int, method: str) -> Path:
    """Train baseline ``method`` as ``reproduce`` trains ours for this seed, evaluate it on the
    report seed's trials with the seed's detector; the evaluation's JSON."""
    b, n = BUDGETS[budget], Names(task, budget, seed)
    run = home / "policies" / f"{n.dataset}-{method}"
    attention = n.detector("attention")  # read by the methods that crop (b3), not b4, b5
    train = ["policy", "train", "--task", task, "--method", method, "--seed", str(seed)]
    train += ["--episodes", str(b.episodes), "--max-steps", str(b.max_steps), "--out", str(run)]
    train += ["--gradient-steps", str(b.gradient_steps), "--learning-starts"]
    train += [str(b.learning_starts), "--attention-detector", attention]
    cli(home, *train)
    out = home / "reports" / f"headline-{task}-{budget}-p{seed}-{method}.json"
    if not out.is_file():
        evaluate = ["policy", "evaluate", "--task", task, "--method", method, "--policy", str(run)]
        evaluate += ["--pose-source", "detector", "--detector", n.detector("global")]
        evaluate += ["--calibration", str(home / "datasets" / n.dataset / "calibration.json")]
        evaluate += ["--scene", "semi_structured", "--trials", str(b.trials), "--seed", "report"]
        evaluate += ["--workers", str(b.workers), "--out", str(out)]
        if method == "b3":
            evaluate += ["--attention-detector", n.detector("attention")]
        cli(home, *evaluate)
    return out


def first_at(episodes: Path, e_r: float = 0.020) -> int | None:
    """Fig. 7's figure: the first episode whose curriculum error range reached ``e_r`` (m)."""
    for row in csv.DictReader(episodes.open()):
        if float(row["E_r"]) >= e_r - 1e-9:
            return int(float(row["episode"]))
    return None


def seed_figures(home: Path, task: str, budget: str, seed: int, baselines: list[Path]) -> dict:
    """One pipeline seed's figures, from its report's ``results.json`` and the baselines'."""
    n = Names(task, budget, seed)
    r = json.loads((home / "reports" / n.report / "results.json").read_text())
    stages = r["results"]
    table3 = dict(stages["evaluate"])
    for path in baselines:
        table3[path.stem.rsplit("-", 1)[1]] = json.loads(path.read_text())["summary"]
    return {
        "seed": seed,
        "table1_all": stages["calibrate"]["std"]["all"],
        "table2": {v: _detector_row(stages["detectors"][v]) for v in ("global", "attention")},
        "fig7_first_20mm": first_at(home / "policies" / n.policy / "episodes.csv"),
        "residual": {k: stages["residual"][k] for k in ("episodes", "max_E_r", "success_last_50")},
        "deploy_s": r["deploy_s"],
        "deploy_cpu_s": r["deploy_cpu_s"],
        "table3": {m: _trial_row(s) for m, s in table3.items()},
    }


def _detector_row(d: dict) -> dict:
    row = {k: d[k] for k in ("images", "precision", "recall", "mAP50", "mAP50_95")}
    if "localisation" in d:
        row["localisation_mm"] = d["localisation"]["mean_mm"]
    return row


def _trial_row(s: dict) -> dict:
    keep = ("trials", "success_rate", "success_ci95", "steps_mean", "steps_std", "failures")
    return {k: s[k] for k in keep} | {"protocol": s.get("protocol")}


def spread(values: list[float | None]) -> dict | None:
    """Mean, min and max of the values that exist (a seed whose curriculum never reached 20 mm
    has none), and how many did."""
    have = [v for v in values if v is not None]
    if not have:
        return None
    return {"mean": sum(have) / len(have), "min": min(have), "max": max(have), "n": len(have)}


def summarise(per_seed: list[dict]) -> dict:
    """Each headline figure's mean and range over the pipeline seeds."""
    methods = per_seed[0]["table3"]
    return {
        "table3": {
            m: {
                "success_rate": spread([s["table3"][m]["success_rate"] for s in per_seed]),
                "steps_mean": spread([s["table3"][m]["steps_mean"] for s in per_seed]),
            }
            for m in methods
        },
        "fig7_first_20mm": spread([s["fig7_first_20mm"] for s in per_seed]),
        "deploy_min": spread([s["deploy_s"] / 60 for s in per_seed]),
        "deploy_cpu_min": spread([s["deploy_cpu_s"] / 60 for s in per_seed]),
        "attention_mAP50_95": spread([s["table2"]["attention"]["mAP50_95"] for s in per_seed]),
        "global_localisation_mm": spread(
            [s["table2"]["global"].get("localisation_mm") for s in per_seed]
        ),
        "rTc_mm_all": spread([s["table1_all"]["rTc_mm"] for s in per_seed]),
    }


def _fmt(s: dict | None, digits: int = 2) -> str:
    if s is None:
        return "—"
    if s["min"] == s["max"]:
        return f"{s['mean']:.{digits}f}"
    return f"{s['mean']:.{digits}f} ({s['min']:.{digits}f}–{s['max']:.{digits}f})"


def markdown(result: dict) -> list[str]:
    """The headline table: figure | paper | ours (mean and range over pipeline seeds)."""
    paper = PAPER["table3"]
    lines = [
        f"Trials of the report seed {result['report_seed']}; thresholds "
        f"{result['protocol']['thresholds']} "
        f"({'frozen' if result['protocol']['frozen'] else 'NOT the frozen ones'}); "
        f"budget {result['budget']}; pipeline seeds {result['seeds']}.",
        "",
        "| task | figure | paper | ours: mean (range over seeds) |",
        "|---|---|---|---|",
    ]
    for task, t in result["tasks"].items():
        s = t["summary"]
        for m, row in s["table3"].items():
            p = paper.get(m, ("—", "—"))
            lines.append(
                f"| {task} | Table III {m}: success / steps | {p[0]} / {p[1]} | "
                f"{_fmt(row['success_rate'])} / {_fmt(row['steps_mean'], 1)} |"
            )
        lines += [
            f"| {task} | Fig. 7: first episode at E_r ≥ 20 mm | ≈ 300 | "
            f"{_fmt(s['fig7_first_20mm'], 0)} |",
            f"| {task} | to a deployed policy, min wall / CPU | 2.58 h robot time | "
            f"{_fmt(s['deploy_min'], 1)} / {_fmt(s['deploy_cpu_min'], 1)} |",
            f"| {task} | Table II attention mAP@.5:.95 | 0.989 | "
            f"{_fmt(s['attention_mAP50_95'], 3)} |",
            f"| {task} | global detector localisation, mm | — | "
            f"{_fmt(s['global_localisation_mm'])} |",
            f"| {task} | Table I rTc error over all images, mm | — | {_fmt(s['rTc_mm_all'])} |",
        ]
    if "throughput" in result:
        for row in result["throughput"]:
            lines.append(f"| {row['task']} | RTF, camera {row['camera']} | — | {row['rtf']:.1f}× |")
    return lines


def throughput(out: Path) -> list[dict]:
    """``bench/sim_throughput.py``'s real-time factors (its own JSON beside this one)."""
    path = out.with_name(out.name + "_throughput.json")
    subprocess.run(
        [sys.executable, str(ROOT / "bench" / "sim_throughput.py"), "--json", str(path)],
        check=True,
        cwd=ROOT,
    )
    rows = json.loads(path.read_text())["rows"]
    return [{"task": r["task"], "camera": r["camera"], "rtf": r["real_time_factor"]} for r in rows]


def run_task(a: argparse.Namespace, task: str) -> dict:
    seeds = ",".join(map(str, a.seeds))
    reproduce = ["reproduce", "--task", task, "--budget", a.budget, "--seeds", seeds]
    cli(a.home, *reproduce, "--methods", PIPELINE_METHODS, "--seed", "report")
    per_seed = []
    for seed in a.seeds:
        extra = [residual_baseline(a.home, task, a.budget, seed, m) for m in a.baselines]
        per_seed.append(seed_figures(a.home, task, a.budget, seed, extra))
    return {"per_seed": per_seed, "summary": summarise(per_seed)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--home", type=Path, required=True, help="a scratch workspace")
    ap.add_argument("--tasks", default="peg,gear")
    ap.add_argument("--budget", choices=sorted(BUDGETS), default="hour")
    ap.add_argument("--seeds", type=lambda t: [int(x) for x in t.split(",")], default=[0, 1, 2])
    ap.add_argument("--baselines", default="b4,b5,b3", help="residual baselines, or ''")
    ap.add_argument("--no-throughput", action="store_true")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "headline")
    a = ap.parse_args()
    a.baselines = [m for m in a.baselines.split(",") if m]
    result = {
        "budget": a.budget,
        "seeds": a.seeds,
        "report_seed": REPORT_SEED,
        "protocol": protocol(REPORT_SEED),
        "tasks": {task: run_task(a, task) for task in a.tasks.split(",")},
    }
    if not a.no_throughput:
        result["throughput"] = throughput(a.out)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.with_suffix(".json").write_text(json.dumps(result, indent=1) + "\n")
    a.out.with_suffix(".md").write_text("\n".join(markdown(result)) + "\n")
    print("\n".join(markdown(result)))


if __name__ == "__main__":
    main()
