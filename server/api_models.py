"""Wire messages of the REST API (pydantic): one module, every request and response typed."""

from __future__ import annotations

from enum import StrEnum
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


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
#: FastAPI's ``responses=`` of a route: status → what the OpenAPI document says of it.
Responses = dict[int | str, dict[str, Any]]
UNREADABLE_BODY: Responses = {
    400: {"model": ErrorMessage, "description": "a body that cannot be decoded"}
}
INVALID: Responses = {422: {"model": InvalidRequest}}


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
