"""Jobs that outlive a server crash (issue 23), with a real ``cm4rasse serve``: a collection and
a training run through the API, the server SIGKILLed while both run. Both jobs live on; the
collection is then killed too (as a crash of the machine would). The restarted server lists the
training as running, follows it to its end, and the collection as failed with the reason; the
killed collection's partial dataset is refused by a rerun of its name and discarded by
``overwrite``; its recording claims no success. The live session's recording loses nothing: the
live cell's process sees its server gone, stops and finishes the file, which holds all that was
durable at the kill and more."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
from conftest import free_port

from recordings import info, iter_messages
from server.job_process import ProcessId
from server.jobs import GONE

pytestmark = pytest.mark.slow

#: A collection of four placements (about 7 s each), killed in its second.
COLLECT = {"kind": "collect", "task": "peg", "points": 4, "poses": 1, "dataset": "crash"}
COLLECT["scene"] = "clean"
#: A training run of tiny episodes (~1.5 s each) that lasts well past a restart of the server.
EPISODES = 20
TRAIN = {
    "kind": "train_policy",
    "task": "peg",
    "episodes": EPISODES,
    "name": "survivor",
    "attention_detector": "oracle",
}
TRAIN |= {"max_steps": 10, "gradient_steps": 5, "learning_starts": 10, "checkpoint_every": 10}


class Dashboard:
    """``cm4rasse serve`` on loopback (no token) in a process of its own, for ``home``."""

    def __init__(self, home: Path) -> None:
        self.url = f"http://127.0.0.1:{free_port()}"
        ports = ["--port", self.url.rsplit(":", 1)[1]]
        ports += ["--viser-port", str(free_port()), "--replay-port", str(free_port())]
        argv = [sys.executable, "-m", "server.cli", "--home", str(home), "serve", "--no-token"]
        argv += ["--speed", "0.25"]  # the live cell's physics leaves the jobs the cores
        env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
        self.proc = subprocess.Popen(
            [*argv, *ports], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env
        )
        try:
            until(self._answers, "the dashboard does not answer", 120.0)
        except BaseException:
            self.proc.kill()
            raise

    def _answers(self) -> bool:
        assert self.proc.poll() is None, "serve exited"
        try:
            return self.get("/api/health") is not None
        except OSError:
            return False

    def get(self, path: str) -> dict:
        with urllib.request.urlopen(self.url + path, timeout=10) as r:
            return json.load(r)

    def post(self, path: str, body: dict) -> dict:
        data = json.dumps(body).encode()
        headers = {"Content-Type": "application/json"}
        req = urllib.request.Request(self.url + path, data, headers, method="POST")
        with urllib.request.urlopen(req, timeout=10) as r:
            return json.load(r)

    def job(self, job_id: str) -> dict:
        return self.get(f"/api/jobs/{job_id}")

    def stop(self) -> None:
        """Stop it as Ctrl-C does (which cancels its running jobs)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            self.proc.wait(timeout=60)


