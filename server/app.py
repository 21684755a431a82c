"""The FastAPI backend: REST under ``/api``, the browser pages of ``web_assets/`` at ``/``.

Every request is validated by the models of :mod:`server.api_models` (bodies parsed as strict
JSON, :mod:`server.strict_json`); bad input gets a 4xx with a message that says what is wrong,
and changes nothing. In front of every route and websocket, :mod:`server.guard` checks Host,
Origin and Content-Type, and the token when the server has one: every request under ``/api``
but health and config needs it, and so do the 3D views, which the app relays from loopback
(:mod:`server.viser_proxy`).
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterable, Iterator
from contextlib import asynccontextmanager
from importlib import resources
from importlib.metadata import version
from pathlib import Path
from typing import Annotated

from fastapi import Body, FastAPI, HTTPException
from fastapi.responses import FileResponse, JSONResponse, PlainTextResponse, Response
from fastapi.staticfiles import StaticFiles

from policy.task.task_spec import taught_tasks
from server.api_models import (
    INVALID,
    UNREADABLE_BODY,
    ErrorMessage,
    JobFiles,
    JobInfo,
    JobList,
    RecordingList,
    ReplayRequest,
    ReplayState,
    Responses,
    TaskList,
    TaskSummary,
)
from server.commands import JobRequest
from server.guard import Guard, allowed_hosts
from server.jobs import InvalidJob, JobConflict, JobRunner, NotAJobFile, UnknownJob
from server.labelling.labelling_api import labelling_routes
from server.replay.recording_list import (
    BadRecordingPath,
    NoSuchRecording,
    RecordingIndex,
    RecordingInUse,
    delete_recording,
    recording_path,
)
from server.replay.replay_host import ReplayError, ReplayHost
from server.strict_json import StrictJSONRoute
from server.viser_proxy import viser_routes

#: The pages, as package data: found in a wheel's site-packages as in a source checkout.
WEB_ASSETS = Path(str(resources.files("web_assets")))
MAX_BODY = 64 * 1024  # bytes: no job request is anywhere near this
#: The refusals of :mod:`server.guard`, which any route may answer.
GUARD_RESPONSES: Responses = {
    code: {"model": ErrorMessage, "description": what}
    for code, what in (
        (401, "the token is due and missing or wrong"),
        (404, "a path component over 255 bytes"),
        (403, "a Host this server does not answer to, or a page of another origin"),
        (415, "a request that changes state without Content-Type: application/json"),
    )
}


class BodyLimit:
    """ASGI middleware: a request body over ``limit`` bytes gets 413, whether its
    Content-Length says so up front or a chunked body grows past it while it is read."""

    def __init__(self, app, limit: int) -> None:
        self.app, self.limit = app, limit

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        length = dict(scope["headers"]).get(b"content-length", b"")
        if length.isdigit() and int(length) > self.limit:
            response = JSONResponse({"detail": self._too_large()}, status_code=413)
            return await response(scope, receive, send)
        seen = 0

        async def counted():
            nonlocal seen
            message = await receive()
            seen += len(message.get("body", b""))
            if seen > self.limit:  # the route's reading of the body fails with this
                raise HTTPException(413, self._too_large())
            return message

        return await self.app(scope, counted, send)

    def _too_large(self) -> str:
        return f"request body over {self.limit} bytes"


def create_app(
    runner: JobRunner,
    token: str | None = None,
    viser_port: int = 8080,
    replays: ReplayHost | None = None,
    allow_hosts: Iterable[str] = (),
) -> FastAPI:
    """The app; ``token``: the one every request for data needs (None: none); ``viser_port`` is
    the live 3D view's on loopback, ``replays`` serves the replay view (default: loopback, a
    port the OS picks), both relayed under ``/viser/``; ``allow_hosts``: the host names it
    answers to besides loopback and its own address (:func:`server.guard.allowed_hosts`;
    ValueError for one that is no host name)."""
    hosts = allowed_hosts(allow_hosts)
    replays = replays or ReplayHost()

    @asynccontextmanager
    async def lifespan(_app: FastAPI):
        yield
        replays.close()

    app = FastAPI(
        title="cm4rasse",
        version=version("cm4rasse"),
        description=(__doc__ or "").splitlines()[0],
        lifespan=lifespan,
        responses=GUARD_RESPONSES,
    )
    app.router.route_class = StrictJSONRoute
    app.state.recordings = RecordingIndex(runner.home)
    app.add_middleware(BodyLimit, limit=MAX_BODY)
    app.add_middleware(Guard, token=token, hosts=hosts)

    missing: Responses = {404: {"model": ErrorMessage}}

    def replay_port() -> int | None:
        state = replays.state()
        return None if state is None else state.port

    def job_or_404(job_id: str) -> JobInfo:
        try:
            return runner.get(job_id)
        except UnknownJob:
            raise HTTPException(404, f"no job {job_id!r}") from None

    @app.get("/api/health")
    def health() -> dict:
        return {"status": "ok"}

    @app.get("/api/config")
    def config() -> dict:
        """What the pages need to know: where the 3D views are relayed, whether a token is due."""
        return {
            "live_view": "/viser/live/",
            "replay_view": "/viser/replay/",
            "token_required": token is not None,
        }

    @app.get("/api/tasks", response_model=TaskList)
    def list_tasks() -> TaskList:
        """The tasks a run can name: built-in, and taught under ``HOME/tasks``."""
        tasks = taught_tasks(Path(runner.home) / "tasks")
        return TaskList(tasks=[TaskSummary.model_validate(t) for t in tasks])

    @app.get("/api/jobs", response_model=JobList)
    def list_jobs() -> JobList:
        return JobList(jobs=runner.list())

    @app.post(
        "/api/jobs",
        response_model=JobInfo,
        status_code=201,
        responses={409: {"model": ErrorMessage}, **INVALID, **UNREADABLE_BODY},
    )
    def start_job(request: Annotated[JobRequest, Body()]) -> JobInfo:
        try:
            return runner.start(request)
        except JobConflict as e:
            raise HTTPException(409, str(e)) from None
        except InvalidJob as e:
            raise HTTPException(422, str(e)) from None

    @app.get("/api/jobs/{job_id}", response_model=JobInfo, responses={404: {"model": ErrorMessage}})
    def get_job(job_id: str) -> JobInfo:
        return job_or_404(job_id)

    @app.post(
        "/api/jobs/{job_id}/cancel",
        response_model=JobInfo,
        responses={404: {"model": ErrorMessage}},
    )
    def cancel_job(job_id: str) -> JobInfo:
        job_or_404(job_id)
        return runner.cancel(job_id)

    @app.get(
        "/api/jobs/{job_id}/log",
        responses={200: {"content": {"text/plain": {"schema": {"type": "string"}}}}, **missing},
    )
    def job_log(job_id: str) -> PlainTextResponse:
        """The job's output (text); a 404 answers in JSON like every refusal."""
        job_or_404(job_id)
        return PlainTextResponse(runner.log(job_id))

    @app.get("/api/jobs/{job_id}/files", response_model=JobFiles, responses=missing)
    def job_files(job_id: str) -> JobFiles:
        """The files the job wrote (its results, plots, checkpoints, recordings)."""
        job_or_404(job_id)
        return JobFiles(files=runner.files(job_id))

    @app.get("/api/jobs/{job_id}/files/{path:path}", response_class=FileResponse, responses=missing)
    def job_file(job_id: str, path: str) -> FileResponse:
        job_or_404(job_id)
        try:
            return FileResponse(runner.file(job_id, path))
        except NotAJobFile as e:
            raise HTTPException(404, str(e)) from None

    @app.get("/api/recordings", response_model=RecordingList)
    def recordings() -> Response:
        """Every MCAP file in the workspace with task, method, duration, outcome and state."""
        return Response(app.state.recordings.json(), media_type="application/json")

    @app.delete(
        "/api/recordings/{path:path}",
        status_code=204,
        responses={**missing, 409: {"model": ErrorMessage}, **INVALID},
    )
    def delete_recording_file(path: str) -> None:
        """Delete one recording (the page asks first); refused (409) while it is written."""
        try:
            delete_recording(runner.home, path, runner.check_free)
        except NoSuchRecording as e:
            raise HTTPException(404, str(e)) from None
        except BadRecordingPath as e:
            raise HTTPException(422, str(e)) from None
        except (JobConflict, RecordingInUse) as e:
            raise HTTPException(409, str(e)) from None

    @app.post(
        "/api/replay",
        response_model=ReplayState,
        responses={**missing, **INVALID, **UNREADABLE_BODY},
    )
    def open_replay(request: Annotated[ReplayRequest, Body()]) -> ReplayState:
        """Replay a recording in the replay 3D view (replacing the one open); where it is served."""
        try:
            path = recording_path(runner.home, request.path)
            shown = path.relative_to(Path(runner.home).resolve()).as_posix()  # as listed
            opened = replays.open(path, shown)
            return opened if request.t is None else replays.seek(request.t)
        except NoSuchRecording as e:
            raise HTTPException(404, str(e)) from None
        except (BadRecordingPath, ReplayError) as e:
            raise HTTPException(422, str(e)) from None

    @app.get("/api/replay", response_model=ReplayState, responses={404: {"model": ErrorMessage}})
    def replay_state() -> ReplayState:
        """The open replay: its file, port, time, whether it plays."""
        state = replays.state()
        if state is None:
            raise HTTPException(404, "no replay is open")
        return state

    @app.delete("/api/replay", status_code=204)
    def close_replay() -> None:
        """Close the open replay (its process stops; the page stops drawing its scene)."""
        replays.close()

    app.include_router(labelling_routes(runner))
    app.include_router(viser_routes({"live": lambda: viser_port, "replay": replay_port}))
    if WEB_ASSETS.is_dir():
        app.mount("/", StaticFiles(directory=WEB_ASSETS, html=True), name="web")
    return app


@contextlib.contextmanager
def serving(app: FastAPI, host: str = "127.0.0.1") -> Iterator[str]:
    """``app`` served by uvicorn on a port the OS picks, on a thread of this process (for
    benchmarks and tests; ``cm4rasse serve`` runs uvicorn itself); yields its base URL."""
    import uvicorn

    server = uvicorn.Server(uvicorn.Config(app, host=host, port=0, log_level="warning"))
    thread = threading.Thread(target=server.run, name="uvicorn", daemon=True)
    thread.start()
    while not server.started:  # uvicorn sets this once it listens
        thread.join(0.05)
        if not thread.is_alive():
            raise RuntimeError("uvicorn stopped before it listened")
    port = server.servers[0].sockets[0].getsockname()[1]
    try:
        yield f"http://{host}:{port}"
    finally:
        server.should_exit = True
        thread.join(10)
