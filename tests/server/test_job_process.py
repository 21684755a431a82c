"""A job's own process and what a restarted server makes of it: the PID + start-time liveness
check, the log tail, the recorded exit status, and re-attaching to a job left by a dead server
(a stand-in subcommand: no simulator)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from server.api_models import JobInfo, JobState
from server.job_process import (
    AS_IT_IS,
    EXIT,
    LOG,
    Budget,
    LogTail,
    ProcessId,
    command,
    read_exit,
    start_time,
)
from server.jobs import GONE, JobConflict, JobRunner, launch

#: A stand-in subcommand: a progress line, then, once the file its argument names exists, a
#: result line.
STAND_IN = (
    "import json, pathlib, sys, time\n"
    "gate = pathlib.Path(sys.argv[1])\n"
    "print(json.dumps({'progress': 0.5}), flush=True)\n"
    "while not gate.exists():\n"
    "    time.sleep(0.02)\n"
    "print(json.dumps({'answer': 42}), flush=True)\n"
)


def until(condition, what: str, timeout: float = 30.0) -> None:
    """Poll ``condition`` until it holds, failing with ``what`` after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"{what}: not within {timeout} s"
        time.sleep(0.02)  # polling a condition with a deadline, not a fixed wait


def test_a_process_is_alive_only_with_its_own_start_time() -> None:
    me = ProcessId(os.getpid(), start_time(os.getpid()))
    assert me.alive() and ProcessId(os.getpid(), None).alive()
    assert not ProcessId(os.getpid(), me.start + 1).alive()  # the PID, reused by another


def test_an_ended_process_is_not_alive_even_as_a_zombie() -> None:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    zombie = ProcessId(proc.pid, start_time(proc.pid))
    until(lambda: not zombie.alive(), "the exited child is still alive")
    assert start_time(proc.pid) == zombie.start  # not reaped yet: still in the process table
    proc.wait()
    assert not zombie.alive() and start_time(proc.pid) is None


def test_the_log_tail_gives_whole_json_lines_once(tmp_path) -> None:
    log = tmp_path / LOG
    tail = LogTail(log)
    assert tail.new() == []  # no file yet
    log.write_bytes(b'{"progress": 0.1}\nTraceback: not JSON\n[1, 2]\n{"progr')
    assert tail.new() == [{"progress": 0.1}]
    with log.open("ab") as f:
        f.write(b'ess": 0.2}\n')
    assert tail.new() == [{"progress": 0.2}] and tail.new() == []


