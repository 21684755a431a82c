"""Which detector a task's training crops with by default: the newest finished one of its
view fine-tuned on a dataset of that task."""

from __future__ import annotations

import json
import os
from pathlib import Path

from perception.workflow.detector_runs import task_detector


def _dataset(home: Path, name: str, task: str) -> None:
    root = home / "datasets" / name
    root.mkdir(parents=True)
    manifest = {"schema": "cm4rasse.dataset/1", "task": task, "image_sizes": {}, "samples": []}
    (root / "dataset.json").write_text(json.dumps(manifest))


def _run(home: Path, name: str, view: str, dataset: str, mtime: float, done: bool = True):
    root = home / "models" / name
    root.mkdir(parents=True)
    run = {"detector": {"view": view}, "data": {"dataset": dataset}}
    (root / "run.json").write_text(json.dumps(run))
    if done:
        (root / "model.pt").write_bytes(b"weights")
        os.utime(root / "model.pt", (mtime, mtime))


def test_the_newest_finished_detector_of_the_task_and_view(tmp_path):
    _dataset(tmp_path, "p", "peg")
    _dataset(tmp_path, "g", "gear")
    _run(tmp_path, "old", "attention", "p", 1000)
    _run(tmp_path, "new", "attention", "p", 2000)
    _run(tmp_path, "unfinished", "attention", "p", 3000, done=False)
    _run(tmp_path, "global", "global", "p", 4000)
    _run(tmp_path, "gear", "attention", "g", 5000)
    _run(tmp_path, "orphan", "attention", "missing", 6000)
    (tmp_path / "models" / "broken").mkdir()
    (tmp_path / "models" / "broken" / "run.json").write_text("{")
    assert task_detector(tmp_path, "attention", "peg") == tmp_path / "models" / "new"
    assert task_detector(tmp_path, "attention", "gear") == tmp_path / "models" / "gear"
    assert task_detector(tmp_path, "global", "gear") is None
    assert task_detector(tmp_path / "empty", "attention", "peg") is None
