"""Wire messages of the REST API (pydantic): one module, every request and response typed."""

from __future__ import annotations

from enum import StrEnum
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

Task = Literal["peg", "gear"]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class EvaluateJob(_Strict):
    """``cm4rasse evaluate`` as a job."""

    kind: Literal["evaluate"]
    task: Task
    method: Literal["base"] = "base"
    pose_source: Literal["oracle"] = "oracle"
    error_mm: float = Field(0.0, ge=0.0, le=50.0)
    trials: int = Field(10, ge=1, le=1000)
    seed: int = Field(0, ge=0)
    workers: int = Field(1, ge=1, le=8)
    record: bool = False


class TeachJob(_Strict):
    """``cm4rasse teach --builtin`` as a job: writes ``HOME/tasks/TASK.json``."""

    kind: Literal["teach"]
    task: Task


JobRequest = Annotated[EvaluateJob | TeachJob, Field(discriminator="kind")]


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


class JobList(BaseModel):
    jobs: list[JobInfo]


class ErrorMessage(BaseModel):
    detail: str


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
