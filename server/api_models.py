"""Wire messages of the REST API (pydantic): one module, every request and response typed."""

from __future__ import annotations

from enum import StrEnum
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

Task = Literal["peg", "gear"]
#: A task a run can name: a built-in one, or one taught under ``HOME/tasks`` (``GET /api/tasks``).
TaskName = Annotated[
    str,
    Field(
        pattern=r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$",
        description="peg, gear, or a task taught under HOME/tasks",
        examples=["peg"],
    ),
]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


#: A name of a dataset, model or run under the workspace: no path separators, no leading dot.
Name = Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$", examples=["d"])]
#: The residual methods of ``policy.residual.methods.METHODS`` (a test keeps the two in step).
ResidualMethod = Literal["ours", "b3", "b4", "b5"]
MODEL_FREE_METHODS = ("base", "b1", "spiral")
View = Literal["global", "attention"]
Threads = Annotated[int, Field(ge=1, le=8, description="torch threads")]
#: A scene-variation setting: built-in (``policy/task/scenes``) or a file ``HOME/scenes/NAME.json``.
Scene = Annotated[Name, Field(description="built-in (semi_structured, clean) or HOME/scenes/NAME")]


SPEC = "a taught task spec HOME/tasks/NAME.json (the teaching panel saves them); default: built-in"


class EvaluateJob(_Strict):
    """``cm4rasse evaluate`` as a job; ``record``: an MCAP per trial in ``HOME/recordings/JOB``."""

    kind: Literal["evaluate"]
    task: TaskName
    method: Literal["base", "b1", "spiral", "b2", "ours", "b3", "b4", "b5"] = "base"
    model: Name | None = Field(
        None,
        description="a trained residual under HOME/policies (ours, b3, b4, b5), or b2's offset "
        "classifier under HOME/models",
    )
    cell: Literal["semi_structured", "classroom"] = "semi_structured"
    pose_source: Literal["oracle", "detector", "taught"] = Field(
        "oracle", description="the simulator's pose, the global detector's, or the taught (b2)"
    )
    detector: Name | None = Field(None, description="global detector under HOME/models")
    calibration: Name | None = Field(None, description="dataset whose calibration.json is used")
    attention_detector: Name | None = Field(None, description="under HOME/models, for the crop")
    scene: Scene | None = None
    spec: Name | None = Field(None, description=SPEC)
    error_mm: float = Field(0.0, ge=0.0, le=50.0)
    trials: int = Field(10, ge=1, le=1000)
    seed: int = Field(0, ge=0)
    workers: int = Field(1, ge=1, le=8)
    record: bool = False
    record_images: bool = Field(False, description="also record both cameras")

    @model_validator(mode="after")
    def _consistent(self) -> EvaluateJob:
        """The combinations the command refuses, refused here (422) instead of a job that
        fails when it starts."""
        if (self.pose_source == "detector") != (None not in (self.detector, self.calibration)):
            raise ValueError(
                "pose_source 'detector' needs detector and calibration, 'oracle' and 'taught' "
                "neither"
            )
        if (self.method in MODEL_FREE_METHODS) != (self.model is None):
            raise ValueError(f"method {self.method} needs a model; base, b1 and spiral take none")
        if (self.method == "b2") != (self.pose_source == "taught"):
            raise ValueError("b2 starts from the taught pose (pose_source 'taught'), alone")
        return self


class CollectJob(_Strict):
    """``cm4rasse collect`` (eq. 9): writes ``HOME/datasets/DATASET`` (default
    ``TASK_embodied_MxN_sSEED``) and, unless ``no_record``, its session MCAP
    ``HOME/recordings/collect_DATASET.mcap``; ``overwrite``: replace a dataset of that name, or
    discard what a killed collection left of it (refused otherwise)."""

    kind: Literal["collect"]
    task: TaskName
    points: int = Field(ge=1, le=1000, description="board placements (m)")
    poses: int = Field(ge=1, le=100, description="bottleneck offsets per placement (n)")
    dataset: Name | None = None
    seed: int = Field(0, ge=0)
    scene: Scene = "semi_structured"
    spec: Name | None = Field(None, description=SPEC)
    no_record: bool = False
    overwrite: bool = False


