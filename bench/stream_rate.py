"""What a connected viewer really receives from the live view, while a training job runs beside
it (issue 7): pose stream rate, image panel update rate, and the simulation's real-time factor;
with the job started within serve's default budget and with none, in turn (issue 25).

    python bench/stream_rate.py [--seconds 30] [--no-training] [--direct] [--note TEXT]
                                [--budgets default,none] [--out bench/results]

The live view is started in this process (its simulation in its own process, as ``serve``
does); a websocket client speaking viser's wire protocol (zstd-compressed msgpack) connects and
counts, per second of wall time, the position updates of the wrist body and the updates of the
eye-in-hand image panel, while the robot runs trials of Alg. 1 back to back. Unless
``--no-training``, a residual training runs alongside as a job of the dashboard (started
through its API, measured from its first finished episode on), so the machine is as loaded as
a user's would be. The client connects as a browser does, through the
dashboard's relay (``/viser/live``, the app running in this process as ``serve`` runs it), or
with ``--direct`` to viser's own port. Writes ``stream_rate.json``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import shutil
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
from harness import free_port

from server.app import create_app, serving
from server.job_process import AS_IT_IS, JOB_NICE, Budget
from server.jobs import JobRunner
from server.live.live_view import LiveView
from server.viewer.viser_wire import receive
from workcell.task_geometry import TaskKind

WRIST = "/cell/wrist_3_link"
EPISODES = 1000  # the training job's: more than it plays before it is stopped


def watch(url: str, seconds: float, image_uuid: str) -> dict[str, list[float]]:
    """Arrival times (wall clock) of wrist pose updates and eye-in-hand image updates."""
    times: dict[str, list[float]] = {"pose": [], "image": []}

    def count(now: float, m: dict) -> None:
        if m.get("type") == "SetPositionMessage" and m.get("name") == WRIST:
            times["pose"].append(now)
        elif m.get("type") == "GuiUpdateMessage" and m.get("uuid") == image_uuid:
            times["image"].append(now)

    asyncio.run(receive(url, seconds, count))
    return times


def keep_busy(view: LiveView, stop: threading.Event) -> None:
    """Trials back to back: a new placement and a new trial whenever one ends."""
    started = None
    while not stop.wait(0.2):
        f = view.last
        if f is not None and f.outcome and f.t != started:
            started = f.t
            view.sim.send("place")
            view.sim.send("trial")


def rate(ts: list[float]) -> dict:
    if len(ts) < 2:
        return {"hz": 0.0, "count": len(ts)}
    gaps = np.diff(ts)
    return {
        "hz": (len(ts) - 1) / (ts[-1] - ts[0]),
        "count": len(ts),
        "gap_p95_ms": 1000 * float(np.percentile(gaps, 95)),
    }


def start_training(app: str) -> str:
    """A residual training started as a user starts one: a job through the dashboard's API
    (the runner's child process of ``cm4rasse policy train``). Its id."""
    request = {"kind": "train_policy", "task": "peg", "episodes": EPISODES}
    request["attention_detector"] = "oracle"  # the load of a training; the workspace has none
    body = json.dumps(request).encode()
    request = urllib.request.Request(f"{app}/api/jobs", body, {"Content-Type": "application/json"})
    with urllib.request.urlopen(request, timeout=30) as r:
        return json.load(r)["id"]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=30.0)
    p.add_argument("--no-training", action="store_true")
    p.add_argument("--direct", action="store_true", help="viser's own port, not the relay")
    p.add_argument("--note", default="", help="other load on the machine, for the record")
    p.add_argument("--out", type=Path, default=Path("bench/results"))
    p.add_argument(
        "--budgets",
        default="default,none",
        help="the training job's budgets to compare, in turn: default (serve's: nice +10, all "
        "CPUs but one), none (the server's own niceness and CPUs)",
    )
    a = p.parse_args()
    budgets = {"default": Budget.sharing(JOB_NICE, None), "none": AS_IT_IS}
    arms = {name: measure(a, budgets[name]) for name in a.budgets.split(",")}
    result = {
        "seconds": a.seconds,
        "training_alongside": False if a.no_training else "a train_policy job of the dashboard",
        "path": "viser's port" if a.direct else "the dashboard's relay (/viser/live)",
        "note": a.note,
        "cpus": len(os.sched_getaffinity(0)),
        "target_real_time_factor": 1.0,
        "budgets": arms,
    }
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "stream_rate.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


def measure(a: argparse.Namespace, budget: Budget) -> dict:
    """The rates a viewer receives with the training job (if any) started within ``budget``."""
    home = Path(tempfile.mkdtemp(prefix="cm4rasse-stream-"))
    port, runner = free_port(), JobRunner(home, budget=budget)
    with (
        LiveView(port=port, task=TaskKind.PEG, record_dir=home / "recordings") as view,
        serving(create_app(runner, viser_port=view.server.get_port())) as app,
    ):
        job = None if a.no_training else start_training(app)
        deadline = time.monotonic() + 600.0
        while view.last is None or (job and runner.get(job).progress == 0.0):
            if job and runner.get(job).state != "running":
                raise SystemExit(f"the training job stopped: {runner.log(job)[-2000:]}")
            if time.monotonic() > deadline:
                raise SystemExit("no first frame, or no finished training episode, in 600 s")
            time.sleep(0.05)  # waiting for the first frame, and the training's first episode
        view.sim.send("trial")
        stop = threading.Event()
        busy = threading.Thread(target=keep_busy, args=(view, stop), daemon=True)
        busy.start()
        sim0, wall0 = view.last.t, time.monotonic()
        image_uuid = view.cameras.eye_in_hand._impl.uuid
        direct = f"ws://127.0.0.1:{view.server.get_port()}"
        url = direct if a.direct else f"{app.replace('http', 'ws')}/viser/live"
        times = watch(url, a.seconds, image_uuid)
        rtf = (view.last.t - sim0) / (time.monotonic() - wall0)
        stop.set()
        busy.join()
        episodes = round(runner.get(job).progress * EPISODES) if job else None
    runner.shutdown()
    shutil.rmtree(home, ignore_errors=True)
    return {
        "job_budget": {"nice": budget.nice, "cpus": list(budget.cpus) or "all"},
        "pose_stream": rate(times["pose"]),
        "image_panel": rate(times["image"]),
        "real_time_factor": rtf,
        "training_episodes_done": episodes,
    }


if __name__ == "__main__":
    main()
