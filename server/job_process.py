"""A job's own process, which outlives the server that started it (issue 23).

The server starts ``python -m server.job_process JOB_DIR NICE CPUS ARGV…`` in a session of its own
(``start_new_session``: a SIGKILL of the server, or a Ctrl-C in its terminal, reaches neither it
nor the subcommand), with its output appended to ``JOB_DIR/log.txt``. It runs ARGV (a
``cm4rasse`` subcommand with ``--progress json``), which inherits that output, so the progress
lines and the result go to the file and never into a pipe that a dead server would break; when
ARGV ends it writes the exit status to ``JOB_DIR/exit.json``. SIGTERM and SIGINT are passed on
to ARGV (a cancel signals the whole process group anyway), so that its end is recorded too.
Before ARGV starts, the process takes its :class:`Budget` — NICE added to its niceness, held
to the CPUs CPUS (comma-separated; empty: as it is) — which ARGV and every worker it starts
inherit: the dashboard's jobs yield to its live view (issue 25).

The server keeps the process's PID and its start time (``/proc/PID/stat`` field 22, clock ticks
after boot: Linux): a server that restarts follows a job whose process still runs — a PID of
that start time — reading the log from where it is (:class:`LogTail`), and finds the end in
``exit.json``; a process that is gone without one was killed with its job.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import uuid
from dataclasses import dataclass
from pathlib import Path

LOG = "log.txt"
EXIT = "exit.json"
_START_TIME = 22  # field of /proc/PID/stat, counted from 1 as proc(5) does
_STATE = 3


def _stat(pid: int) -> list[str] | None:
    """The fields of ``/proc/PID/stat`` from the third on (those after the command name, which
    may hold spaces and parentheses), or None if no such process exists."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return None
    return text[text.rindex(")") + 2 :].split()


def start_time(pid: int) -> int | None:
    """When process ``pid`` started (clock ticks after boot), or None if it does not exist."""
    fields = _stat(pid)
    return None if fields is None else int(fields[_START_TIME - _STATE])


@dataclass(frozen=True)
class ProcessId:
    """A process by its PID and start time, so that a PID the system has given to another
    process since is not taken for it."""

    pid: int
    start: int | None  # None: not known (then the PID alone decides)

    def alive(self) -> bool:
        """The process runs (a zombie, which has exited, does not)."""
        fields = _stat(self.pid)
        if fields is None or fields[0] in ("Z", "X"):
            return False
        return self.start is None or int(fields[_START_TIME - _STATE]) == self.start


def _json_object(line: bytes) -> dict | None:
    try:
        msg = json.loads(line)
    except ValueError:
        return None
    return msg if isinstance(msg, dict) else None


class LogTail:
    """The JSON objects a job's log gains, line by line: each call reads what was appended
    since the last; a line not yet ended waits for its end."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._offset = 0
        self._rest = b""

    def new(self) -> list[dict]:
        try:
            with self.path.open("rb") as f:
                f.seek(self._offset)
                chunk = f.read()
        except FileNotFoundError:
            return []
        self._offset += len(chunk)
        *lines, self._rest = (self._rest + chunk).split(b"\n")
        return [m for m in map(_json_object, lines) if m is not None]


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` so that a reader sees the old file or the new one, never half."""
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")  # one per writer
    tmp.write_text(text)
    os.replace(tmp, path)


def read_exit(job_dir: Path) -> int | None:
    """The exit status that the job's process recorded, or None if it recorded none."""
    try:
        return int(json.loads((Path(job_dir) / EXIT).read_text())["returncode"])
    except (FileNotFoundError, ValueError, KeyError, TypeError):
        return None


@dataclass(frozen=True)
class Budget:
    """How much of the machine a job may take: ``nice`` added to its scheduling niceness (a
    CPU-bound job at +10 gets about a tenth of a core that the live view wants too), and the
    CPUs it is held to (empty: those this process may use)."""

    nice: int = 0
    cpus: tuple[int, ...] = ()

    @classmethod
    def sharing(cls, nice: int, cores: int | None) -> Budget:
        """``cores`` of this process's CPUs (the last ones), None: all but one (at least one),
        so that a core's share is left to the live view; ``nice`` as given."""
        mine = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
        if nice < 0:
            raise ValueError(f"a job's niceness can only be raised, not by {nice}")
        n = max(1, len(mine) - 1) if cores is None else cores
        if mine and not 1 <= n <= len(mine):
            raise ValueError(f"a job budget of {n} cores: this machine gives {len(mine)}")
        return cls(nice, tuple(mine[len(mine) - n :]) if mine and n < len(mine) else ())

    def argv(self) -> list[str]:
        """The budget as :func:`command` passes it."""
        return [str(self.nice), ",".join(map(str, self.cpus))]

    @classmethod
    def parse(cls, nice: str, cpus: str) -> Budget:
        return cls(int(nice), tuple(int(c) for c in cpus.split(",") if c))

    def take(self) -> None:
        """Apply the budget to this process (so to all it starts); say so in the job's log."""
        if self.nice:
            os.nice(self.nice)
        if self.cpus and hasattr(os, "sched_setaffinity"):
            os.sched_setaffinity(0, self.cpus)
            for threads in ("LP_NUM_THREADS", "OMP_NUM_THREADS"):  # the renderer's, BLAS's
                os.environ.setdefault(threads, str(len(self.cpus)))  # not one per CPU online
        cpus = ",".join(map(str, self.cpus)) or "all"
        print(f"job budget: nice {os.nice(0):+d}, CPUs {cpus}", flush=True)


AS_IT_IS = Budget()  # the niceness and CPUs of the process that starts the job
JOB_NICE = 10  # what the dashboard's jobs add to their niceness unless told otherwise


def supervise(job_dir: Path, argv: list[str], budget: Budget = AS_IT_IS) -> int:
    """Run ``argv`` to its end within ``budget``, passing SIGTERM and SIGINT on; record and
    return its status."""
    budget.take()
    child = subprocess.Popen(argv)
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda signum, _frame: child.send_signal(signum))
    returncode = child.wait()
    write_atomic(Path(job_dir) / EXIT, json.dumps({"returncode": returncode}) + "\n")
    return returncode


def command(job_dir: Path, argv: list[str], budget: Budget = AS_IT_IS) -> list[str]:
    """The command line that runs ``argv`` as the job of ``job_dir``, within ``budget``."""
    return [sys.executable, "-m", "server.job_process", str(job_dir), *budget.argv(), *argv]


if __name__ == "__main__":
    status = supervise(Path(sys.argv[1]), sys.argv[4:], Budget.parse(sys.argv[2], sys.argv[3]))
    raise SystemExit(status if status >= 0 else 128 - status)  # killed by a signal: 128 + n
