"""Inference time per image of trained detectors (issue 4's goal: ≤ 15 ms), the whole
``Detector.detect`` call as the cell makes it: warp to the network's input, forward pass,
decoding, at the cell's confidence threshold. Median and 95th percentile over the images of a
dataset, each timed alone, after a warm-up. Table II's own column is timed inside the
evaluation, often beside other jobs; this is the figure to quote for a quiet machine. Each
model is timed as deployed (TorchScript-frozen, ``Detector.inference_net``) and with the eager
network, in alternating rounds.

    python bench/detector_inference.py --home HOME --dataset test-100 --models task-10x3-global
                                       [--threads 1] [--repeats 3] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from perception.dataset.directory import Dataset
from perception.detector.data import load_image
from perception.detector.model import Detector
from perception.labelling.export import DETECTORS
from perception.localisation import MIN_SCORE
from perception.workflow.detector_runs import model_path

WARM_UP = 3


def time_detector(detector: Detector, images: list[np.ndarray]) -> dict:
    """One round: every image once, after a warm-up; median and p95 of the calls (ms)."""
    for image in images[:WARM_UP]:
        detector.detect(image, MIN_SCORE)
    ms = []
    for image in images:
        t = time.perf_counter()
        detector.detect(image, MIN_SCORE)
        ms.append(1e3 * (time.perf_counter() - t))
    return {"median_ms": float(np.median(ms)), "p95_ms": float(np.percentile(ms, 95))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--home", type=Path, required=True)
    ap.add_argument("--dataset", required=True, help="name under HOME/datasets: its images")
    ap.add_argument("--models", required=True, help="comma-separated, under HOME/models")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    dataset = Dataset.load(a.home / "datasets" / a.dataset)
    result = {"threads": a.threads, "dataset": a.dataset, "models": {}}
    for name in a.models.split(","):
        frozen = Detector.load(model_path(a.home, name))
        eager = Detector.load(model_path(a.home, name))
        eager.__dict__["inference_net"] = eager.net  # the cached property, pre-empted
        camera = DETECTORS[frozen.cfg.view][0]
        images = [load_image(dataset.path(s.images[camera])) for s in dataset.samples]
        runs = {"frozen": [], "eager": []}
        for _ in range(a.repeats):
            runs["frozen"].append(time_detector(frozen, images))
            runs["eager"].append(time_detector(eager, images))
        r = {
            k: {
                "median_ms": float(np.median([x["median_ms"] for x in v])),
                "p95_ms": float(np.median([x["p95_ms"] for x in v])),
            }
            for k, v in runs.items()
        }
        r |= {
            "view": frozen.cfg.view,
            "input_size": list(frozen.cfg.input_size),
            "images": len(images),
            "rounds": runs,
        }
        result["models"][name] = r
        print(
            f"{name} ({r['view']}, input {r['input_size']}): frozen median "
            f"{r['frozen']['median_ms']:.1f} ms (p95 {r['frozen']['p95_ms']:.1f}), eager "
            f"{r['eager']['median_ms']:.1f} ms (p95 {r['eager']['p95_ms']:.1f})"
        )
    if a.json:
        a.json.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
