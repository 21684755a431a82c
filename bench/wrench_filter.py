"""What the safety monitors and c4 read: the wrist wrench at every 120 Hz tick, raw and through
the low-pass of ``WorkcellConfig.wrench_cutoff_hz``, on classroom trials whose tool meets the
bottom of the fit (baseline 1's stiff open loop, the base policy's compliant push), each with
a goal error of ``--error-mm`` inside the chamfers' lead-in, in its own direction.

    python bench/wrench_filter.py [--trials 5] [--seed 3] [--error-mm 0.5]
                                  [--cutoffs 5,10,20] [--out bench/results]

For each method and trial: the outcome and ground truth, the raw per-tick ``F_z`` while the
object sits within 0.5 mm of its seat (peak, spread, dominant frequency of the ringing), the
filtered peak at each cut-off, and what one 5 Hz sample would have read. Writes
``wrench_filter.json`` and ``wrench_filter.png`` (one trial's trace) to ``--out``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from policy.experiments.evaluation import (  # noqa: E402
    EvalConfig,
    _cell,
    ground_truth_seated,
    run_trial,
    seat_offset,
)
from policy.task.task_spec import load_builtin  # noqa: E402
from workcell.maths.wrench import WrenchWatch, low_pass_gain  # noqa: E402


def trace(cfg: EvalConfig, i: int) -> dict:
    """Trial ``i`` with every tick's raw wrench and the object's depth error recorded."""
    spec = load_builtin(cfg.task)
    ticks: list[tuple[float, float, float]] = []
    with _cell(cfg) as cell:
        cell.observers.append(
            lambda c, _sp: ticks.append((c.time, float(c.wrench()[2]), seat_offset(c)[0]))
        )
        result = run_trial(cell, spec, cfg, i)
        seated = ground_truth_seated(cell)
        rate = cell.cfg.controller.rate_hz
        every = cell.cfg.ticks_per_policy_step
    t, fz, along = (np.array(x) for x in zip(*ticks, strict=True))
    return {
        "result": dataclasses.asdict(result),
        "seated": seated,
        "t": t,
        "fz": fz,
        "along": along,
        "rate": rate,
        "every": every,
    }


def ringing(fz: np.ndarray, rate: float) -> dict:
    """Peak, spread and dominant frequency (Hz) of a per-tick force trace."""
    if len(fz) < 8:
        return {"ticks": int(len(fz))}
    spectrum = np.abs(np.fft.rfft(fz - fz.mean()))
    freqs = np.fft.rfftfreq(len(fz), 1.0 / rate)
    dominant = float(freqs[1:][np.argmax(spectrum[1:])])
    return {
        "ticks": int(len(fz)),
        "peak_N": float(fz.max()),
        "min_N": float(fz.min()),
        "std_N": float(fz.std()),
        "dominant_hz": dominant,
    }


def filtered(fz: np.ndarray, cutoff: float, rate: float) -> np.ndarray:
    watch = WrenchWatch(low_pass_gain(cutoff, rate))
    out = []
    for f in fz:
        watch.update(np.array([0.0, 0.0, f, 0.0, 0.0, 0.0]))
        out.append(watch.filtered[2])
    return np.array(out)


def summarise(run: dict, cutoffs: list[float]) -> dict:
    near = np.abs(run["along"]) < 0.0005  # within 0.5 mm of the seat
    fz, rate = run["fz"], run["rate"]
    samples = fz[run["every"] - 1 :: run["every"]]  # what a 5 Hz reading saw
    return {
        "outcome": run["result"]["outcome"],
        "ground_truth_seated": run["seated"],
        "steps": run["result"]["steps"],
        "peak_force_reported": run["result"]["peak_force"],
        "seated_raw": ringing(fz[near], rate),
        "filtered_peak_seated": {
            str(c): float(filtered(fz, c, rate)[near].max(initial=0.0)) for c in cutoffs
        },
        "policy_rate_samples_max": float(samples.max(initial=0.0)),
    }


def plot(run: dict, cutoffs: list[float], path: Path) -> None:
    fig, ax = plt.subplots(figsize=(9, 4))
    t = run["t"] - run["t"][0]
    contact = np.flatnonzero(np.abs(run["fz"]) > 1.0)
    start = t[contact[0]] - 0.3 if len(contact) else 0.0
    ax.set_xlim(start, t[-1])
    ax.plot(t, run["fz"], lw=0.6, color="0.6", label="raw, every 120 Hz tick")
    for c in cutoffs:
        ax.plot(t, filtered(run["fz"], c, run["rate"]), lw=1.2, label=f"low-pass {c:g} Hz")
    every = run["every"]
    ax.plot(t[every - 1 :: every], run["fz"][every - 1 :: every], "k.", label="5 Hz samples")
    ax.set(
        xlabel="time in the trial (s)",
        ylabel="F_z at the TCP (N)",
        title=f"baseline 1, {run['result']['outcome']}, seated: {run['seated']}",
    )
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=5)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--error-mm", type=float, default=0.5)
    ap.add_argument("--cutoffs", default="5,10,20")
    ap.add_argument("--out", type=Path, default=Path("bench/results"))
    args = ap.parse_args()
    cutoffs = [float(c) for c in args.cutoffs.split(",")]
    args.out.mkdir(parents=True, exist_ok=True)
    out: dict = {"seed": args.seed, "error_mm": args.error_mm, "cutoffs_hz": cutoffs, "methods": {}}
    t0 = time.perf_counter()
    for method in ("b1", "base"):
        cfg = EvalConfig(
            task="peg",
            method=method,
            trials=args.trials,
            seed=args.seed,
            error_mm=args.error_mm,
            cell="classroom",
        )
        runs = [trace(cfg, i) for i in range(args.trials)]
        out["methods"][method] = [summarise(r, cutoffs) for r in runs]
        for i, s in enumerate(out["methods"][method]):
            print(method, i, json.dumps(s), flush=True)
        if method == "b1":
            plot(runs[0], cutoffs, args.out / "wrench_filter.png")
    out["wall_s"] = time.perf_counter() - t0
    (args.out / "wrench_filter.json").write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