class ReproduceJob(_Strict):
    """``cm4rasse reproduce``: the whole pipeline for TASK in the workspace (its
    ``repro-BUDGET-TASK`` dataset, detectors, residual run and report); budget ``quick``:
    plumbing, not quality; ``hour``: a deployed policy within an hour; ``full``: the paper's
    scale; ``methods``: the distinct ones of base, b1, spiral, b2, ours that Table III
    evaluates."""

    kind: Literal["reproduce"]
    task: Task
    budget: Literal["quick", "hour", "full"] = "full"
    methods: str = Field(
        "base,b1,spiral,b2,ours",
        pattern=r"^(base|b1|spiral|b2|ours)(,(base|b1|spiral|b2|ours))*$",
        description="comma-separated methods to evaluate",
    )

    @model_validator(mode="after")
    def _distinct(self) -> ReproduceJob:
        names = self.methods.split(",")
        if len(set(names)) < len(names):
            raise ValueError(f"methods are named twice: {self.methods}")
        return self


class TeachJob(_Strict):
    """``cm4rasse teach --builtin`` as a job: writes ``HOME/tasks/TASK.json``."""

    kind: Literal["teach"]
    task: Task


class TrainPolicyJob(_Strict):
    """``cm4rasse train-policy``: writes the run directory ``HOME/policies/NAME`` (default
    ``TASK_METHOD_sSEED``), resumed if present unless ``fresh``."""

    kind: Literal["train_policy"]
    task: Task
    method: ResidualMethod = "ours"
    episodes: int = Field(300, ge=1, le=100_000)
    seed: int = Field(0, ge=0)
    name: Name | None = None
    fresh: bool = False
    checkpoint_every: int = Field(25, ge=1, le=10_000)
    max_steps: int = Field(120, ge=1, le=1000)
    gradient_steps: int = Field(200, ge=0, le=10_000)
    learning_starts: int = Field(600, ge=0, le=1_000_000)
    shared_encoder: bool = Field(False, description="DrQ's one extractor, trained by the TD loss")
    threads: Threads = 1
    attention_detector: Name | None = Field(
        None,
        description="crop with this detector under HOME/models, as deployed; default: the "
        "task's newest fine-tuned attention detector; 'oracle': the simulator's box",
    )


class LabelSimulatedJob(_Strict):
    """``cm4rasse label --simulated``: the simulated annotator writes
    ``HOME/datasets/DATASET/labels/manual.json`` for the k + k images a person would label."""

    kind: Literal["label_simulated"]
    dataset: Name
    k: int = Field(8, ge=3, le=1000, description="images per camera")
    sigma: float = Field(2.0, ge=0.0, le=50.0, description="click noise (px)")
    seed: int = Field(0, ge=0)


class CalibrateJob(_Strict):
    """``cm4rasse calibrate``: fits eq. 10-12, writes ``HOME/datasets/DATASET/calibration.json``;
    with ``refine_global``, refits it on that detector's boxes over every image (progress
    image by image)."""

    kind: Literal["calibrate"]
    dataset: Name
    refine_global: Name | None = Field(None, description="global detector under HOME/models")
    refine_attention: Name | None = Field(None, description="with refine_global: refit J")

    @model_validator(mode="after")
    def _refine_global_first(self) -> CalibrateJob:
        if self.refine_attention is not None and self.refine_global is None:
            raise ValueError("refine_attention needs refine_global")
        return self


class AutolabelJob(_Strict):
    """``cm4rasse autolabel``: writes ``HOME/datasets/DATASET/export`` (YOLO and COCO)."""

    kind: Literal["autolabel"]
    dataset: Name
    val_fraction: float = Field(0.2, ge=0.0, le=0.9)
    seed: int = Field(0, ge=0)


