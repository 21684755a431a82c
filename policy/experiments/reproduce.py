"""One-command reproduction of the paper's pipeline for a task, from an empty workspace to an
evaluated policy, with a report (issue 6).

Stages, each timed: collect (eq. 9: the robot itself picks the board by its handle and places
it at m points, ``cm4rasse dataset collect``) → label (the simulated annotator on the k images per
camera the calibration asks for) → calibrate (eq. 10–12, Table I) → pre-train both detectors
on the rendered set → self-calibrate (the calibration refitted on the pre-trained detectors'
boxes over every image, where they agree with the clicks) → auto-label and export →
detectors (fine-tune on the auto-labels, COCO evaluation: Table II) → refine (the calibration
refitted on the fine-tuned detectors' boxes) → offset classifier (baseline 2's, on the
dataset's eye-in-hand images) → residual (SAC with the curriculum on the attention detector's
crops: Fig. 7) →
evaluate the chosen methods with the detector's pose in the semi-structured cell (Table III).
The report (Markdown + PNG) sets each figure next to the paper's. ``QUICK`` is the same code
path on a tiny budget (plumbing, not quality); ``HOUR`` is sized to deploy a policy within an
hour on a 2-core CPU; ``FULL`` is the paper's scale. The run's dataset, detectors, residual
and report are named after its budget (:class:`Names`), so the budgets' runs sit side by side
in one workspace; the rendered pre-training set is named after its size and shared. A stage
whose output is already there reuses it, and the report then names what it reused.
"""

from __future__ import annotations

import csv
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

from perception.calibration.calibration_file import CALIBRATION
from perception.dataset.directory import Dataset
from perception.detector.train import TrainConfig as DetectorTraining
from perception.errors import CalibrationError, DetectorError
from perception.offset_classifier import OffsetClassifierConfig, train_offset_classifier
from perception.workflow import labelling_steps as workflow
from perception.workflow.detector_runs import (
    evaluate_on_dataset,
    pretrain,
    synthetic_name,
    train_on_dataset,
)
from perception.workflow.pretraining_set import SyntheticConfig
from policy.experiments.embodied_collection import CollectionConfig, run_collection
from policy.experiments.evaluation import EvalConfig, evaluate
from policy.experiments.report_seeds import REPORT_SEED
from policy.method_names import REPRODUCIBLE
from policy.residual.agent import AgentConfig
from policy.residual.training import TrainConfig, train
from policy.task.scene_file import load_scene
from policy.task.task_spec import load_builtin
from workcell.errors import ConfigError
from workcell.task_geometry import TaskKind

SCENE = "semi_structured"
VIEWS = ("global", "attention")


@dataclass(frozen=True)
class Budget:
    placements: int  # m of eq. 9
    offsets: int  # n of eq. 9
    k: int  # images per camera a person (the simulated annotator) labels
    synthetic: int  # rendered pre-training samples
    pre_epochs: int
    fine_epochs: int
    episodes: int  # residual training
    max_steps: int
    gradient_steps: int
    learning_starts: int
    trials: int  # per method
    workers: int = 2
    #: names the run's artefacts (:class:`Names`): two custom budgets under one name would
    #: reuse each other's dataset and residual
    name: str = "custom"

    def __post_init__(self) -> None:
        counts = [v for k, v in asdict(self).items() if k != "name"]
        if min(counts) < 1 or self.placements * self.offsets < 2 * self.k:
            raise ConfigError("budget values must be ≥ 1 and the dataset hold ≥ 2k images")


QUICK = Budget(4, 2, 4, 24, 1, 1, 2, 12, 3, 8, 1, workers=1, name="quick")
#: Sized to deploy a policy within an hour on a 2-core CPU: the small detector stack of
#: ``bench/detectors.py --small`` (240 rendered samples, 10 + 30 epochs), an embodied 12 × 3
#: dataset, and 150 residual episodes (in BENCHMARKS' hour run on the peg, the curriculum
#: reached 19.5 mm of E_r at episode 150 and the policy 0.99 in the semi-structured cell).
HOUR = Budget(12, 3, 8, 240, 10, 30, 150, 120, 200, 600, 100, name="hour")
FULL = Budget(24, 16, 8, 2000, 20, 60, 300, 120, 200, 600, 100, name="full")
BUDGETS = {b.name: b for b in (QUICK, HOUR, FULL)}
#: The methods reproduce can evaluate: those that need no model but the run's own (b2's
#: classifier and ours' residual are trained by the run).
METHODS = REPRODUCIBLE

