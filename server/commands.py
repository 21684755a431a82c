"""Every command, declared once: a pydantic model per command, from which the command line is
generated (:mod:`server.cli_options`) and which the REST API takes as a job (``kind``).

A field's type, default, range and description are its flag's, and its check the API's too;
:data:`TREE` places the commands in the ``cm4rasse`` command tree, :data:`ALIASES` keeps the
names of 0.3 working for one release. The bodies that run them are :mod:`server.cli`'s.
"""

from __future__ import annotations

from typing import Annotated, ClassVar, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, model_validator

from policy.method_names import (
    REPRODUCIBLE,
    RESIDUAL,
    Cell,
    Localisation,
    Method,
    PoseSource,
    Reproducible,
    Residual,
)
from server.cli_options import Cli, Output, RunOptions, Under
from server.job_process import JOB_NICE

Task = Literal["peg", "gear"]
#: A task a run can name: a built-in one, or one taught under ``HOME/tasks`` (``GET /api/tasks``).
TaskName = Annotated[
    str,
    Field(
        pattern=r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$",
        description="peg, gear, or a task taught under HOME/tasks (cm4rasse teach --part)",
        examples=["peg"],
    ),
]
#: A name of a dataset, model or run under the workspace: no path separators, no leading dot.
Name = Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$", examples=["d"])]
View = Literal["global", "attention"]
Threads = Annotated[int, Field(ge=1, le=8, description="torch threads")]
Seed = Annotated[int, Field(ge=0)]
#: A scene-variation setting: built-in (``policy/task/scenes``) or ``HOME/scenes/NAME.json``.
BUILTIN_SCENES = ("clean", "semi_structured")
Scene = Annotated[
    Name,
    Under("scenes", "{}.json", BUILTIN_SCENES),
    Field(description="built-in (semi_structured, clean), HOME/scenes/NAME.json, or a file"),
]
Model = Annotated[Name, Under("models")]
Spec = Annotated[
    Name,
    Under("tasks", "{}.json"),
    Field(description="task spec HOME/tasks/NAME.json, or a file (default: the task's own)"),
]
Calibration = Annotated[
    Name,
    Under("datasets", "{}/calibration.json"),
    Field(description="the calibration.json of a dataset under HOME/datasets, or a file"),
]


def _seed(value: object) -> object:
    """``report`` and ``dev``: the release's report seed and the development seed (imported
    when asked for: its module loads the simulator)."""
    from policy.experiments.report_seeds import DEVELOPMENT_SEED, REPORT_SEED

    return {"report": REPORT_SEED, "dev": DEVELOPMENT_SEED}.get(str(value), value)


def _report_seed() -> int:
    from policy.experiments.report_seeds import REPORT_SEED

    return REPORT_SEED


#: An evaluation's seed: trial i draws from (seed, i). A table's figures use ``report``.
TrialSeed = Annotated[
    int,
    BeforeValidator(_seed),
    Field(
        ge=0,
        description="trial i draws from (seed, i); 'report': the release's report seed, for a "
        "table's figures; 'dev': the development seed printed beside it; tune below 100000",
    ),
]


class Command(BaseModel):
    """A command's options; ``run``: its run options besides ``--json``."""

    model_config = ConfigDict(extra="forbid")
    run: ClassVar[RunOptions] = RunOptions()
    #: The options of a typical call, for the reference (default: the required ones).
    example: ClassVar[str | None] = None


PROGRESS = "bar: a progress bar on stderr; json: progress as JSON lines on stdout"


class DeployedStack(Command):
    """The trained stack a cell deploys: detectors, calibration, residual (shared by every
    command that runs it, and by ``bench/``)."""

    detector: Model | None = Field(
        None, description="global detector (under HOME/models, or a path): the board pose"
    )
    calibration: Calibration | None = None
    attention_detector: Model | None = Field(
        None, description="attention detector: the eye-in-hand box and the residual's crop"
    )
    policy: Annotated[Name, Under("policies")] | None = Field(
        None, description="trained residual run (under HOME/policies, or a path)"
    )


