"""The reproduction report: Tables I, II, III and the Fig. 7 curves next to the paper's numbers,
the wall-clock and CPU time of every stage, and the budget that produced them (Markdown +
PNG)."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from policy.residual.training import trailing_mean  # noqa: E402


def _f(v, digits: int = 3) -> str:
    return "—" if v is None else f"{v:.{digits}f}"


def table1(stds: dict[str, dict], k: int, paper: dict) -> list[str]:
    """One row per fit (``label → std``: the k clicks, then the refits)."""
    p = paper.get(k)
    rows = [
        "| fit | cTr manual (px) | cTr all (px) | J manual (px) | J all (px) | rTc manual (mm) | "
        "rTc all (mm) |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for label, std in stds.items():
        m, a = std["manual"], std.get("all", {})
        rows.append(
            f"| {label} | {_f(m['cTr_px'], 2)} | {_f(a.get('cTr_px'), 2)} | {_f(m['J_px'], 2)} | "
            f"{_f(a.get('J_px'), 2)} | {_f(m['rTc_mm'], 2)} | {_f(a.get('rTc_mm'), 2)} |"
        )
    if p:
        rows.append(
            f"| paper, k = {k} (its units) | {p[0]} | {p[1]} | {p[2]} | {p[3]} | " f"{p[4]} | — |"
        )
    return rows


def table2(rows: dict, paper: dict) -> list[str]:
    out = [
        "| detector | P | R | mAP@.5 | mAP@.5:.95 | localisation mean (mm) | inference (ms) |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for view, r in rows.items():
        loc = (r.get("localisation") or {}).get("mean_mm")
        ms = r.get("inference_ms")
        out.append(
            f"| {view} | {_f(r['precision'])} | {_f(r['recall'])} | {_f(r['mAP50'])} | "
            f"{_f(r['mAP50_95'])} | {_f(loc, 2)} | {_f(ms, 1)} |"
        )
        p = paper.get(view)
        if p:
            out.append(
                f"| paper, {view}, 384 samples | {p[0]} | {p[1]} | {p[2]} | {p[3]} | — " "| — |"
            )
    return out


def table3(summaries: dict, paper: dict, beside: dict | None = None) -> list[str]:
    """Table III's rows; ``beside``: each method's summary on another seed (the development
    seed beside a report seed's figures), a column of its own when given."""
    beside = beside or {}
    other = _seed_of(beside)
    extra = (f" seed {other} success |", "---|") if beside else ("", "")
    out = [
        "| method | trials | success (95 % CI) | steps mean ± std | failures |"
        f"{extra[0]} paper success | paper steps |",
        f"|---|---:|---|---|---|{extra[1]}---:|---|",
    ]
    for method, s in summaries.items():
        steps = (
            f"{s['steps_mean']:.1f} ± {s['steps_std']:.1f}" if s["steps_mean"] is not None else "—"
        )
        p = paper.get(method, ("—", "—"))
        b = beside.get(method)
        column = (f" {_rate(b)} |" if b else " — |") if beside else ""
        out.append(
            f"| {method} | {s['trials']} | {_rate(s)} | {steps} | {s['failures'] or '—'} |"
            f"{column} {p[0]} | {p[1]} |"
        )
    return out


def _rate(s: dict) -> str:
    lo, hi = s["success_ci95"]
    return f"{s['success_rate']:.2f} ({lo:.2f}–{hi:.2f})"


def _seed_of(summaries: dict) -> str:
    seeds = {s.get("protocol", {}).get("seed", s["config"].get("seed")) for s in summaries.values()}
    return ", ".join(map(str, sorted(seeds, key=str)))


def protocol_sentence(summaries: dict) -> str:
    """Which trials Table III ran on and whether its thresholds were the frozen ones
    (:mod:`policy.experiments.report_seeds`), in words."""
    runs = {json.dumps(s["protocol"], sort_keys=True) for s in summaries.values()}
    if len(runs) != 1:
        return "The methods ran under different seeds or thresholds: not one table."
    p = json.loads(runs.pop())
    frozen = "the frozen ones" if p["frozen"] else "**not** the frozen ones: no report figure"
    return (
        f"Trials of seed {p['seed']} ({p['seed_kind']} seed, release {p['release']}); "
        f"thresholds {p['thresholds']}, {frozen}."
    )


def spread(results: list[dict]) -> dict:
    """Mean and range over pipeline seeds of each method's success rate and steps and of the
    time to a deployed policy, from the ``results.json`` of each seed's report."""

    def stats(values: list[float]) -> dict:
        return {"mean": sum(values) / len(values), "min": min(values), "max": max(values)}

    methods = results[0]["results"]["evaluate"].keys()
    out = {
        m: {
            k: stats([r["results"]["evaluate"][m][k] for r in results])
            for k in ("success_rate", "steps_mean")
            if all(r["results"]["evaluate"][m][k] is not None for r in results)
        }
        for m in methods
    }
    for k in ("deploy_s", "deploy_cpu_s"):
        out[k] = stats([r[k] for r in results])
    return {"seeds": len(results), **out}


def deploy_sentence(reused: list[str], wall: float, cpu: float) -> str:
    """The time to a deployed policy (every stage before evaluate), said to be from an empty
    workspace only when the run reused nothing."""
    start = (
        f"In this workspace, reusing its {', '.join(reused)}"
        if reused
        else "From an empty workspace"
    )
    return (
        f"{start}, to a deployed policy (every stage before evaluate): {wall:.0f} s "
        f"({wall / 60:.1f} min) wall-clock, {cpu:.0f} s ({cpu / 60:.1f} min) CPU."
    )


def _collection(collect: dict) -> str:
    """How the dataset was made, in words (a reused dataset may predate embodied collection)."""
    reused = " (a dataset already in the workspace, reused)" if collect.get("reused") else ""
    if collect.get("method") != "embodied":
        return f"Collection: {collect.get('method')}{reused}."
    e = collect.get("placement_error")
    error = (
        f"; placement error against the simulator {e['mean_mm']:.2f} mm mean, "
        f"{e['max_mm']:.2f} mm max"
        if e
        else ""
    )
    return (
        "Collection is embodied: the robot picks the board by its handle and places it "
        f"(`cm4rasse dataset collect`){reused}{error}."
    )


def fig7(curves: list[dict], path: Path) -> None:
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.6))
    ep = np.array([r["episode"] for r in curves])
    a1.plot(ep, trailing_mean(np.array([r["reward"] for r in curves])), color="tab:red")
    a2.plot(ep, 1000 * np.array([r["E_r"] for r in curves]), color="tab:red")
    a1.set(xlabel="episode", ylabel="episode reward (10-episode mean)", title="reward")
    a2.set(xlabel="episode", ylabel="E_r (mm)", title="curriculum error range")
    for a in (a1, a2):
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(
    out: Path,
    task,
    budget,
    stages,
    curves: list[dict],
    paper: dict,
    reused: list[str],
    seed: int = 0,
) -> Path:
    """``out/report.md``, ``out/fig7.png`` and ``out/results.json``; ``paper`` holds the
    paper's Tables I–III; ``reused``: what the workspace held before the run; ``seed``: its
    pipeline seed."""
    out.mkdir(parents=True, exist_ok=True)
    fig7(curves, out / "fig7.png")
    r = stages.results
    fits, detectors = {f"k = {budget.k} clicks": r["calibrate"]["std"]}, dict(r["detectors"])
    notes = []
    for stage, fit, whose in (
        ("self-calibrate", "self-calibrated", "pre-trained"),
        ("refine", "refined", "fine-tuned"),
    ):
        if "skipped" in r[stage]:
            notes.append(f"No refit on the {whose} detectors' boxes: {r[stage]['skipped']}.")
            continue
        fits[f"{fit} on the {whose} detectors' boxes"] = r[stage]["std"]
        kept = [m for m, v in r[stage]["refined_with"]["agreement"].items() if v["kept"]]
        notes.append(
            f"{fit.capitalize()}: the maps refitted on the {whose} detectors' boxes "
            f"over every image; kept where they agree with the clicks: "
            f"{', '.join(kept) or 'none'}."
        )
    if "global" in r["refine"]:
        detectors["global, refined calibration (in-sample)"] = r["refine"]["global"]
    wall = " · ".join(f"{k} {v:.0f} s ({stages.cpu[k]:.0f} s CPU)" for k, v in stages.wall.items())
    deploy = sum(v for k, v in stages.wall.items() if k != "evaluate")
    deploy_cpu = sum(v for k, v in stages.cpu.items() if k != "evaluate")
    lines = [
        f"# Reproduction report: {task}, pipeline seed {seed}",
        "",
        f"Budget: `{json.dumps(asdict(budget))}`. Wall-clock per stage: {wall} "
        f"(total {sum(stages.wall.values()):.0f} s, {sum(stages.cpu.values()):.0f} s CPU). "
        f"{deploy_sentence(reused, deploy, deploy_cpu)} "
        f"{_collection(r['collect'])}",
        "",
        "## Table I — calibration from k manual labels (simulated annotator, 2 px clicks)",
        "",
        *table1(fits, budget.k, paper["table1"]),
        "",
        " ".join(notes),
        "",
        "## Table II — detectors (pre-trained on the rendered set, fine-tuned on auto-labels)",
        "",
        *table2(detectors, paper["table2"]),
        "",
        "## Fig. 7 — residual training (ours)",
        "",
        "![fig7](fig7.png)",
        "",
        "## Table III — semi-structured cell, pose from the global detector",
        "",
        protocol_sentence(r["evaluate"]),
        "",
        *table3(r["evaluate"], paper["table3"]),
        "",
    ]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    results = {
        "budget": asdict(budget),
        "pipeline_seed": seed,
        "wall_s": stages.wall,
        "cpu_s": stages.cpu,
        "deploy_s": round(deploy, 1),
        "deploy_cpu_s": round(deploy_cpu, 1),
        "reused": reused,
        "results": r,
    }
    (out / "results.json").write_text(json.dumps(results, indent=2, default=str) + "\n")
    return path
