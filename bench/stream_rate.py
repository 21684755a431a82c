"""What a connected viewer really receives from the live view, while a training job runs beside
it (issue 7): pose stream rate, image panel update rate, and the simulation's real-time factor.

    python bench/stream_rate.py [--seconds 30] [--no-training] [--direct] [--note TEXT]
                                [--out bench/results]

The live view is started in this process (its simulation in its own process, as ``serve``
does); a websocket client speaking viser's wire protocol (zstd-compressed msgpack) connects and
counts, per second of wall time, the position updates of the wrist body and the updates of the
eye-in-hand image panel, while the robot runs trials of Alg. 1 back to back. Unless
``--no-training``, a ``cm4rasse train-policy`` process trains the residual alongside, so the
machine is as loaded as a user's would be. The client connects as a browser does, through the
dashboard's relay (``/viser/live``, the app running in this process as ``serve`` runs it), or
with ``--direct`` to viser's own port. Writes ``stream_rate.json``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import msgspec
import numpy as np
import viser
import websockets
import zstandard

from server.app import create_app, serving
from server.jobs import JobRunner
from server.live_view import LiveView
from workcell.task_geometry import TaskKind

WRIST = "/cell/wrist_3_link"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def decode(raw: bytes) -> list[dict]:
    """One viser websocket frame: [8 B size][8 B compressed size][zstd msgpack][buffers]."""
    size, compressed = int.from_bytes(raw[:8], "little"), int.from_bytes(raw[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(raw[16 : 16 + compressed], size)
    return msgspec.msgpack.decode(inner)["messages"]


async def watch(url: str, seconds: float, image_uuid: str) -> dict[str, list[float]]:
    """Arrival times (wall clock) of wrist pose updates and eye-in-hand image updates."""
    times: dict[str, list[float]] = {"pose": [], "image": []}
    protocol = f"viser-v{viser.__version__}"
    async with websockets.connect(url, subprotocols=[protocol], max_size=None) as ws:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            try:
                raw = await asyncio.wait_for(ws.recv(), timeout=left)
            except TimeoutError:
                break
            now = time.monotonic()
            for m in decode(raw):
                if m.get("type") == "SetPositionMessage" and m.get("name") == WRIST:
                    times["pose"].append(now)
                elif m.get("type") == "GuiUpdateMessage" and m.get("uuid") == image_uuid:
                    times["image"].append(now)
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
    return {"hz": (len(ts) - 1) / (ts[-1] - ts[0]), "count": len(ts),
            "gap_p95_ms": 1000 * float(np.percentile(gaps, 95))}  # fmt: skip


def training_job(home: Path) -> subprocess.Popen:
    out = home / "policies" / "bench"
    cmd = [sys.executable, "-m", "server.cli", "--home", str(home), "train-policy",
           "--task", "peg", "--episodes", "1000", "--out", str(out)]  # fmt: skip
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=30.0)
    p.add_argument("--no-training", action="store_true")
    p.add_argument("--direct", action="store_true", help="viser's own port, not the relay")
    p.add_argument("--note", default="", help="other load on the machine, for the record")
    p.add_argument("--out", type=Path, default=Path("bench/results"))
    a = p.parse_args()
    home = Path(tempfile.mkdtemp(prefix="cm4rasse-stream-"))
    job = None if a.no_training else training_job(home)
    port = free_port()
    with (
        LiveView(port=port, task=TaskKind.PEG, record_dir=home / "recordings") as view,
        serving(create_app(JobRunner(home), viser_port=view.server.get_port())) as app,
    ):
        while view.last is None:
            time.sleep(0.05)  # waiting for the simulation process to send its first frame
        view.sim.send("trial")
        stop = threading.Event()
        busy = threading.Thread(target=keep_busy, args=(view, stop), daemon=True)
        busy.start()
        sim0, wall0 = view.last.t, time.monotonic()
        image_uuid = view.cameras.eye_in_hand._impl.uuid
        direct = f"ws://127.0.0.1:{view.server.get_port()}"
        url = direct if a.direct else f"{app.replace('http', 'ws')}/viser/live"
        times = asyncio.run(watch(url, a.seconds, image_uuid))
        rtf = (view.last.t - sim0) / (time.monotonic() - wall0)
        stop.set()
        busy.join()
    if job is not None:
        job.kill()
    result = {
        "seconds": a.seconds,
        "training_alongside": job is not None,
        "path": "viser's port" if a.direct else "the dashboard's relay (/viser/live)",
        "note": a.note,
        "pose_stream": rate(times["pose"]),
        "image_panel": rate(times["image"]),
        "real_time_factor": rtf,
        "target_real_time_factor": 1.0,
    }
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "stream_rate.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
