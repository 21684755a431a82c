"""The FastAPI backend: REST under ``/api``, the browser pages of ``web_assets/`` at ``/``.

Every request is validated by the models of :mod:`server.api_models`; bad input gets a 4xx with a
message that says what is wrong, and changes nothing. Mutating requests need the token when the
server was started with one (binding anything but loopback requires it), and so do the 3D
views, which the app relays from loopback (:mod:`server.viser_proxy`).
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator
from contextlib import asynccontextmanager
from importlib import resources
from pathlib import Path
from typing import Annotated

from fastapi import Body, Depends, FastAPI, Header, HTTPException
from fastapi.responses import FileResponse, JSONResponse, PlainTextResponse
from fastapi.staticfiles import StaticFiles

from server.api_models import (
    INVALID,
    UNREADABLE_BODY,
    ErrorMessage,
    JobFiles,
    JobInfo,
    JobList,
    JobRequest,
    RecordingList,
    ReplayRequest,
    ReplayState,
)
from server.auth import token_matches
from server.jobs import JobConflict, JobRunner, NotAJobFile, UnknownJob
from server.labelling.labelling_api import labelling_routes
from server.replay.recording_list import (
    BadRecordingPath,
    NoSuchRecording,
    list_recordings,
    recording_path,
)
from server.replay.replay_host import ReplayError, ReplayHost
from server.viser_proxy import viser_routes

#: The pages, as package data: found in a wheel's site-packages as in a source checkout.
WEB_ASSETS = Path(str(resources.files("web_assets")))
MAX_BODY = 64 * 1024  # bytes: no job request is anywhere near this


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
) -> FastAPI:
    """The app; ``viser_port`` is the live 3D view's on loopback, ``replays`` serves the replay
    view (default: loopback, a port the OS picks); both are relayed under ``/viser/``."""
    replays = replays or ReplayHost()

    @asynccontextmanager
    async def lifespan(_app: FastAPI):
        yield
        replays.close()

    app = FastAPI(
        title="cm4rasse", version="0.2.0", description=__doc__.splitlines()[0], lifespan=lifespan
    )

    def authorised(x_cm4rasse_token: str | None = Header(default=None)) -> None:
        if not token_matches(x_cm4rasse_token, token):
            raise HTTPException(401, "missing or wrong X-Cm4rasse-Token header")

    app.add_middleware(BodyLimit, limit=MAX_BODY)

    missing = {404: {"model": ErrorMessage}}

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
        return {"live_view": "/viser/live/", "replay_view": "/viser/replay/",
                "token_required": token is not None}  # fmt: skip

    @app.get("/api/jobs", response_model=JobList)
    def list_jobs() -> JobList:
        return JobList(jobs=runner.list())

    @app.post(
        "/api/jobs", response_model=JobInfo, status_code=201, dependencies=[Depends(authorised)],
        responses={409: {"model": ErrorMessage}, **UNREADABLE_BODY},
    )  # fmt: skip
    def start_job(request: Annotated[JobRequest, Body()]) -> JobInfo:
        try:
            return runner.start(request)
        except JobConflict as e:
            raise HTTPException(409, str(e)) from None

    @app.get("/api/jobs/{job_id}", response_model=JobInfo, responses={404: {"model": ErrorMessage}})
    def get_job(job_id: str) -> JobInfo:
        return job_or_404(job_id)

    @app.post(
        "/api/jobs/{job_id}/cancel", response_model=JobInfo, dependencies=[Depends(authorised)],
        responses={404: {"model": ErrorMessage}},
    )  # fmt: skip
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

    @app.get("/api/jobs/{job_id}/files/{path:path}", response_class=FileResponse,
             responses=missing)  # fmt: skip
    def job_file(job_id: str, path: str) -> FileResponse:
        job_or_404(job_id)
        try:
            return FileResponse(runner.file(job_id, path))
        except NotAJobFile as e:
            raise HTTPException(404, str(e)) from None

    @app.get("/api/recordings", response_model=RecordingList)
    def recordings() -> RecordingList:
        """Every MCAP file in the workspace with task, method, duration, outcome and state."""
        return RecordingList(recordings=list_recordings(runner.home))

    @app.post(
        "/api/replay", response_model=ReplayState, dependencies=[Depends(authorised)],
        responses={**missing, **INVALID, **UNREADABLE_BODY},
    )  # fmt: skip
    def open_replay(request: Annotated[ReplayRequest, Body()]) -> ReplayState:
        """Replay a recording in the replay 3D view (replacing the one open); where it is served."""
        try:
            path = recording_path(runner.home, request.path)
            return replays.open(path, request.path)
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

    app.include_router(labelling_routes(runner, authorised))
    app.include_router(viser_routes(token, {"live": lambda: viser_port, "replay": replay_port}))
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