class _DetectorTraining(_Strict):
    """What pre-training and training a detector share; ``name``: the run under HOME/models."""

    view: View
    epochs: int = Field(60, ge=1, le=10_000)
    batch_size: int = Field(8, ge=1, le=256)
    lr: float = Field(2e-3, gt=0.0, le=1.0)
    seed: int = Field(0, ge=0)
    width: int = Field(16, ge=4, le=128, description="channels at stride 4")
    name: Name | None = None
    fresh: bool = False
    threads: Threads = 1


class PretrainDetectorJob(_DetectorTraining):
    """``cm4rasse pretrain-detector``: renders ``HOME/datasets/synthetic-…`` unless it exists,
    writes ``HOME/models/NAME`` (default ``pretrained-VIEW``)."""

    kind: Literal["pretrain_detector"]
    epochs: int = Field(30, ge=1, le=10_000)
    task: Task = "peg"
    samples: int = Field(2000, ge=2, le=100_000, description="rendered samples")
    boards: int = Field(6, ge=1, le=100, description="board variants, at most one per sample")

    @model_validator(mode="after")
    def _boards_fit(self) -> PretrainDetectorJob:
        if self.boards > self.samples:
            raise ValueError(f"boards ({self.boards}) must not exceed samples ({self.samples})")
        return self


class TrainDetectorJob(_DetectorTraining):
    """``cm4rasse train-detector``: writes ``HOME/models/NAME`` (default ``DATASET-VIEW``, or
    ``DATASET-VIEW-scratch`` without ``init``)."""

    kind: Literal["train_detector"]
    dataset: Name
    init: Name | None = Field(None, description="pre-trained model under HOME/models")


class EvalDetectorJob(_Strict):
    """``cm4rasse eval-detector``: Table II's figures; writes nothing but its result."""

    kind: Literal["eval_detector"]
    dataset: Name
    model: Name
    split: Literal["train", "val"] = "val"
    threads: Threads = 1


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
    | EvalDetectorJob,
    Field(discriminator="kind"),
]


class TaskSummary(BaseModel):
    """A task a run can name (``policy.task.task_spec.taught_tasks``)."""

    name: str
    builtin: bool
    kind: Literal["peg", "gear"] | None = None  # which side holds the bore: board or part
    part: str | None = None
    error: str | None = None  # why a taught spec does not load


class TaskList(BaseModel):
    tasks: list[TaskSummary]


class JobState(StrEnum):
    QUEUED = "queued"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    CANCELLED = "cancelled"


class JobInfo(BaseModel):
    id: str
    kind: str
    request: dict
    state: JobState
    progress: float = 0.0
    created: float
    started: float | None = None
    finished: float | None = None
    returncode: int | None = None
    result: dict | None = None
    error: str | None = None
    outputs: list[str] = []  # what it writes, relative to the workspace
    pid: int | None = None  # of the job's process, whose group runs the subcommand
    process_start: int | None = None  # its start (clock ticks after boot): a reused PID is not it


class JobList(BaseModel):
    jobs: list[JobInfo]


class JobFiles(BaseModel):
    files: list[str]  # relative to the workspace


class ErrorMessage(BaseModel):
    detail: str


class InvalidRequest(BaseModel):
    """A 422 answer: the app's own message, or pydantic's list of what did not validate."""

    detail: str | list[dict]


#: How refusals are documented: 400 is FastAPI's answer to a body it cannot decode (not UTF-8).
UNREADABLE_BODY = {400: {"model": ErrorMessage, "description": "a body that cannot be decoded"}}
INVALID = {422: {"model": InvalidRequest}}


class RecordingSummary(BaseModel):
    """One MCAP file of the workspace, from its metadata and summary."""

    path: str  # relative to the workspace, as ``POST /api/replay`` takes it
    size_bytes: int
    modified: float
    state: Literal["complete", "truncated", "open", "unreadable"]
    kind: str | None = None  # evaluate, live, …
    task: str | None = None
    method: str | None = None
    outcome: str | None = None
    duration: float = 0.0
    messages: int = 0
    error: str | None = None  # why an unreadable file cannot be read