# ---------------------------------------------------------------------- jobs (REST and CLI)
class EvaluateJob(DeployedStack):
    """Deployment trials in the semi-structured cell (Alg. 1): success by c4 and by the
    simulator; ``record``: an MCAP per trial."""

    run: ClassVar[RunOptions] = RunOptions(
        Output("write the per-trial and summary JSON"), PROGRESS, record_dir=True
    )
    kind: Literal["evaluate"] = "evaluate"
    task: TaskName
    method: Method = "base"
    classifier: Model | None = Field(None, description="b2's offset classifier (HOME/models)")
    cell: Cell = "semi_structured"
    pose_source: PoseSource = Field(
        "oracle", description="the simulator's pose, the global detector's, or the taught (b2)"
    )
    localisation: Localisation = Field(
        "joint", description="board pose from every box at once (joint), or eq. 3-4 (eq34)"
    )
    scene: Scene | None = None
    spec: Spec | None = None
    error_mm: float = Field(0.0, ge=0.0, le=50.0, description="injected goal error (mm)")
    trials: int = Field(100, ge=1, le=1000)
    seed: TrialSeed = 0
    workers: int = Field(1, ge=1, le=8, description="processes running trials")
    record: bool = Field(False, description="an MCAP recording per trial (see --record-dir)")
    record_images: bool = Field(False, description="also record both cameras")

    @model_validator(mode="after")
    def _consistent(self) -> EvaluateJob:
        """The combinations the evaluation refuses, refused before it starts (API: 422)."""
        if (self.pose_source == "detector") != (None not in (self.detector, self.calibration)):
            raise ValueError(
                "pose_source 'detector' needs detector and calibration, 'oracle' and 'taught' "
                "neither"
            )
        if (self.method in RESIDUAL) != (self.policy is not None):
            raise ValueError(
                f"method {self.method}: the residual methods need a policy, the others none"
            )
        if (self.method == "b2") != (self.classifier is not None):
            raise ValueError(f"method {self.method}: b2 needs its classifier, the others none")
        if (self.method == "b2") != (self.pose_source == "taught"):
            raise ValueError("b2 starts from the taught pose (pose_source 'taught'), alone")
        return self


class CollectJob(Command):
    """Embodied data collection (eq. 9): the robot places the board and takes both cameras'
    images; writes HOME/datasets/DATASET and, with ``record``, its session MCAP."""

    run: ClassVar[RunOptions] = RunOptions(progress=PROGRESS)
    kind: Literal["collect"] = "collect"
    task: TaskName
    points: int = Field(ge=1, le=1000, description="board placements (m)", examples=[30])
    poses: int = Field(
        ge=1, le=100, description="bottleneck offsets per placement (n)", examples=[4]
    )
    dataset: Name | None = Field(None, description="default: TASK_embodied_MxN_sSEED")
    seed: Seed = 0
    scene: Scene = "semi_structured"
    spec: Spec | None = None
    record: bool = Field(True, description="record the session to MCAP")
    overwrite: bool = Field(
        False, description="replace a dataset of that name, or discard what a killed one left"
    )

    def dataset_name(self) -> str:
        return self.dataset or f"{self.task}_embodied_{self.points}x{self.poses}_s{self.seed}"


class ReproduceJob(Command):
    """The whole pipeline from an empty workspace, and its report: collection, labels,
    calibration, detectors, the residual and Table III's evaluation."""

    run: ClassVar[RunOptions] = RunOptions(progress=PROGRESS)
    kind: Literal["reproduce"] = "reproduce"
    task: Task
    budget: Literal["quick", "hour", "full"] = Field(
        "full",
        description="quick: plumbing, not quality; hour: a deployed policy within an hour on "
        "two cores; full: the paper's scale",
    )
    methods: list[Reproducible] = Field(
        list(REPRODUCIBLE),
        min_length=1,
        description="the methods Table III evaluates, like base,ours; the residual and b2's "
        "classifier are trained whichever are named",
    )
    seeds: list[Seed] = Field(
        [0],
        min_length=1,
        max_length=10,
        description="pipeline seeds (collection, annotator, pre-training, training), like "
        "0,1,2: one run each, and their mean and range",
    )
    seed: TrialSeed = Field(
        default_factory=_report_seed,
        description="the evaluation's trials: 'report' (the default), 'dev' or an integer "
        "(development: below 100000)",
    )

    @model_validator(mode="after")
    def _distinct(self) -> ReproduceJob:
        for name, values in (("methods", self.methods), ("seeds", self.seeds)):
            if len(set(values)) < len(values):
                raise ValueError(f"{name} are named twice: {values}")
        return self