#: The paper's figures, for the report (Tables I–III of the paper; Table I in its units).
PAPER = {
    "table1": {8: (0.0039, 0.0007, 0.0062, 0.0010, 0.0020)},
    "table2": {"global": (0.999, 1.0, 0.995, 0.990), "attention": (1.0, 1.0, 0.995, 0.989)},
    "table3": {
        "b1": (0.125, "64.03 ± 18.45"),
        "b2": (0.313, "104.3 ± 23.63"),
        "b4": (0.87, "85.3 ± 19.11"),
        "b5": (0.67, "73.4 ± 32.86"),
        "ours": (1.0, "54.4 ± 17.17"),
    },
}


def cpu_seconds() -> float:
    """User + system time of this process and of its children that have ended and been
    waited for (the learner process, joined when training ends; the evaluation workers,
    reaped when their pool closes)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


class Stages:
    """Runs and times the stages; results, wall-clock and CPU time per stage; ``progress``
    gets each stage's row with the fraction of ``total`` stages done (the jobs table's bar)."""

    def __init__(self, progress: Callable[[dict], None] | None, total: int) -> None:
        self.results: dict[str, object] = {}
        self.wall: dict[str, float] = {}
        self.cpu: dict[str, float] = {}
        self.progress = progress
        self.total = total

    def run(self, name: str, fn: Callable[[], object]) -> object:
        t0, c0 = time.perf_counter(), cpu_seconds()
        self.results[name] = fn()
        self.wall[name] = round(time.perf_counter() - t0, 1)
        self.cpu[name] = round(cpu_seconds() - c0, 1)
        if self.progress:
            done = len(self.wall)
            self.progress(
                {
                    "stage": name,
                    "wall_s": self.wall[name],
                    "cpu_s": self.cpu[name],
                    "done": done,
                    "total": self.total,
                    "progress": done / self.total,
                }
            )
        return self.results[name]


@dataclass(frozen=True)
class Names:
    """What a reproduction of ``task`` on budget ``budget`` with pipeline seed ``seed`` calls
    its artefacts in the workspace (``server.jobs`` lists the same paths; a test keeps them in
    step). Seed 0 keeps the names of the runs before pipeline seeds existed."""

    task: str
    budget: str
    seed: int = 0

    @property
    def _seed(self) -> str:
        return f"-p{self.seed}" if self.seed else ""

    @property
    def dataset(self) -> str:
        return f"repro-{self.budget}-{self.task}{self._seed}"

    def pretrained(self, view: str) -> str:
        """Shared by the tasks: the rendered set holds both tasks' boards."""
        return f"repro-{self.budget}-pretrained-{view}{self._seed}"

    def detector(self, view: str) -> str:
        return f"{self.dataset}-{view}"

    @property
    def policy(self) -> str:
        return f"{self.dataset}-ours"

    @property
    def classifier(self) -> str:
        """Baseline 2's eye-in-hand offset classifier, on the run's dataset."""
        return f"{self.dataset}-offsets"

    @property
    def report(self) -> str:
        return f"reproduce-{self.task}-{self.budget}{self._seed}"


def already_there(home: Path, b: Budget, n: Names) -> list[str]:
    """The outputs of this run's stages that the workspace already holds, which the stages
    will reuse (so its times are not those of an empty workspace)."""
    rendered = synthetic_name(_synthetic(b, n.seed))
    paths = {
        "dataset": home / "datasets" / n.dataset,
        "rendered set": home / "datasets" / rendered,
        **{f"pre-trained {v} detector": home / "models" / n.pretrained(v) for v in VIEWS},
        "residual run": home / "policies" / n.policy,
    }
    return [what for what, path in paths.items() if path.exists()]


