"""A soak of the dashboard on loopback (issue 23): ``cm4rasse serve`` as a user runs it, with the
live view streaming to a browser, two jobs running and the page polling, for ``--minutes``.

    nice -n 10 python bench/soak.py [--minutes 30] [--every 10] [--out bench/results]

The real server (``cm4rasse serve``, its own process) in a temporary workspace, its token read
from a file; one headless Chromium (Debian's, driven by Playwright) with two tabs of one
session: the dashboard's page, opened once with ``?token=`` and then polling at its own rate
(jobs every second, datasets and recordings every 5 s), and the live 3D view
(``/viser/live/``, through the relay). Two jobs started through the API: an evaluation that
records each trial, and an embodied collection (which records its session), both sized to
outlast the soak, each started again (the next seed) if it ends before, both cancelled at its
end. Every ``--every`` seconds the script times
``GET /api/recordings`` (and ``GET /api/health``, what any request waits for on the loaded
server) and reads the server process's resident memory (``/proc``).

Writes ``soak.json``: the 5xx seen (by the page's requests and by the sampler's), the
listing's latency at the end (the last sample, and the median of the last minute's), its
median and its maximum (the health check's beside them), the server's RSS at the first sample
and at the last and its growth (rounded to 0.1 MB), the recordings listed and the live file's
size at the end, how the jobs ended, and every sample. Goals: no 5xx, the listing under 50 ms
at the end, growth under 50 MB.
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import signal
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from dataclasses import asdict, dataclass, field
from pathlib import Path

from harness import free_port, launch_chromium

VIEW_MS = 120_000  # the viser page's first GUI, software WebGL on a loaded machine
JOBS = (
    {"kind": "evaluate", "task": "peg", "trials": 1000, "record": True},
    {"kind": "collect", "task": "peg", "points": 400, "poses": 5, "dataset": "soak"},
)


@dataclass
class Sample:
    t: float  # s since the first sample
    listing_ms: float
    listing_status: int
    health_ms: float  # GET /api/health: what any request waits for on the loaded server
    recordings: int
    rss_mb: float


@dataclass
class Soak:
    """What the sampler and the page saw: statuses (a histogram), the 5xx."""

    samples: list[Sample] = field(default_factory=list)
    statuses: dict[str, int] = field(default_factory=dict)
    server_errors: list[str] = field(default_factory=list)

    def saw(self, status: int, what: str) -> None:
        self.statuses[str(status)] = self.statuses.get(str(status), 0) + 1
        if status >= 500:
            self.server_errors.append(f"{status} {what}")


class Dashboard:
    """``cm4rasse serve`` on loopback in ``home``, with the token ``token`` from a file."""

    def __init__(self, home: Path, token: str) -> None:
        self.home, self.token, self.port = home, token, free_port()
        (home / "token").write_text(token + "\n")
        self.url = f"http://127.0.0.1:{self.port}"
        self.log = (home / "serve.log").open("w")
        cm4rasse = Path(sys.executable).with_name("cm4rasse")
        argv = [str(cm4rasse), "--home", str(home), "serve", "--port", str(self.port)]
        argv += ["--viser-port", str(free_port()), "--replay-port", str(free_port())]
        argv += ["--token-file", str(home / "token")]
        env = {k: v for k, v in os.environ.items() if k != "CM4RASSE_TOKEN"}
        env |= {"HOME": str(home), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
        self.process = subprocess.Popen(argv, stdout=self.log, stderr=subprocess.STDOUT, env=env)

    def call(self, path: str, body: dict | None = None) -> tuple[int, bytes]:
        """Status and body of a request with the token (JSON when ``body`` is given)."""
        headers = {"X-Cm4rasse-Token": self.token, "Content-Type": "application/json"}
        data = None if body is None else json.dumps(body).encode()
        request = urllib.request.Request(self.url + path, data, headers)
        try:
            with urllib.request.urlopen(request, timeout=60) as r:
                return r.status, r.read()
        except urllib.error.HTTPError as e:
            return e.code, e.read()

    def wait_until_live(self, timeout: float = 300.0) -> None:
        """Until the API answers and the live cell records."""
        deadline = time.monotonic() + timeout
        while not (self._answers() and list((self.home / "recordings").glob("live-*.mcap"))):
            if self.process.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"serve did not start: see {self.log.name}")
            time.sleep(0.5)  # polling a port and a folder, with a deadline

    def _answers(self) -> bool:
        try:
            return self.call("/api/health")[0] == 200
        except OSError:
            return False

    def rss_mb(self) -> float:
        """The server process's resident memory (``/proc``), in MB."""
        for line in Path(f"/proc/{self.process.pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
        raise RuntimeError("no VmRSS")

    def stop(self) -> int:
        self.process.send_signal(signal.SIGTERM)
        try:
            return self.process.wait(timeout=120)
        except subprocess.TimeoutExpired:
            self.process.kill()
            return self.process.wait()
        finally:
            self.log.close()


def timed(dashboard: Dashboard, soak: Soak, path: str) -> tuple[float, int, bytes]:
    """Milliseconds, status and body of ``GET path``."""
    start = time.perf_counter()
    status, body = dashboard.call(path)
    soak.saw(status, f"sampler GET {path}")
    return round((time.perf_counter() - start) * 1000, 2), status, body


def sample(dashboard: Dashboard, soak: Soak, t0: float) -> Sample:
    """One sample: the listing and the health check timed, the server's RSS."""
    ms, status, body = timed(dashboard, soak, "/api/recordings")
    health_ms = timed(dashboard, soak, "/api/health")[0]
    listed = len(json.loads(body)["recordings"]) if status == 200 else 0
    t = round(time.monotonic() - t0, 1)
    return Sample(t, ms, status, health_ms, listed, dashboard.rss_mb())


def open_pages(browser, dashboard: Dashboard, soak: Soak):
    """The dashboard's page (polling) and the live view (streaming), in one session."""
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    context.on("response", lambda r: soak.saw(r.status, f"page {r.request.method} {r.url}"))
    page = context.new_page()
    page.goto(f"{dashboard.url}/?token={dashboard.token}")  # the session cookie from here on
    view = context.new_page()
    view.goto(f"{dashboard.url}/viser/live/")
    view.get_by_text("Connected").wait_for(timeout=VIEW_MS)
    return page


class Jobs:
    """The two jobs of :data:`JOBS`, kept running: one that ends is started again (the next
    seed; a collection into a dataset of its own); how each ended is kept."""

    def __init__(self, dashboard: Dashboard) -> None:
        self.dashboard, self.started, self.ended = dashboard, 0, []
        self.ids = [self._start(job) for job in JOBS]

    def _start(self, job: dict) -> str:
        self.started += 1
        request = job | {"seed": self.started}
        if job["kind"] == "collect":
            request["dataset"] = f"{job['dataset']}-{self.started}"
        status, body = self.dashboard.call("/api/jobs", request)
        if status != 201:
            raise RuntimeError(f"job {request} refused: {status} {body[:300]!r}")
        return json.loads(body)["id"]

    def _state(self, job_id: str) -> dict:
        status, body = self.dashboard.call(f"/api/jobs/{job_id}")
        job = json.loads(body) if status == 200 else {"state": f"HTTP {status}"}
        error = (job.get("error") or "").strip().splitlines()[-1:]  # its last line says why
        error = [e.replace(str(self.dashboard.home), "HOME") for e in error]  # no scratch paths
        return {k: job.get(k) for k in ("id", "kind", "state", "progress")} | {"error": error}

    def keep_running(self) -> None:
        for slot, job_id in enumerate(self.ids):
            state = self._state(job_id)
            if state["state"] in ("succeeded", "failed", "cancelled"):
                self.ended.append(state)
                self.ids[slot] = self._start(JOBS[slot])

    def stop(self) -> list[dict]:
        """Cancel the jobs; their states before."""
        states = [self._state(job_id) for job_id in self.ids]
        for job_id in self.ids:
            self.dashboard.call(f"/api/jobs/{job_id}/cancel", {})
        return states


def run(args: argparse.Namespace, home: Path) -> dict:
    from playwright.sync_api import sync_playwright

    soak, dashboard = Soak(), Dashboard(home, secrets.token_urlsafe(32))
    try:
        dashboard.wait_until_live()
        with sync_playwright() as p:
            browser = launch_chromium(p)
            page = open_pages(browser, dashboard, soak)
            jobs = Jobs(dashboard)
            t0 = end = time.monotonic()
            end += args.minutes * 60
            while time.monotonic() < end:
                soak.samples.append(sample(dashboard, soak, t0))
                jobs.keep_running()
                page.wait_for_timeout(args.every * 1000)  # the page polls meanwhile
            states = {"at_end": jobs.stop(), "ended_and_restarted": jobs.ended}
            browser.close()
    finally:
        code = dashboard.stop()
    return summary(args, soak, dashboard, states, code)


def summary(args, soak: Soak, dashboard: Dashboard, states: dict, code: int) -> dict:
    listing = [s.listing_ms for s in soak.samples]
    last_minute = [s.listing_ms for s in soak.samples if s.t >= soak.samples[-1].t - 60]
    health = [s.health_ms for s in soak.samples]
    rss = [s.rss_mb for s in soak.samples]
    live = max((dashboard.home / "recordings").glob("live-*.mcap"), key=os.path.getsize)
    return {
        "minutes": args.minutes,
        "samples": len(soak.samples),
        "server_errors": len(soak.server_errors),
        "server_error_examples": soak.server_errors[:20],
        "statuses": dict(sorted(soak.statuses.items())),
        "listing_ms": {
            "end": listing[-1],
            "end_minute_median": round(statistics.median(last_minute), 2),
            "median": round(statistics.median(listing), 2),
            "max": max(listing),
            "first": listing[0],
        },
        "health_ms": {
            "end": health[-1],
            "median": round(statistics.median(health), 2),
            "max": max(health),
        },
        "rss_mb": {
            "first": round(rss[0], 1),
            "end": round(rss[-1], 1),
            "max": round(max(rss), 1),
            "growth": round(rss[-1] - rss[0], 1),
        },
        "recordings_listed_at_end": soak.samples[-1].recordings,
        "live_recording_mb_at_end": round(live.stat().st_size / 1e6, 1),
        "jobs": states,
        "serve_exit_code": code,
        "goals": {
            "no_5xx": not soak.server_errors,
            "listing_under_50ms_at_end": listing[-1] < 50,
            "rss_growth_under_50mb": rss[-1] - rss[0] < 50,
        },
        "every_s": args.every,
        "trace": [asdict(s) for s in soak.samples],
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=30.0)
    p.add_argument("--every", type=float, default=10.0, help="seconds between samples")
    p.add_argument("--out", type=Path, default=Path("bench/results"))
    args = p.parse_args()
    with tempfile.TemporaryDirectory(prefix="cm4rasse-soak-") as home:
        result = run(args, Path(home))
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "soak.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps({k: result[k] for k in ("server_errors", "listing_ms", "rss_mb", "goals")}))


if __name__ == "__main__":
    main()