class TeachJob(Command):
    """Teach a task by a scripted demonstration: a built-in task, or a part file; writes its
    spec (and a new part's file beside it) under HOME/tasks."""

    run: ClassVar[RunOptions] = RunOptions(Output("spec file (default: HOME/tasks/NAME.json)"))
    example: ClassVar[str | None] = "--task peg"
    kind: Literal["teach"] = "teach"
    task: Task | None = Field(None, description="a built-in task")
    part: Annotated[Name, Under("parts", "{}.part.json")] | None = Field(
        None, description="a part file (cm4rasse.part/1): HOME/parts/NAME.part.json, or a path"
    )

    @model_validator(mode="after")
    def _one(self) -> TeachJob:
        if (self.task is None) == (self.part is None):
            raise ValueError("teach takes a built-in task or a part file, one of them")
        return self


class TrainPolicyJob(Command):
    """Train the residual policy (SAC) in the classroom with the curriculum (eq. 8, 13, 14);
    writes the run HOME/policies/NAME, resumed if present unless ``fresh``."""

    run: ClassVar[RunOptions] = RunOptions(
        Output("run directory (default: HOME/policies/NAME)"), PROGRESS
    )
    kind: Literal["train_policy"] = "train_policy"
    task: Task
    method: Residual = "ours"
    episodes: int = Field(300, ge=1, le=100_000)
    seed: Seed = 0
    name: Name | None = Field(None, description="the run's name (default: TASK_METHOD_sSEED)")
    fresh: bool = Field(False, description="discard a previous run of that name")
    checkpoint_every: int = Field(25, ge=1, le=10_000, description="episodes per checkpoint")
    max_steps: int = Field(120, ge=1, le=1000, description="policy steps per episode")
    gradient_steps: int = Field(200, ge=0, le=10_000, description="SAC updates per episode")
    learning_starts: int = Field(600, ge=0, le=1_000_000, description="random steps first")
    axes: str = Field(
        "x,y,z",
        pattern=r"^(x|y|z|rx|ry|rz)(,(x|y|z|rx|ry|rz))*$",
        description="components of F_d the residual sets",
    )
    shared_encoder: bool = Field(
        False, description="DrQ's one extractor, trained by the TD loss, read detached"
    )
    sequential: bool = Field(
        False, description="each episode's updates before the next (default: on a second core)"
    )
    threads: Threads = 1
    attention_detector: Annotated[Name, Under("models", keywords=("auto", "oracle"))] = Field(
        "auto",
        description="crop with this attention detector, as deployed; auto: the task's newest "
        "fine-tuned one; oracle: the simulator's box (an ablation)",
    )

    def run_name(self) -> str:
        return self.name or f"{self.task}_{self.method}_s{self.seed}"


class LabelSimulatedJob(Command):
    """The simulated annotator clicks the k + k images the calibration asks a person for
    (a person labels them on the dashboard's Labelling page); writes labels/manual.json."""

    kind: Literal["label_simulated"] = "label_simulated"
    dataset: Name
    simulated: bool = Field(
        True, description="the simulated annotator (manual labels: the Labelling page)"
    )
    k: int = Field(8, ge=3, le=1000, description="images per camera")
    sigma: float = Field(2.0, ge=0.0, le=50.0, description="click noise (px)")
    seed: Seed = 0

    @model_validator(mode="after")
    def _simulated(self) -> LabelSimulatedJob:
        if not self.simulated:
            raise ValueError(
                "manual labels come from the dashboard's Labelling page; this command runs the "
                "simulated annotator"
            )
        return self


class CalibrateJob(Command):
    """Fit cTr, rTc and J (eq. 10-12) from the manual labels, Table I's STDs; with
    ``refine_global``, refit them on that detector's boxes over every image."""

    run: ClassVar[RunOptions] = RunOptions(progress="of a refit, image by image")
    kind: Literal["calibrate"] = "calibrate"
    dataset: Name
    refine_global: Model | None = Field(
        None,
        description="global detector whose boxes refit cTr, rTc and the features after a first "
        "fit (the pre-trained one before autolabel, the fine-tuned one after); a refit that "
        "disagrees with the clicks is not used",
    )
    refine_attention: Model | None = Field(None, description="with refine_global: refit J")

    @model_validator(mode="after")
    def _refine_global_first(self) -> CalibrateJob:
        if self.refine_attention is not None and self.refine_global is None:
            raise ValueError("refine_attention needs refine_global")
        return self


class AutolabelJob(Command):
    """Label every image from the calibration; YOLO and COCO export in DATASET/export."""

    kind: Literal["autolabel"] = "autolabel"
    dataset: Name
    val_fraction: float = Field(0.2, ge=0.0, le=0.9)
    seed: Seed = 0


