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

from perception.calibration.calibration_file import CALIBRATION
from policy.task.task_spec import SpecError, find_task
from server.api_models import JobInfo, JobRequest, JobState, View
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


Command = tuple[list[str], set[Path]]  # subcommand and options; the paths the job writes


def _flags(request: JobRequest, skip: set[str]) -> list[str]:
    """``--field-name value`` for every field of ``request`` but ``kind`` and ``skip``: a true
    bool is a bare flag; None and False are left out."""
    flags = []
    for field, value in request.model_dump(exclude={"kind", *skip}).items():
        flag = "--" + field.replace("_", "-")
        if value is True:
            flags.append(flag)
        elif value is not None and value is not False:
            flags += [flag, str(value)]
    return flags


def _teach(request, home: Path, _job_dir: Path) -> Command:
    out = home / "tasks" / f"{request.task}.json"
    return ["teach", "--builtin", "--task", request.task, "--out", str(out)], {out}


#: The built-in scenes of ``policy/task/scenes`` (a test keeps the two in step); any other scene
#: name is a file ``HOME/scenes/NAME.json``.
BUILTIN_SCENES = ("clean", "semi_structured")


def _scene(home: Path, name: str) -> str:
    return name if name in BUILTIN_SCENES else str(home / "scenes" / f"{name}.json")


def _spec(home: Path, name: str | None) -> str:
    """A taught task spec by name: the file the teaching panel saves (``HOME/tasks``)."""
    return str(home / "tasks" / f"{name}.json")


def _evaluate(request, home: Path, job_dir: Path) -> Command:
    """Names become workspace paths: the residual's run (b2: its classifier), the detectors, the
    calibration of a dataset, the scene file."""
    _known_task(home, request.task)
    writes = {job_dir / "result.json"}
    named = {"model", "detector", "calibration", "attention_detector", "scene", "spec"}
    argv = ["evaluate", *_flags(request, {"record", *named}), "--progress", "json"]
    argv += ["--out", str(job_dir / "result.json")]
    paths = {
        "model": home / ("models" if request.method == "b2" else "policies") / str(request.model),
        "detector": home / "models" / str(request.detector),
        "calibration": home / "datasets" / str(request.calibration) / CALIBRATION,
        "attention_detector": home / "models" / str(request.attention_detector),
        "scene": _scene(home, str(request.scene)),
        "spec": _spec(home, request.spec),
    }
    for field, path in paths.items():
        if getattr(request, field) is not None:
            argv += ["--" + field.replace("_", "-"), str(path)]
    if request.record:
        writes.add(home / "recordings" / job_dir.name)
        argv += ["--record", str(home / "recordings" / job_dir.name)]
    return argv, writes


def _collect(request, home: Path, _job_dir: Path) -> Command:
    r = request
    _known_task(home, r.task)
    name = r.dataset or f"{r.task}_embodied_{r.points}x{r.poses}_s{r.seed}"  # the CLI's default
    writes = {home / "datasets" / name}
    if not request.no_record:
        writes.add(home / "recordings" / f"collect_{name}.mcap")
    argv = ["collect", *_flags(request, {"dataset", "scene", "spec"}), "--dataset", name]
    argv += ["--scene", _scene(home, request.scene), "--progress", "json", "--json"]
    if request.spec is not None:
        argv += ["--spec", _spec(home, request.spec)]
    return argv, writes


#: What ``policy.experiments.reproduce`` pre-trains on, by budget: its rendered-set sizes (samples,
#: boards; a test keeps them in step).
REPRODUCE_RENDERED = {"quick": (24, 4), "hour": (240, 4), "full": (2000, 4)}


def _reproduce(request, home: Path, _job_dir: Path) -> Command:
    """Everything ``policy.experiments.reproduce`` writes (its ``Names``, a test keeps them in
    step): its
    dataset and the collection's recording, both views' pre-trained and fine-tuned detectors
    (the pre-trained ones shared by the tasks), baseline 2's classifier, the rendered set, the
    residual run and the report."""
    prefix = f"repro-{request.budget}"
    dataset = f"{prefix}-{request.task}"
    views = View.__args__
    models = [f"{prefix}-pretrained-{v}" for v in views] + [f"{dataset}-{v}" for v in views]
    models.append(f"{dataset}-offsets")  # baseline 2's classifier
    writes = {home / "models" / m for m in models} | {
        home / "datasets" / dataset,
        home / "recordings" / f"collect_{dataset}.mcap",
        home / "datasets" / rendered_set(*REPRODUCE_RENDERED[request.budget], seed=0),
        home / "policies" / f"{dataset}-ours",
        home / "reports" / f"reproduce-{request.task}-{request.budget}",
    }
    return ["reproduce", *_flags(request, set()), "--progress", "json", "--json"], writes


def _train_policy(request, home: Path, _job_dir: Path) -> Command:
    out = home / "policies" / (request.name or f"{request.task}_{request.method}_s{request.seed}")
    argv = ["train-policy", *_flags(request, {"name"}), "--out", str(out), "--progress", "json"]
    return argv, {out}


def _dataset_step(request, home: Path, _job_dir: Path) -> Command:
    """label --simulated, calibrate, autolabel: each writes into its dataset."""
    sub = ["label", "--simulated"] if request.kind == "label_simulated" else [request.kind]
    progress = ["--progress", "json"] if request.kind == "calibrate" else []  # a refit's images
    writes = {home / "datasets" / request.dataset}
    return [*sub, *_flags(request, set()), *progress, "--json"], writes


def _detector_run(command: str, request, name: str) -> list[str]:
    return [command, *_flags(request, {"name"}), "--name", name, "--progress", "json", "--json"]


def rendered_set(samples: int, boards: int, seed: int) -> str:
    """The rendered pre-training set a pretrain writes unless it exists: the name
    ``perception.workflow.detector_runs.synthetic_name`` gives it (a test keeps the two in step;
    importing it would load torch into the server)."""
    return f"synthetic-{samples}x{boards}-seed{seed}"


def _pretrain_detector(request, home: Path, _job_dir: Path) -> Command:
    name = request.name or f"pretrained-{request.view}"
    rendered = rendered_set(request.samples, request.boards, request.seed)
    writes = {home / "models" / name, home / "datasets" / rendered}
    return _detector_run("pretrain-detector", request, name), writes


def _train_detector(request, home: Path, _job_dir: Path) -> Command:
    scratch = "" if request.init else "-scratch"
    name = request.name or f"{request.dataset}-{request.view}{scratch}"
    return _detector_run("train-detector", request, name), {home / "models" / name}


def _eval_detector(request, _home: Path, job_dir: Path) -> Command:
    return ["eval-detector", *_flags(request, set()), "--json"], {job_dir}


#: Job kind → its command line; the runner passes every output path explicitly, so that the
#: paths it checks for conflicts are the ones the job writes.
COMMANDS = {
    "teach": _teach,
    "evaluate": _evaluate,
    "collect": _collect,
    "reproduce": _reproduce,
    "train_policy": _train_policy,
    "label_simulated": _dataset_step,
    "calibrate": _dataset_step,
    "autolabel": _dataset_step,
    "pretrain_detector": _pretrain_detector,
    "train_detector": _train_detector,
    "eval_detector": _eval_detector,
}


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
            gone = job.pid is None  # from a server that did not record it: it died with it
            alive = (lambda: False) if gone else ProcessId(job.pid, job.process_start).alive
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
        command, writes = COMMANDS[request.kind](request, self.home, job_dir)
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
