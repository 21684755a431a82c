"""Long jobs as processes of the same ``cm4rasse`` subcommands, which outlive the server.

A job is ``python -m server.cli --home HOME <subcommand> … --progress json``, run by its own
process (:mod:`server.job_process`) in a session of its own: its output, the JSON progress
lines among it, goes to ``HOME/jobs/<id>/log.txt``, which a thread of the server tails and
turns into the job's progress; its result to ``HOME/jobs/<id>/result.json`` (or, for
subcommands that print it, the last JSON line that is not progress), its exit status to
``exit.json``, and its state — with the PID and start time of its process — to ``job.json``
after every change. So a job outlives the browser tab and the server: a restarted server lists
finished jobs with their results, follows a job whose process still runs to its end, and marks
one whose process is gone failed, with the reason. Two jobs that would write the same file or
folder (a task spec, a dataset, a model, a policy run) are refused, not raced. Jobs run within
the runner's :class:`~server.job_process.Budget` (by default niced by 10 and kept off one core),
so that the live view keeps its rate beside them.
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
from collections.abc import Callable
from pathlib import Path
from typing import Any

from policy.task.task_spec import SpecError, find_task
from server.api_models import JobInfo, JobState
from server.cli_options import Under, marker, resolve, to_argv
from server.commands import (
    CollectJob,
    EvaluateJob,
    JobRequest,
    PretrainDetectorJob,
    ReproduceJob,
    TeachJob,
    View,
    command_path,
)
from server.job_process import (
    JOB_NICE,
    LOG,
    Budget,
    LogTail,
    ProcessId,
    command,
    read_exit,
    start_time,
    write_atomic,
)
from workcell.parts import PartError, load_part

TERMINAL = {JobState.SUCCEEDED, JobState.FAILED, JobState.CANCELLED}


class JobConflict(Exception):
    """Another running job writes the same output."""


class InvalidJob(ValueError):
    """A request that names something the workspace does not hold (refused before it runs)."""


def _known_task(home: Path, name: str) -> None:
    """Refuse a task that is neither built in nor taught under ``HOME/tasks``."""
    try:
        find_task(home / "tasks", name)
    except SpecError as e:
        raise InvalidJob(str(e)) from None


class UnknownJob(KeyError):
    pass


class NotAJobFile(LookupError):
    pass


def _taught_name(request: TeachJob, home: Path) -> str:
    """The task a teach job writes: the built-in's, or the part file's own name."""
    if request.part is None:
        return str(request.task)
    under = marker(TeachJob.model_fields["part"], Under)  # where a part's name places it
    try:
        return load_part(Path(str(resolve(home, request.part, under)))).name
    except PartError as e:
        raise InvalidJob(str(e)) from None


def _teach(request: TeachJob, home: Path, _job_dir: Path) -> set[Path]:
    """The spec, and a new part's file beside it."""
    name = _taught_name(request, home)
    return {home / "tasks" / f"{name}.json", home / "tasks" / f"{name}.part.json"}


def _evaluate(request: EvaluateJob, home: Path, job_dir: Path) -> set[Path]:
    _known_task(home, request.task)
    writes = {job_dir / "result.json"}
    return writes | ({home / "recordings" / job_dir.name} if request.record else set())


def _collect(request: CollectJob, home: Path, _job_dir: Path) -> set[Path]:
    _known_task(home, request.task)
    name = request.dataset_name()
    writes = {home / "datasets" / name}
    return writes | ({home / "recordings" / f"collect_{name}.mcap"} if request.record else set())


#: What ``policy.experiments.reproduce`` pre-trains on, by budget: its rendered-set sizes (samples,
#: boards; a test keeps them in step).
REPRODUCE_RENDERED = {"quick": (24, 4), "hour": (240, 4), "full": (2000, 4)}


def _reproduce(request: ReproduceJob, home: Path, _job_dir: Path) -> set[Path]:
    """Everything ``policy.experiments.reproduce`` writes (its ``Names``, a test keeps them in
    step): its dataset and the collection's recording, both views' pre-trained and fine-tuned
    detectors (the pre-trained ones shared by the tasks), baseline 2's classifier, the
    rendered set, the residual run and the report."""
    prefix = f"repro-{request.budget}"
    dataset = f"{prefix}-{request.task}"
    views = View.__args__
    models = [f"{prefix}-pretrained-{v}" for v in views] + [f"{dataset}-{v}" for v in views]
    models.append(f"{dataset}-offsets")  # baseline 2's classifier
    return {home / "models" / m for m in models} | {
        home / "datasets" / dataset,
        home / "recordings" / f"collect_{dataset}.mcap",
        home / "datasets" / rendered_set(*REPRODUCE_RENDERED[request.budget], seed=0),
        home / "policies" / f"{dataset}-ours",
        home / "reports" / f"reproduce-{request.task}-{request.budget}",
    }