class _DetectorTraining(Command):
    """What pre-training and training a detector share."""

    run: ClassVar[RunOptions] = RunOptions(progress=PROGRESS)
    view: View
    epochs: int = Field(60, ge=1, le=10_000)
    batch_size: int = Field(8, ge=1, le=256)
    lr: float = Field(2e-3, gt=0.0, le=1.0)
    seed: Seed = 0
    width: int = Field(16, ge=4, le=128, description="channels at stride 4")
    name: Name | None = Field(None, description="the run under HOME/models")
    fresh: bool = Field(False, description="discard a previous run of the name")
    threads: Threads = 1


class PretrainDetectorJob(_DetectorTraining):
    """Pre-train a detector on a rendered, procedurally varied set (HOME/datasets/synthetic-…,
    rendered unless it exists); writes HOME/models/NAME (default pretrained-VIEW)."""

    kind: Literal["pretrain_detector"] = "pretrain_detector"
    epochs: int = Field(30, ge=1, le=10_000)
    task: Task = Field("peg", description="whose S_uncon the boards are placed in")
    samples: int = Field(2000, ge=2, le=100_000, description="rendered samples")
    boards: int = Field(6, ge=1, le=100, description="board variants, at most one per sample")

    @model_validator(mode="after")
    def _boards_fit(self) -> PretrainDetectorJob:
        if self.boards > self.samples:
            raise ValueError(f"boards ({self.boards}) must not exceed samples ({self.samples})")
        return self

    def run_name(self) -> str:
        return self.name or f"pretrained-{self.view}"


class TrainDetectorJob(_DetectorTraining):
    """Fine-tune (``init``) or train a detector on a dataset's auto-labels (eq. 2, eq. 5);
    writes HOME/models/NAME (default DATASET-VIEW, or DATASET-VIEW-scratch without init)."""

    kind: Literal["train_detector"] = "train_detector"
    dataset: Name
    init: Model | None = Field(None, description="pre-trained model (under HOME/models)")
    augment_to: int | None = Field(
        None,
        ge=1,
        le=100_000,
        description="images per epoch: the training split repeated, each draw augmented afresh",
    )

    def run_name(self) -> str:
        return self.name or f"{self.dataset}-{self.view}{'' if self.init else '-scratch'}"


class EvalDetectorJob(Command):
    """Table II's figures: P, R, mAP@.5, mAP@.5:.95 (pycocotools) and localisation error;
    writes nothing but its result."""

    kind: Literal["eval_detector"] = "eval_detector"
    dataset: Name
    model: Model = Field(description="the detector (under HOME/models, or a path)")
    split: Literal["train", "val"] = "val"
    calibration: Calibration | None = Field(
        None, description="calibration for eq. 3-4 (default: the dataset's)"
    )
    threads: Threads = 1


class TrainClassifierJob(Command):
    """Baseline 2's eye-in-hand offset classifier, on a dataset's images and offsets; writes
    HOME/models/NAME (default DATASET-offsets)."""

    kind: Literal["train_classifier"] = "train_classifier"
    dataset: Name
    name: Name | None = None
    epochs: int = Field(60, ge=1, le=10_000)
    seed: Seed = 0
    threads: Threads = 1

    def run_name(self) -> str:
        return self.name or f"{self.dataset}-offsets"


JOBS = (
    EvaluateJob,
    CollectJob,
    ReproduceJob,
    TeachJob,
    TrainPolicyJob,
    LabelSimulatedJob,
    CalibrateJob,
    AutolabelJob,
    PretrainDetectorJob,
    TrainDetectorJob,
    EvalDetectorJob,
    TrainClassifierJob,
)
JobRequest = Annotated[
    EvaluateJob
    | CollectJob
    | ReproduceJob
    | TeachJob
    | TrainPolicyJob
    | LabelSimulatedJob
    | CalibrateJob
    | AutolabelJob
    | PretrainDetectorJob
    | TrainDetectorJob
    | EvalDetectorJob
    | TrainClassifierJob,
    Field(discriminator="kind"),
]


# ---------------------------------------------------------------------- the command line only
class SnapshotCommand(Command):
    """PNG images from both cameras at home and at the bottleneck."""

    run: ClassVar[RunOptions] = RunOptions(Output("output directory", required=True))
    task: Literal["peg", "gear", "all"] = "all"


class PartCheckCommand(Command):
    """Validate a part file (cm4rasse.part/1): its fit, or the one line that says why not."""

    file: Annotated[str, Cli(positional=True)] = Field(description="the part file")


class RecordingsInfoCommand(Command):
    """Channels, counts, duration and outcome of an MCAP recording."""

    file: Annotated[str, Cli(positional=True)] = Field(description="the recording")