def test_the_job_process_records_its_exit_status_and_passes_sigterm_on(tmp_path) -> None:
    done = subprocess.run(command(tmp_path, [sys.executable, "-c", "exit(3)"]), check=False)
    assert done.returncode == 3 and read_exit(tmp_path) == 3
    waiting = [sys.executable, "-c", "import time; print('up', flush=True); time.sleep(60)"]
    proc = subprocess.Popen(command(tmp_path, waiting), stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline() == f"job budget: nice {os.nice(0):+d}, CPUs all\n"
    assert proc.stdout.readline() == "up\n"
    proc.send_signal(signal.SIGTERM)  # to the job's process only: it passes it on
    assert proc.wait(timeout=30) == 128 + signal.SIGTERM
    assert read_exit(tmp_path) == -signal.SIGTERM


SHOW_BUDGET = (
    "import os; print(os.nice(0), sorted(os.sched_getaffinity(0)), "
    "os.environ.get('LP_NUM_THREADS'), flush=True)"
)


def test_a_job_and_every_process_it_starts_run_within_its_budget(tmp_path) -> None:
    """Niced and held to the budget's CPUs, what the job starts inherits both; the budget
    that :class:`JobRunner` takes by default leaves a core to the live view."""
    mine = sorted(os.sched_getaffinity(0))
    budget = Budget(nice=7, cpus=(mine[-1],))
    grandchild = f"import subprocess, sys; subprocess.run([sys.executable, '-c', {SHOW_BUDGET!r}])"
    argv = command(tmp_path, [sys.executable, "-c", grandchild], budget)
    out = subprocess.run(argv, capture_output=True, text=True, check=True).stdout.splitlines()
    niced = min(os.nice(0) + 7, 19)  # niceness stops at 19
    threads = os.environ.get("LP_NUM_THREADS", "1")  # the renderer's threads: one per CPU given
    shown = f"{niced} [{mine[-1]}] {threads}"
    assert out == [f"job budget: nice {niced:+d}, CPUs {mine[-1]}", shown]
    shared = Budget.sharing(10, None)
    assert shared.nice == 10
    assert shared.cpus == (tuple(mine[1:]) if len(mine) > 1 else ())
    assert Budget.sharing(3, len(mine)).cpus == ()  # every core: affinity left as it is
    with pytest.raises(ValueError, match="cores"):
        Budget.sharing(10, len(mine) + 1)
    with pytest.raises(ValueError, match="only be raised"):
        Budget.sharing(-5, None)
    assert Budget.parse(*budget.argv()) == budget


def _left_by_a_dead_server(home: Path, job_id: str, argv: list[str]) -> JobInfo:
    """A job started the way the server starts one, whose server then died: its process runs
    (or ran) on, its ``job.json`` says running."""
    job_dir = home / "jobs" / job_id
    job_dir.mkdir(parents=True)
    proc = launch(job_dir, argv, AS_IT_IS)
    job = JobInfo(
        id=job_id,
        kind="teach",
        request={"kind": "teach", "task": "peg"},
        state=JobState.RUNNING,
        created=time.time(),
        outputs=["tasks/peg.json"],
        pid=proc.pid,
        process_start=start_time(proc.pid),
    )
    (job_dir / "job.json").write_text(job.model_dump_json())
    return job


def test_a_restarted_server_follows_a_running_job_to_its_end(tmp_path) -> None:
    gate = tmp_path / "gate"
    job = _left_by_a_dead_server(tmp_path, "a", [sys.executable, "-c", STAND_IN, str(gate)])
    until(lambda: "progress" in (tmp_path / "jobs/a" / LOG).read_text(), "no progress")
    runner = JobRunner(tmp_path)
    assert runner.get("a").state == "running"
    until(lambda: runner.get("a").progress == 0.5, "the progress is not followed")
    runner.check_free(tmp_path / "tasks/other.json")  # its outputs stay claimed:
    with pytest.raises(JobConflict, match="already writing"):
        runner.check_free(tmp_path / "tasks/peg.json")
    gate.touch()
    done = runner.wait(job.id, timeout=30)
    assert done.state == "succeeded" and done.returncode == 0 and done.result == {"answer": 42}
    assert JobInfo.model_validate_json((tmp_path / "jobs/a/job.json").read_text()) == done


def test_a_job_whose_process_is_gone_is_failed_with_the_reason(tmp_path) -> None:
    killed = _left_by_a_dead_server(
        tmp_path, "k", [sys.executable, "-c", "import time; time.sleep(60)"]
    )
    os.killpg(killed.pid, signal.SIGKILL)  # the job's process and the subcommand
    until(lambda: not ProcessId(killed.pid, killed.process_start).alive(), "not killed")
    _left_by_a_dead_server(tmp_path, "e", [sys.executable, "-c", "exit(2)"])
    until(lambda: read_exit(tmp_path / "jobs/e") is not None, "no exit status")
    # A PID alive now, but with another start time: a process the PID was given to since.
    reused = JobInfo(**{**killed.model_dump(), "id": "r", "pid": os.getpid()})
    (tmp_path / "jobs/r").mkdir()
    (tmp_path / "jobs/r/job.json").write_text(reused.model_dump_json())
    runner = JobRunner(tmp_path)
    for job_id in ("k", "r"):
        job = runner.wait(job_id, timeout=30)
        assert job.state == "failed" and job.error == f"{GONE} (exit status unknown)", job_id
    job = runner.wait("e", timeout=30)
    assert job.state == "failed" and job.returncode == 2  # the status its process recorded
    assert not (tmp_path / "jobs/k" / EXIT).exists()
    assert json.loads((tmp_path / "jobs/e" / EXIT).read_text()) == {"returncode": 2}