def rendered_set(samples: int, boards: int, seed: int) -> str:
    """The rendered pre-training set a pretrain writes unless it exists: the name
    ``perception.workflow.detector_runs.synthetic_name`` gives it (a test keeps the two in step;
    importing it would load torch into the server)."""
    return f"synthetic-{samples}x{boards}-seed{seed}"


def _pretrain_detector(request: PretrainDetectorJob, home: Path, _job_dir: Path) -> set[Path]:
    rendered = rendered_set(request.samples, request.boards, request.seed)
    return {home / "models" / request.run_name(), home / "datasets" / rendered}


#: Job kind → what the job writes (the paths the runner checks for conflicts); every job's
#: command line is the same generated one (``server.cli_options.to_argv``).
WRITES: dict[str, Callable[[Any, Path, Path], set[Path]]] = {
    "teach": _teach,
    "evaluate": _evaluate,
    "collect": _collect,
    "reproduce": _reproduce,
    "train_policy": lambda r, home, _: {home / "policies" / r.run_name()},
    "label_simulated": lambda r, home, _: {home / "datasets" / r.dataset},
    "calibrate": lambda r, home, _: {home / "datasets" / r.dataset},
    "autolabel": lambda r, home, _: {home / "datasets" / r.dataset},
    "pretrain_detector": _pretrain_detector,
    "train_detector": lambda r, home, _: {home / "models" / r.run_name()},
    "eval_detector": lambda r, home, job_dir: {job_dir},
    "train_classifier": lambda r, home, _: {home / "models" / r.run_name()},
}


def job_command(request: JobRequest, home: Path, job_dir: Path) -> tuple[list[str], set[Path]]:
    """The job's command line (its subcommand, its options, JSON progress and result; an
    evaluation's result file and recordings in the job's folder), and the paths it writes."""
    writes = WRITES[request.kind](request, home, job_dir)
    argv = [*command_path(type(request)), *to_argv(request), "--json"]
    if type(request).run.progress:
        argv += ["--progress", "json"]
    if request.kind == "evaluate":
        argv += ["--out", str(job_dir / "result.json")]
        argv += ["--record-dir", str(home / "recordings" / job_dir.name)]
    return argv, writes


CLI = (sys.executable, "-m", "server.cli")
ROOT = Path(__file__).resolve().parents[1]  # where ``python -m server.cli`` is found
POLL = 0.25  # s between reads of a running job's log
GONE = "the server restarted and the job's process is gone"


def _overlap(a: Path, b: Path) -> bool:
    return a == b or a in b.parents or b in a.parents