def _synthetic(b: Budget, seed: int) -> SyntheticConfig:
    """The rendered pre-training set of budget ``b`` (4 board variants at most) and pipeline
    seed ``seed``."""
    return SyntheticConfig(samples=b.synthetic, boards=min(4, b.synthetic), seed=seed)


def _s_uncon(task: TaskKind) -> tuple:
    s = load_builtin(task).s_uncon
    return ((s.x.lo, s.x.hi), (s.y.lo, s.y.hi), (s.rz.lo, s.rz.hi))


def collect(home: Path, task: TaskKind, b: Budget, n: Names) -> dict:
    """Eq. 9's dataset by the robot's own pick-and-place, varied as the semi-structured cell
    is; its figures (seconds per sample, placement error). A dataset already there is kept
    if it shows the task's part as it is now (else refused: no data of two parts mixed)."""
    root = home / "datasets" / n.dataset
    if (root / "dataset.json").exists():
        dataset = Dataset.load(root)
        dataset.check_part(load_builtin(task).resolved_part)
        method = dataset.collection.get("method", "unknown")
        return {"written": str(root), "reused": True, "method": method}
    variation = load_scene(SCENE).variation
    cfg = CollectionConfig(b.placements, b.offsets, seed=n.seed, variation=variation)
    return {**run_collection(home, task, cfg, n.dataset), "method": "embodied"}


def pretrain_detectors(home: Path, task: TaskKind, b: Budget, n: Names) -> dict:
    """Both detectors pre-trained on the rendered set; their training summaries."""
    s_uncon = _s_uncon(task)
    bottlenecks = {t: load_builtin(t).key_poses["bottleneck"] for t in TaskKind}
    return {
        view: pretrain(
            home,
            view,
            _synthetic(b, n.seed),
            DetectorTraining(epochs=b.pre_epochs, seed=n.seed),
            s_uncon,
            bottlenecks,
            name=n.pretrained(view),
        )
        for view in VIEWS
    }


def detectors(home: Path, task: TaskKind, b: Budget, n: Names) -> dict:
    """Both pre-trained detectors fine-tuned on the auto-labels and evaluated on the held-out
    split (Table II)."""
    rows = {}
    for view in VIEWS:
        training = DetectorTraining(epochs=b.fine_epochs, seed=n.seed)
        train_on_dataset(
            home,
            n.dataset,
            view,
            training,
            _s_uncon(task),
            init=n.pretrained(view),
            name=n.detector(view),
        )
        rows[view] = evaluate_on_dataset(home, n.dataset, n.detector(view))
    return rows


def refit(home: Path, dataset: str, models: dict[str, str]) -> dict:
    """The calibration refitted on the boxes of ``models`` (view → model name), each map kept
    where it agrees with the clicks (Table I's STDs). When the detectors find too little to
    refit from (a tiny budget) or do not load, the calibration stays and the result says
    why."""
    root, where = home / "datasets" / dataset, home / "models"
    try:
        return workflow.refine_calibration(
            root, where / models["global"], where / models["attention"]
        )
    except (CalibrationError, DetectorError) as e:
        return {"skipped": str(e)}


def refine(home: Path, n: Names) -> dict:
    """:func:`refit` on the fine-tuned detectors, and the global detector's figures again
    with the result (its localisation, on the dataset's validation split: images whose boxes
    the refit used, so an in-sample figure)."""
    result = refit(home, n.dataset, {view: n.detector(view) for view in VIEWS})
    if "skipped" in result:
        return result
    return {**result, "global": evaluate_on_dataset(home, n.dataset, n.detector("global"))}


def offset_classifier(home: Path, n: Names) -> dict:
    """Baseline 2's classifier on the run's own eye-in-hand images and commanded offsets."""
    cfg = OffsetClassifierConfig(seed=n.seed)
    return train_offset_classifier(
        home / "datasets" / n.dataset, home / "models" / n.classifier, cfg
    )