class RecordingList(BaseModel):
    recordings: list[RecordingSummary]


class ReplayRequest(_Strict):
    path: str = Field(min_length=1, max_length=1000, description="relative to the workspace")
    t: float | None = Field(None, ge=0.0, description="s from the start to show (default: 0)")


class ReplayState(BaseModel):
    """The dashboard's replay: which file, where its 3D view is served, where it stands."""

    path: str
    port: int
    duration: float
    t: float  # seconds from the recording's start
    playing: bool
    speed: float
    node: str
    tcp: list[float]  # TCP position (m) in the drawn state


# ---------------------------------------------------------------------- labelling
Camera = Literal["eye_to_hand", "eye_in_hand"]
UV = tuple[float, float]


class DatasetSummary(BaseModel):
    """A dataset of the workspace and how far labelling and calibration got."""

    name: str
    task: str
    samples: int
    image_sizes: dict[Camera, tuple[int, int]]
    labelled: int  # finished manual labels
    annotator: str | None  # who made them: human or simulated
    calibrated: bool
    rejected: int  # auto-labels rejected in review


class DatasetList(BaseModel):
    datasets: list[DatasetSummary]
    errors: dict[str, str] = {}  # datasets that cannot be read, and why


class ImageRef(BaseModel):
    id: str  # the image's path inside the dataset, as the label file keys it
    camera: Camera
    size: tuple[int, int]


class ToLabel(BaseModel):
    """The images the calibration asks a person to label (farthest-point choice)."""

    dataset: str
    k: int  # per camera
    images: list[ImageRef]


class PointMark(_Strict):
    """A named point: its pixel ``uv`` (origin at the image's top-left corner), or occluded."""

    uv: UV | None = None
    occluded: Literal[True] | None = None

    @model_validator(mode="after")
    def _one(self) -> PointMark:
        if (self.uv is None) == (self.occluded is None):
            raise ValueError('a point is {"uv": [u, v]} or {"occluded": true}')
        return self


class RoiMark(_Strict):
    """The eye-in-hand ROI box by two corners, or occluded (the structure is not in view)."""

    top_left: UV | None = None
    bottom_right: UV | None = None
    occluded: Literal[True] | None = None

    @model_validator(mode="after")
    def _corners_or_occluded(self) -> RoiMark:
        drawn = self.top_left is not None and self.bottom_right is not None
        bare = self.top_left is None and self.bottom_right is None
        if not (drawn and self.occluded is None or bare and self.occluded):
            raise ValueError(
                'an ROI is {"top_left": [u, v], "bottom_right": [u, v]} or ' '{"occluded": true}'
            )
        return self


class ImageMarks(_Strict):
    """What a person marked on one image, in the label file's terms
    (``perception.dataset.label_set``):
    some or all of the named points of an eye-to-hand image, or an eye-in-hand image's ROI.
    The server adds the camera and the image size; it checks that points lie in the image."""

    points: dict[Literal["board_origin", "feature_1", "feature_2"], PointMark] | None = None
    roi: RoiMark | None = None


class LabelsState(BaseModel):
    """A dataset's labels: finished (label-file JSON by image id) and unfinished."""

    annotator: str
    images: dict[str, dict]
    drafts: dict[str, dict]


class SavedLabel(BaseModel):
    id: str
    finished: bool


class CalibrationResult(BaseModel):
    """The fit of eq. 10-12 from the manual labels and its STDs (Table I): ``std.manual`` on
    the labels, ``std.all`` against the simulator's truth on every image (simulated data)."""

    written: str
    annotator: str
    std: dict[str, dict[str, float]]


class AutoLabel(BaseModel):
    id: str
    camera: Camera
    size: tuple[int, int]
    boxes: list[tuple[int, float, float, float, float]]  # class, u0, v0, u1, v1
    rejected: bool
    corrected: dict | None  # the corrected label, if any


class AutoLabels(BaseModel):
    classes: dict[Camera, list[str]]
    images: list[AutoLabel]
