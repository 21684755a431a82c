import importlib.util
import os
import queue
import shutil
import time
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")


def validate_mcap(path: Path) -> dict[str, int]:
    """Check an MCAP file: it has a summary, at least one message, and every message validates
    against its channel's JSON schema. Returns the count of messages per topic."""
    import json

    import jsonschema
    from mcap.reader import make_reader

    counts: dict[str, int] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count > 0
        validators = {}
        for schema, channel, message in reader.iter_messages():
            if schema.id not in validators:
                parsed = json.loads(schema.data)
                jsonschema.Draft202012Validator.check_schema(parsed)
                validators[schema.id] = jsonschema.Draft202012Validator(parsed)
            validators[schema.id].validate(json.loads(message.data))
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts


@pytest.fixture(scope="session")
def _staged_dataset(tmp_path_factory) -> Path:
    from perception.dataset.collection_plan import plan_collection, write_staged_dataset
    from policy.task.task_spec import load_builtin
    from workcell.scene import BoardMode, SceneConfig
    from workcell.task_geometry import TaskKind
    from workcell.workcell import Workcell, WorkcellConfig

    spec = load_builtin(TaskKind.PEG)
    s = spec.s_uncon
    plan = plan_collection(((s.x.lo, s.x.hi), (s.y.lo, s.y.hi), (s.rz.lo, s.rz.hi)), 6, 2)
    root = tmp_path_factory.mktemp("staged") / "d"
    with Workcell(WorkcellConfig(scene=SceneConfig(board_mode=BoardMode.FREE))) as cell:
        write_staged_dataset(root, cell, plan, spec.key_poses["bottleneck"])
    return root


@pytest.fixture
def staged_dataset(_staged_dataset):
    """``copy(home, name)``: a small staged peg dataset (6 placements × 2 offsets, with ground
    truth) copied to ``home/datasets/name``, rendered once per session."""

    def copy(home: Path, name: str = "d") -> Path:
        return Path(shutil.copytree(_staged_dataset, Path(home) / "datasets" / name))

    return copy


def true_marks(root: Path, image_id: str) -> dict:
    """What a careful person marks on one image of a simulated dataset: the true pixels of
    the named points (occluded where hidden or outside), or the true ROI box clipped to the
    image — in the terms of ``PUT /api/datasets/NAME/labels/ID``."""
    import numpy as np

    from perception.dataset.directory import Dataset
    from perception.dataset.label_set import POINTS

    dataset = Dataset.load(root)
    camera, sample = next((c, s) for c, i, s in dataset.images() if i == image_id)
    truth = sample.truth[camera]
    w, h = truth.camera.width, truth.camera.height
    if camera == "eye_in_hand":
        box = np.clip(truth.roi_box(), 0, [w, h, w, h]).tolist()
        return {"roi": {"top_left": box[:2], "bottom_right": box[2:]}}
    pixels = truth.pixels()
    seen = {
        n: 0 <= pixels[n][0] <= w and 0 <= pixels[n][1] <= h and n not in truth.hidden
        for n in POINTS
    }
    return {
        "points": {n: {"uv": pixels[n].tolist()} if seen[n] else {"occluded": True} for n in POINTS}
    }


def next_frame(frames: queue.Queue, predicate, timeout: float = 60.0):
    """The first live-cell frame from ``frames`` that satisfies ``predicate`` (a deadline,
    not a fixed wait)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            f = frames.get(timeout=1.0)
        except queue.Empty:
            continue
        if predicate(f):
            return f
    raise AssertionError("no frame satisfied the condition")


def _harness():
    """``bench/harness.py`` (a script's module, not a package's): the free port and the
    Chromium launch that the benchmarks use too."""
    path = Path(__file__).resolve().parents[1] / "bench" / "harness.py"
    spec = importlib.util.spec_from_file_location("bench_harness", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


harness = _harness()
free_port = harness.free_port


# ---------------------------------------------------------------------- part files (issue 24)
def part_dict(name: str) -> dict:
    """A shipped part file's JSON (``workcell/parts/NAME.json``), to edit in a test."""
    import json

    from workcell.parts import builtin_part_path

    return json.loads(builtin_part_path(name).read_text())


def with_field(d: dict, path: str, value) -> dict:
    """A copy of ``d`` with the dotted ``path`` (list items by index) set to ``value``."""
    import copy

    d = copy.deepcopy(d)
    *parents, key = path.split(".")
    node = d
    for p in parents:
        node = node[int(p)] if isinstance(node, list) else node[p]
    node[int(key) if isinstance(node, list) else key] = value
    return d


def pin16() -> dict:
    """A part no built-in task has: a 16 mm pin, 0.1 mm diametral clearance, 25 mm deep, in
    a 35 mm plate, the hole 15 mm off the board's centre line."""
    d = part_dict("peg")
    d["name"] = "pin16"
    d["profile"]["diameter_mm"] = 16.0
    d["fit"].update(clearance_mm=0.1, depth_mm=25.0, facets=32)
    d["part"].update(length_mm=70.0, grasp_mm=55.0)
    d["board"].update(plate_mm=[180, 130, 35], insertion_mm=[15, 55])
    return d


def spec_on_part(part):
    """The shipped spec of ``part``'s kind (its poses and limits) on ``part``, as teaching
    would name it."""
    from dataclasses import replace

    from policy.task.task_spec import load_builtin

    return replace(load_builtin(part.kind), name=part.name, part=part, part_ref="")


def record_one_trial(out: Path, images: bool = False) -> Path:
    """One base-policy trial of the peg through ``cm4rasse policy evaluate --record``: its
    MCAP file in ``out``."""
    from server.cli import main

    argv = ["policy", "evaluate", "--task", "peg", "--trials", "1", "--record"]
    argv += ["--record-dir", str(out), *(["--record-images"] if images else [])]
    assert main(argv) == 0
    (path,) = out.glob("*.mcap")
    return path