class ReplayCommand(Command):
    """Replay a recording in a 3D view of its own (play, speed, scrub)."""

    run: ClassVar[RunOptions] = RunOptions(
        progress="json: print the state as JSON lines, stop when stdin closes", json=False
    )
    file: Annotated[str, Cli(positional=True)] = Field(description="the recording")
    host: str = Field("127.0.0.1", description="loopback only (serve relays it elsewhere)")
    port: int = Field(8080, ge=0, le=65535, description="0: any free port")


class ServeCommand(DeployedStack):
    """The dashboard: REST API, pages, the live 3D view of the cell (viser)."""

    run: ClassVar[RunOptions] = RunOptions(json=False)
    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535, description="the dashboard and its API")
    viser_port: int = Field(8080, ge=0, le=65535, description="live 3D view (loopback)")
    replay_port: int = Field(8081, ge=0, le=65535, description="replay 3D view (loopback)")
    token_file: Annotated[str, Cli(metavar="PATH")] | None = Field(
        None,
        description="the token every request for data needs, from this file (preferred; or "
        "the environment's CM4RASSE_TOKEN); required off loopback, where a random one is "
        "made per run and printed in the URL to open",
    )
    token: str | None = Field(
        None,
        description="the token on the command line (visible in ps and shell history: prefer "
        "--token-file or CM4RASSE_TOKEN)",
    )
    no_token: bool = Field(False, description="no token on loopback (refused elsewhere)")
    allow_host: Annotated[list[str], Cli(metavar="NAME[:PORT]")] = Field(
        [],
        description="a host name the dashboard answers to besides loopback and the address "
        "it is reached at (a name in DNS or behind a proxy); repeatable",
    )
    task: Task = Field("peg", description="the live cell's first task")
    speed: float = Field(1.0, gt=0.0, le=20.0, description="simulation speed (× real time)")
    record: bool = Field(True, description="record the live session to MCAP")
    job_nice: int = Field(
        JOB_NICE,
        ge=0,
        le=19,
        description="niceness added to the jobs, so the live view keeps its rate",
    )
    job_cores: Annotated[int, Cli(metavar="N")] | None = Field(
        None, ge=1, description="CPUs the dashboard's jobs are held to (default: all but one)"
    )


#: The ``cm4rasse`` command tree: a group's commands, or a command at the top.
TREE: dict[str, type[Command] | dict[str, type[Command]]] = {
    "reproduce": ReproduceJob,
    "serve": ServeCommand,
    "snapshot": SnapshotCommand,
    "teach": TeachJob,
    "part": {"check": PartCheckCommand},
    "dataset": {
        "collect": CollectJob,
        "label": LabelSimulatedJob,
        "calibrate": CalibrateJob,
        "autolabel": AutolabelJob,
    },
    "detector": {
        "pretrain": PretrainDetectorJob,
        "train": TrainDetectorJob,
        "eval": EvalDetectorJob,
    },
    "policy": {
        "train": TrainPolicyJob,
        "evaluate": EvaluateJob,
        "train-classifier": TrainClassifierJob,
    },
    "recordings": {"info": RecordingsInfoCommand, "replay": ReplayCommand},
}
GROUPS = {
    "part": "part files (cm4rasse.part/1)",
    "dataset": "a dataset: collect it, label it, calibrate the cell, auto-label it",
    "detector": "the detectors: pre-train, fine-tune, evaluate (Table II)",
    "policy": "the residual policy and baseline 2's classifier: train, evaluate (Table III)",
    "recordings": "MCAP recordings: inspect, replay",
}
#: The 0.3 names, hidden from the help, kept for one release.
ALIASES = {
    "collect": ("dataset", "collect"),
    "label": ("dataset", "label"),
    "calibrate": ("dataset", "calibrate"),
    "autolabel": ("dataset", "autolabel"),
    "pretrain-detector": ("detector", "pretrain"),
    "train-detector": ("detector", "train"),
    "eval-detector": ("detector", "eval"),
    "train-policy": ("policy", "train"),
    "evaluate": ("policy", "evaluate"),
    "train-offset-classifier": ("policy", "train-classifier"),
    "replay": ("recordings", "replay"),
}


def command_path(model: type[Command]) -> tuple[str, ...]:
    """Where ``model`` sits in :data:`TREE`: ``("policy", "evaluate")``."""
    for name, node in TREE.items():
        if node is model:
            return (name,)
        if isinstance(node, dict):
            for sub, leaf in node.items():
                if leaf is model:
                    return (name, sub)
    raise KeyError(model.__name__)