class JobRunner:
    """Starts, tracks, cancels and lists jobs under ``HOME/jobs``."""

    def __init__(
        self, home: Path, program: tuple[str, ...] = CLI, budget: Budget | None = None
    ) -> None:
        """``program``: what runs the subcommands (tests put a stand-in there); ``budget``: what
        of the machine each job may take (default: nice +10, all cores but one)."""
        self.home = Path(home)
        self.program = program
        self.budget = Budget.sharing(JOB_NICE, None) if budget is None else budget
        self.root = self.home / "jobs"
        self.root.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._jobs: dict[str, JobInfo] = {}
        self._writes: dict[str, set[Path]] = {}
        self._done: dict[str, threading.Event] = {}
        self._load()

    def _load(self) -> None:
        """Jobs of earlier server runs; one still running is followed again (:meth:`_follow`
        finds out whether its process is alive)."""
        for f in sorted(self.root.glob("*/job.json")):
            try:
                job = JobInfo.model_validate_json(f.read_text())
            except ValueError:
                continue  # a torn file from a crash: skip it rather than refuse to start
            self._jobs[job.id] = job
            self._done[job.id] = threading.Event()
            if job.state in TERMINAL:
                self._done[job.id].set()
                continue
            self._writes[job.id] = {self.home / o for o in job.outputs}
            # A job of a server that did not record its PID died with it.
            pid, start = job.pid, job.process_start
            alive = (lambda: False) if pid is None else ProcessId(pid, start).alive
            self._start_follower(job.id, alive, None)

    def _save(self, job: JobInfo) -> None:
        write_atomic(self.root / job.id / "job.json", job.model_dump_json(indent=2))

    def _check_free(self, paths: set[Path]) -> None:
        for other, written in self._writes.items():
            if self._jobs[other].state in TERMINAL:
                continue
            for path in written:
                if any(_overlap(path, p) for p in paths):
                    raise JobConflict(f"job {other} is already writing {path}")

    def check_free(self, path: Path) -> None:
        """Raise :class:`JobConflict` if a running job writes ``path`` (or a folder of it)."""
        with self._lock:
            self._check_free({Path(path)})

    def start(self, request: JobRequest) -> JobInfo:
        """Start the job's process (``server.job_process``) in a session of its own, so that
        it outlives this server; its PID and start time go into its ``job.json``."""
        job_id = time.strftime("%Y%m%d-%H%M%S-") + uuid.uuid4().hex[:6]
        job_dir = self.root / job_id
        command, writes = job_command(request, self.home, job_dir)
        argv = [*self.program, "--home", str(self.home), *command]
        with self._lock:
            self._check_free(writes)
            job_dir.mkdir(parents=True)
            proc = launch(job_dir, argv, self.budget)
            now = time.time()
            job = JobInfo(
                id=job_id,
                kind=request.kind,
                request=request.model_dump(),
                state=JobState.RUNNING,
                created=now,
                started=now,
                outputs=sorted(str(p.relative_to(self.home)) for p in writes),
                pid=proc.pid,
                process_start=start_time(proc.pid),  # there until reaped, however short
            )
            self._jobs[job_id], self._writes[job_id] = job, writes
            self._done[job_id] = threading.Event()
            self._save(job)
        self._start_follower(job_id, lambda: proc.poll() is None, proc)
        return job

    def _start_follower(
        self, job_id: str, alive: Callable[[], bool], proc: subprocess.Popen | None
    ) -> None:
        threading.Thread(target=self._follow, args=(job_id, alive, proc), daemon=True).start()

    def _follow(
        self, job_id: str, alive: Callable[[], bool], proc: subprocess.Popen | None
    ) -> None:
        """Tail the job's log (progress, the result line) until its process has ended; then
        its end: the status it recorded, else the one this server saw (``proc``: its child)."""
        job, tail = self._jobs[job_id], LogTail(self.root / job_id / LOG)
        last = None  # the last JSON object that is not progress: the subcommand's result
        running = True
        while running:
            running = alive()  # before reading: what it wrote before it ended is read below
            for msg in tail.new():
                if isinstance(msg.get("progress"), int | float):
                    with self._lock:
                        job.progress = float(msg["progress"])
                        self._save(job)
                elif "progress" not in msg:
                    last = msg
            if running:
                time.sleep(POLL)
        returncode = read_exit(self.root / job_id)
        if returncode is None and proc is not None:
            returncode = proc.returncode
        self._finish(job, returncode, last)

    def _finish(self, job: JobInfo, returncode: int | None, last: dict | None) -> None:
        """The job's final state; ``returncode`` None: its process is gone and left no status
        (it was killed while no server followed it)."""
        with self._lock:
            job.returncode, job.finished = returncode, time.time()
            if job.state is not JobState.CANCELLED:
                job.state = JobState.SUCCEEDED if returncode == 0 else JobState.FAILED
            if job.state is JobState.SUCCEEDED:
                job.progress = 1.0
                result = self.root / job.id / "result.json"
                job.result = json.loads(result.read_text())["summary"] if result.exists() else last
            elif job.state is JobState.FAILED and returncode is None:
                job.error = f"{GONE} (exit status unknown)"
            elif job.state is JobState.FAILED:
                job.error = self.log(job.id)[-2000:] or f"exit code {returncode}"
            self._save(job)
        self._done[job.id].set()

    def cancel(self, job_id: str) -> JobInfo:
        job = self.get(job_id)
        with self._lock:
            if job.state in TERMINAL or job.pid is None:
                return job
            job.state = JobState.CANCELLED
            self._save(job)
        if ProcessId(job.pid, job.process_start).alive():  # not a PID given to another since
            os.killpg(job.pid, signal.SIGTERM)  # the whole group: workers of --workers too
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
        path = self.root / job_id / LOG
        return path.read_text() if path.exists() else ""

    def files(self, job_id: str, limit: int = 500) -> list[str]:
        """The files a job wrote (under its outputs), relative to the workspace, sorted."""
        found = set()
        for out in self.get(job_id).outputs:
            path = self.home / out
            found |= {path, *path.rglob("*")}  # nothing of a path not (yet) written
        return sorted(str(f.relative_to(self.home)) for f in found if f.is_file())[:limit]

    def file(self, job_id: str, path: str) -> Path:
        """One of a job's files, checked to lie inside one of its outputs in the workspace."""
        outputs = [(self.home / o).resolve() for o in self.get(job_id).outputs]
        try:
            target = (self.home / path).resolve()
            ours = target.is_file() and any(target.is_relative_to(o) for o in outputs)
        except (ValueError, OSError):  # a NUL byte, a name or a path too long
            ours = False
        if not ours:
            raise NotAJobFile(f"{path!r} is not a file that job {job_id} wrote")
        return target

    def wait(self, job_id: str, timeout: float | None = None) -> JobInfo:
        """Block until the job ends (for tests and scripts)."""
        self.get(job_id)
        self._done[job_id].wait(timeout)
        return self._jobs[job_id]

    def shutdown(self) -> None:
        """Cancel every running job (a server that stops cleanly stops its jobs)."""
        for job_id in list(self._jobs):
            self.cancel(job_id)


def launch(job_dir: Path, argv: list[str], budget: Budget) -> subprocess.Popen:
    """The process of the job of ``job_dir`` that runs ``argv`` within ``budget``, in a session
    of its own, its output appended to the job's log."""
    with (job_dir / LOG).open("ab") as log:
        return subprocess.Popen(
            command(job_dir, argv, budget),
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=log,
            start_new_session=True,
            cwd=ROOT,
        )