def until(condition, what: str, timeout: float) -> None:
    """Poll ``condition`` until it holds, failing with ``what`` after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"{what} (after {timeout:.0f} s)"
        time.sleep(0.1)  # polling a condition with a deadline, not a fixed wait


def alive(job: dict) -> bool:
    return ProcessId(job["pid"], job["process_start"]).alive()


def test_jobs_outlive_a_server_killed_while_they_run(tmp_path) -> None:
    first = Dashboard(tmp_path)
    started, servers = [], [first]
    try:
        for body in (COLLECT, TRAIN):  # one after the other: each past its first progress
            started.append(job := first.post("/api/jobs", body))
            until(lambda j=job: first.job(j["id"])["progress"] > 0, f"{job['kind']} stalls", 180)
        collect, train = started
        (live,) = [r for r in first.get("/api/recordings")["recordings"] if r["kind"] == "live"]
        first.proc.kill()  # SIGKILL: no shutdown, no cancel
        first.proc.wait()
        _check_the_live_recording_is_finished(tmp_path / live["path"], live["duration"])
        assert alive(collect) and alive(train), "a job died with its server"
        os.killpg(collect["pid"], signal.SIGKILL)  # the collection dies too, mid-way
        until(lambda: not alive(collect), "the collection outlives SIGKILL", 30)
        restarted = time.monotonic()
        servers.append(second := Dashboard(tmp_path))
        print(f"\nrestart: {time.monotonic() - restarted:.1f} s")
        _check_the_restarted_server(second, tmp_path, collect, train)
        print(f"restart → training done: {time.monotonic() - restarted:.1f} s")
    finally:
        for server in servers:
            server.stop()
        for job in started:
            if alive(job):
                os.killpg(job["pid"], signal.SIGKILL)


def _check_the_live_recording_is_finished(path: Path, durable: float) -> None:
    """The live cell's process, orphaned, finishes its recording: complete, its messages
    reaching past ``durable`` (s of session, what the listing read just before the kill)."""
    until(lambda: info(path).complete, "the live recording is left unfinished", 60)
    times = [e.time for e in iter_messages(path)]
    span = max(times) - min(times)
    assert span >= durable, f"the recording spans {span:.2f} s, {durable:.2f} s were durable"
    print(f"\nlive recording: {durable:.2f} s durable at the kill, finished at {span:.2f} s")


def _check_the_restarted_server(dash: Dashboard, home: Path, collect: dict, train: dict) -> None:
    listed = {j["id"]: j for j in dash.get("/api/jobs")["jobs"]}
    assert listed[train["id"]]["state"] == "running" and alive(train)  # re-attached
    progress = listed[train["id"]]["progress"]
    until(lambda: dash.job(collect["id"])["state"] != "running", "the collection stays on", 30)
    crashed = dash.job(collect["id"])
    assert crashed["state"] == "failed" and crashed["error"] == f"{GONE} (exit status unknown)"
    _check_what_the_crash_left(dash, home)
    until(lambda: dash.job(train["id"])["progress"] > progress, "progress not followed", 120)
    until(lambda: dash.job(train["id"])["state"] != "running", "the training never ends", 300)
    done = dash.job(train["id"])
    assert done["state"] == "succeeded" and done["returncode"] == 0, done["error"]
    assert done["result"]["episodes"] == EPISODES and done["progress"] == 1.0
    assert (home / "policies" / "survivor" / "policy.json").is_file()


def _check_what_the_crash_left(dash: Dashboard, home: Path) -> None:
    """No dataset, a partial folder that a rerun refuses and ``overwrite`` discards, and no
    recording that claims a success."""
    datasets = home / "datasets"
    (partial,) = datasets.glob("crash.partial-*")
    assert not (datasets / "crash").exists()
    assert "crash" not in [d["name"] for d in dash.get("/api/datasets")["datasets"]]
    recording = home / "recordings" / "collect_crash.mcap"
    assert info(recording).metadata.get("session", {}).get("outcome") != "success"
    (row,) = [
        r for r in dash.get("/api/recordings")["recordings"] if r["path"].endswith("crash.mcap")
    ]
    assert row["outcome"] != "success"
    rerun = dash.post("/api/jobs", COLLECT | {"points": 1})
    until(lambda: dash.job(rerun["id"])["state"] != "running", "the rerun runs on", 120)
    refused = dash.job(rerun["id"])
    assert refused["state"] == "failed" and "pass --overwrite to discard it" in refused["error"]
    assert partial.exists()  # a refusal changes nothing
    again = dash.post("/api/jobs", COLLECT | {"points": 1, "overwrite": True})
    until(lambda: dash.job(again["id"])["state"] != "running", "the overwrite runs on", 180)
    assert dash.job(again["id"])["state"] == "succeeded", dash.job(again["id"])["error"]
    assert not partial.exists() and list(datasets.glob("crash.partial-*")) == []
    dataset = json.loads((datasets / "crash" / "dataset.json").read_text())
    assert len(dataset["samples"]) == 1  # its own sample only, none of the killed run's
    assert info(recording).metadata["session"]["outcome"] == "success"
