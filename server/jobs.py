"""Long jobs as child processes of the same ``cm4rasse`` subcommands.

A job is ``python -m server.cli --home HOME <subcommand> … --progress json``: it prints JSON
progress lines that a reader thread turns into the job's progress, its output goes to
``HOME/jobs/<id>/log.txt``, its result to ``HOME/jobs/<id>/result.json`` and its state to
``HOME/jobs/<id>/job.json`` after every change, so a job outlives the browser tab and a
restarted server lists finished jobs with their results. Two jobs that would write the same
file are refused, not raced.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

from server.schemas import EvaluateJob, JobInfo, JobState, TeachJob

TERMINAL = {JobState.SUCCEEDED, JobState.FAILED, JobState.CANCELLED}


class JobConflict(Exception):
    """Another running job writes the same output."""


class UnknownJob(KeyError):
    pass


def _argv(request: EvaluateJob | TeachJob, home: Path, job_dir: Path) -> tuple[list[str], str]:
    """The command line of a job and the output it writes (for conflict checks)."""
    base = [sys.executable, "-m", "server.cli", "--home", str(home)]
    if isinstance(request, TeachJob):
        out = home / "tasks" / f"{request.task}.json"
        return base + ["teach", "--builtin", "--task", request.task, "--out", str(out)], str(out)
    argv = base + [
        "evaluate", "--task", request.task, "--method", request.method,
        "--pose-source", request.pose_source, "--error-mm", str(request.error_mm),
        "--trials", str(request.trials), "--seed", str(request.seed),
        "--workers", str(request.workers), "--progress", "json",
        "--json", str(job_dir / "result.json"),
    ]  # fmt: skip
    if request.record:
        argv += ["--record", str(home / "recordings")]
    return argv, str(job_dir / "result.json")


class JobRunner:
    """Starts, tracks, cancels and lists jobs under ``HOME/jobs``."""

    def __init__(self, home: Path) -> None:
        self.home = Path(home)
        self.root = self.home / "jobs"
        self.root.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._jobs: dict[str, JobInfo] = {}
        self._procs: dict[str, subprocess.Popen] = {}
        self._writes: dict[str, str] = {}
        self._done: dict[str, threading.Event] = {}
        self._load()

    def _load(self) -> None:
        """Jobs of earlier server runs; one that was running when the server died is failed."""
        for f in sorted(self.root.glob("*/job.json")):
            try:
                job = JobInfo.model_validate_json(f.read_text())
            except ValueError:
                continue  # a torn file from a crash: skip it rather than refuse to start
            if job.state not in TERMINAL:
                job.state, job.error = JobState.FAILED, "the server stopped while it ran"
                f.write_text(job.model_dump_json(indent=2))
            self._jobs[job.id] = job
            self._done[job.id] = threading.Event()
            self._done[job.id].set()

    def _save(self, job: JobInfo) -> None:
        path = self.root / job.id / "job.json"
        tmp = path.with_suffix(".tmp")
        tmp.write_text(job.model_dump_json(indent=2))
        os.replace(tmp, path)  # atomic: a reader never sees half a file

    def start(self, request: EvaluateJob | TeachJob) -> JobInfo:
        job_id = time.strftime("%Y%m%d-%H%M%S-") + uuid.uuid4().hex[:6]
        job_dir = self.root / job_id
        argv, writes = _argv(request, self.home, job_dir)
        with self._lock:
            for other, path in self._writes.items():
                if path == writes and self._jobs[other].state not in TERMINAL:
                    raise JobConflict(f"job {other} is already writing {path}")
            job_dir.mkdir(parents=True)
            now = time.time()
            job = JobInfo(id=job_id, kind=request.kind, request=request.model_dump(),
                          state=JobState.RUNNING, created=now, started=now)  # fmt: skip
            log = open(job_dir / "log.txt", "w")  # noqa: SIM115 - handed to the child
            proc = subprocess.Popen(
                argv, stdout=subprocess.PIPE, stderr=log, text=True, start_new_session=True,
                cwd=Path(__file__).resolve().parents[1],
            )  # fmt: skip
            self._jobs[job_id], self._procs[job_id], self._writes[job_id] = job, proc, writes
            self._done[job_id] = threading.Event()
            self._save(job)
        threading.Thread(target=self._follow, args=(job_id, log), daemon=True).start()
        return job

    def _follow(self, job_id: str, log) -> None:
        proc, job = self._procs[job_id], self._jobs[job_id]
        for line in proc.stdout:
            log.write(line)
            log.flush()
            try:
                msg = json.loads(line)
            except ValueError:
                continue
            if isinstance(msg, dict) and "progress" in msg:
                with self._lock:
                    job.progress = float(msg["progress"])
                    self._save(job)
        rc = proc.wait()
        log.close()
        with self._lock:
            job.returncode, job.finished = rc, time.time()
            if job.state is not JobState.CANCELLED:
                job.state = JobState.SUCCEEDED if rc == 0 else JobState.FAILED
            if job.state is JobState.SUCCEEDED:
                job.progress = 1.0
                result = self.root / job_id / "result.json"
                if result.exists():
                    job.result = json.loads(result.read_text()).get("summary")
            elif job.state is JobState.FAILED:
                job.error = self.log(job_id)[-2000:] or f"exit code {rc}"
            self._save(job)
        self._done[job_id].set()

    def cancel(self, job_id: str) -> JobInfo:
        job = self.get(job_id)
        with self._lock:
            proc = self._procs.get(job_id)
            if job.state in TERMINAL or proc is None:
                return job
            job.state = JobState.CANCELLED
            self._save(job)
        os.killpg(proc.pid, signal.SIGTERM)  # the whole group: workers of --workers too
        return job

    def get(self, job_id: str) -> JobInfo:
        try:
            return self._jobs[job_id]
        except KeyError:
            raise UnknownJob(job_id) from None

    def list(self) -> list[JobInfo]:
        return sorted(self._jobs.values(), key=lambda j: j.created, reverse=True)

    def log(self, job_id: str) -> str:
        self.get(job_id)
        path = self.root / job_id / "log.txt"
        return path.read_text() if path.exists() else ""

    def wait(self, job_id: str, timeout: float | None = None) -> JobInfo:
        """Block until the job ends (for tests and scripts)."""
        self.get(job_id)
        self._done[job_id].wait(timeout)
        return self._jobs[job_id]

    def shutdown(self) -> None:
        for job_id in list(self._procs):
            self.cancel(job_id)