def residual(home: Path, task: TaskKind, b: Budget, n: Names) -> dict:
    """Ours trained on the fine-tuned attention detector's crops, as it is deployed."""
    agent = AgentConfig(gradient_steps=b.gradient_steps, learning_starts=b.learning_starts)
    cfg = TrainConfig(
        task=task,
        method="ours",
        episodes=b.episodes,
        seed=n.seed,
        max_steps=b.max_steps,
        agent=agent,
        attention_detector=str(home / "models" / n.detector("attention")),
    )
    return train(cfg, home / "policies" / n.policy)


def evaluate_methods(
    home: Path, task: TaskKind, b: Budget, n: Names, methods: tuple[str, ...], seed: int
) -> dict:
    """Table III: ``methods`` on the same trials of evaluation seed ``seed`` (the release's
    report seed by default, :mod:`policy.experiments.report_seeds`), the board pose from the
    global detector (b2: the taught pose and its classifier)."""
    models = home / "models"
    common = dict(
        task=task,
        pose_source="detector",
        trials=b.trials,
        seed=seed,
        scene=SCENE,
        detector=str(models / n.detector("global")),
        calibration=str(home / "datasets" / n.dataset / CALIBRATION),
    )
    own = {
        "ours": {
            "model": str(home / "policies" / n.policy),
            "attention_detector": str(models / n.detector("attention")),
        },
        "b2": {
            "model": str(models / n.classifier),
            "pose_source": "taught",
            "detector": None,
            "calibration": None,
        },
    }
    out = {}
    for method in methods:
        cfg = EvalConfig(method=method, **{**common, **own.get(method, {})})
        out[method] = evaluate(cfg, b.workers)["summary"]
    return out


def check_methods(methods: tuple[str, ...]) -> tuple[str, ...]:
    """``methods`` if it is a non-empty list of distinct :data:`METHODS`; else a clear error."""
    if not methods or set(methods) - set(METHODS) or len(set(methods)) < len(methods):
        raise ConfigError(
            f"methods must be distinct ones of {', '.join(METHODS)}, "
            f"not {', '.join(methods) or 'none'}"
        )
    return methods


def reproduce(
    task: TaskKind,
    home: Path,
    budget: Budget,
    progress: Callable[[dict], None] | None = None,
    methods: tuple[str, ...] = METHODS,
    seed: int = 0,
    eval_seed: int = REPORT_SEED,
) -> Path:
    """Run every stage in ``home`` with pipeline seed ``seed`` (collection placements,
    annotator noise, pre-training, fine-tuning, residual training), evaluating ``methods``
    (distinct ones of :data:`METHODS`, in the order given) on the trials of ``eval_seed``;
    return the report's path."""
    task, home, methods = TaskKind(task), Path(home), check_methods(tuple(methods))
    n = Names(task.value, budget.name, seed)
    reused = already_there(home, budget, n)
    stages = Stages(progress, total=11)
    stages.run("collect", lambda: collect(home, task, budget, n))
    root = home / "datasets" / n.dataset
    stages.run("label", lambda: workflow.label_simulated(root, budget.k, seed=seed))
    stages.run("calibrate", lambda: workflow.calibrate_dataset(root))
    stages.run("pretrain", lambda: pretrain_detectors(home, task, budget, n))
    pretrained = {v: n.pretrained(v) for v in VIEWS}
    stages.run("self-calibrate", lambda: refit(home, n.dataset, pretrained))
    stages.run("autolabel", lambda: workflow.autolabel_dataset(root, seed=seed))
    stages.run("detectors", lambda: detectors(home, task, budget, n))
    stages.run("refine", lambda: refine(home, n))
    stages.run("offset-classifier", lambda: offset_classifier(home, n))
    stages.run("residual", lambda: residual(home, task, budget, n))
    stages.run("evaluate", lambda: evaluate_methods(home, task, budget, n, methods, eval_seed))
    from policy.experiments.report import write_report  # matplotlib only when the report is written

    curves = _episodes(home / "policies" / n.policy / "episodes.csv")
    out = home / "reports" / n.report
    return write_report(out, task, budget, stages, curves, PAPER, reused, seed)


def _episodes(path: Path) -> list[dict]:
    return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(path.open())]
