"""Fuzzing the dashboard (issue 23): thousands of odd requests against real servers on
loopback, and not one 5xx among them.

    python bench/fuzz.py [--examples 150] [--handshakes 300] [--calibrations 16]
                         [--out bench/results]

Two servers (the app over a real :class:`JobRunner` whose children are the real CLI, served
by uvicorn on 127.0.0.1), one with a token and one without, each with a workspace holding a
small staged dataset ``d`` labelled by the simulated annotator, and each sent:

- **schemathesis** over every operation of its OpenAPI spec, up to ``--examples`` cases each,
  with the strategies of :func:`flatmap_body` (a number of a JSON body made NaN or ±Infinity)
  and :func:`flatmap_path_parameters` (a path parameter 300 characters long), each case with
  the right token, a wrong one or none; a job that a case starts is cancelled at once;
- **the relay's websockets** (``/viser/live``, ``/viser/replay``): ``--handshakes``
  handshakes of :data:`HANDSHAKES` (Host, Origin, token, path drawn), each checked against
  :func:`expected` (relayed to the view only when all is right);
- **the issue's repros**: a DNS-rebound ``POST /api/jobs`` (``Host`` and ``Origin``
  ``evil.example``) and cross-site form posts to ``/api/datasets/d/calibrate``, which must
  leave ``calibration.json`` as it was;
- **concurrent calibrations**: ``--calibrations`` ``POST /api/datasets/d/calibrate`` at once.

Writes ``fuzz.json``: the request count, the histogram of outcomes (HTTP statuses; ``ws:CODE``
for a handshake: ``ws:403`` refused, ``ws:1008`` accepted and closed for want of a token,
``ws:relayed`` a message echoed by the view), each 5xx and each
handshake whose outcome was not :func:`expected`. ``tests/server/test_api_fuzz.py`` runs the
same corpus, small.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import socket
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import urlsplit

import requests
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect
from websockets.sync.server import serve

from server.app import create_app, serving
from server.jobs import JobRunner

TOKEN = "fuzz-token"
LONG = "x" * 300  # past any file name's limit (255 bytes)
NON_FINITE = st.sampled_from([float("nan"), float("inf"), float("-inf")])
#: A rebound page's: its name now resolves to loopback (issue 23's repro).
EVIL = "evil.example"


# ---------------------------------------------------------------------- schemathesis hooks
def _numbers(value, at: tuple = ()) -> list[tuple]:
    """Where ``value`` (a JSON body) holds numbers: a key path for each."""
    if isinstance(value, int | float) and not isinstance(value, bool):
        return [at]
    if isinstance(value, dict | list):
        items = value.items() if isinstance(value, dict) else enumerate(value)
        return [p for k, v in items for p in _numbers(v, (*at, k))]
    return []


def _replaced(value, at: tuple, new):
    if not at:
        return new
    copy = dict(value) if isinstance(value, dict) else list(value)
    copy[at[0]] = _replaced(value[at[0]], at[1:], new)
    return copy


def flatmap_body(context, body):
    """The body, or (as raw JSON text, which allows them) one of its numbers made non-finite."""
    spots = _numbers(body)
    if not spots:
        return st.just(body)
    text = st.builds(
        lambda at, x: json.dumps(_replaced(body, at, x)).encode(),
        st.sampled_from(spots),
        NON_FINITE,
    )
    return st.one_of(st.just(body), text)


def flatmap_path_parameters(context, path_parameters):
    """The parameters, or one of them 300 characters long."""
    if not path_parameters:
        return st.just(path_parameters)
    long = st.sampled_from(sorted(path_parameters)).map(lambda k: path_parameters | {k: LONG})
    return st.one_of(st.just(path_parameters), long)


def fuzzed_schema(app):
    """``app``'s OpenAPI spec for schemathesis, with this corpus's strategies."""
    schema = schemathesis.openapi.from_asgi("/openapi.json", app)
    schema.hook(flatmap_body)
    schema.hook(flatmap_path_parameters)
    return schema


def page_headers(token: str | None, auth: str = "right") -> dict[str, str]:
    """What the page sends (JSON, its token as the session cookie would be), or with ``auth``
    ``wrong`` or ``none`` a wrong token or none."""
    given = {"right": token, "wrong": "wrong-token", "none": None}[auth]
    return {"Content-Type": "application/json"} | ({"X-Cm4rasse-Token": given} if given else {})


def cancel_started(runner: JobRunner, case, response) -> None:
    """Cancel at once a job that a case started (its process group killed before the CLI has
    imported the simulator), so that fuzzing never launches real work."""
    if case.method == "POST" and case.path == "/api/jobs" and response.status_code == 201:
        runner.cancel(response.json()["id"])


def job_states(runner: JobRunner) -> Counter:
    """How the jobs that fuzzing started ended (each awaited)."""
    return Counter(runner.wait(job.id, timeout=30).state for job in runner.list())


# ---------------------------------------------------------------------- the relay's websockets
@dataclass(frozen=True)
class Handshake:
    """One websocket handshake with the relay: ``host`` and ``origin`` are templates of the
    server's ``{port}``; ``token`` is sent as ``via`` (``header`` or ``query``)."""

    path: str
    host: str
    origin: str | None
    token: str | None
    via: str

    def url_and_headers(self, port: int) -> tuple[str, dict[str, str]]:
        query = f"?token={self.token}" if self.token and self.via == "query" else ""
        headers = {"X-Cm4rasse-Token": self.token} if self.token and self.via == "header" else {}
        return f"ws://{self.host.format(port=port)}{self.path}{query}", headers


OWN_HOSTS = ("127.0.0.1:{port}", "localhost:{port}")
HANDSHAKES = st.builds(
    Handshake,
    path=st.sampled_from(["/viser/live", "/viser/replay", f"/viser/{LONG}", f"/viser/live/{LONG}"]),
    host=st.sampled_from([*OWN_HOSTS, f"{EVIL}:{{port}}", EVIL, "127.0.0.1:1"]),
    origin=st.one_of(
        st.none(),
        st.sampled_from(["http://127.0.0.1:{port}", f"http://{EVIL}:{{port}}", "null"]),
    ),
    token=st.one_of(st.none(), st.just(TOKEN), st.text("abcXYZ019-_", min_size=1, max_size=40)),
    via=st.sampled_from(["header", "query"]),
)


def expected(h: Handshake, token: str | None) -> str:
    """What the relay must answer ``h`` with, on a server of ``token`` with no replay open."""
    own = h.host in OWN_HOSTS and (h.origin is None or h.origin.startswith("http://127.0.0.1:"))
    if not own or h.path not in ("/viser/live", "/viser/replay"):
        return "ws:403"  # refused before accepting: a foreign page, a path part too long
    if token is not None and h.token != token:
        return "ws:1008"
    # No replay open: the relay closes the handshake (1013) before accepting it, which the
    # client sees as HTTP 403.
    return "ws:relayed" if h.path == "/viser/live" else "ws:403"


def relay_outcome(port: int, h: Handshake) -> str:
    """What the server on loopback ``port`` answers ``h`` with (the TCP connection goes to
    loopback whatever the Host, as after DNS rebinding)."""
    url, headers = h.url_and_headers(port)
    origin = None if h.origin is None else h.origin.format(port=port)
    sock = socket.create_connection(("127.0.0.1", port), timeout=10)
    try:
        with connect(url, sock=sock, origin=origin, additional_headers=headers) as ws:
            ws.send("ping")
            return "ws:relayed" if ws.recv(timeout=10) == "ping" else "ws:garbled"
    except InvalidStatus as e:
        return f"ws:{e.response.status_code}"
    except ConnectionClosed as e:
        return f"ws:{e.rcvd.code if e.rcvd else 'dropped'}"
    finally:
        sock.close()


@contextlib.contextmanager
def echo_view() -> Iterator[int]:
    """A websocket server on loopback standing in for the live 3D view: it echoes; its port."""

    def echo(ws) -> None:
        for message in ws:
            ws.send(message)

    with serve(echo, "127.0.0.1", 0) as server:
        thread = threading.Thread(target=server.serve_forever, daemon=True)
        thread.start()
        yield server.socket.getsockname()[1]
        server.shutdown()


# ---------------------------------------------------------------------- calibrations
def calibrate_at_once(url: str, headers: dict[str, str], n: int) -> list[int]:
    """The statuses of ``n`` ``POST /api/datasets/d/calibrate`` sent at once."""
    start = threading.Barrier(n)

    def one(_: int) -> int:
        start.wait()
        return requests.post(f"{url}/api/datasets/d/calibrate", headers=headers, timeout=120)

    with ThreadPoolExecutor(n) as pool:
        return [r.status_code for r in pool.map(one, range(n))]


def label_dataset(home: Path) -> Path:
    """``home/datasets/d``: a small staged peg dataset (6 placements × 2 offsets) with the
    simulated annotator's labels on 4 + 4 images."""
    from perception.dataset.collection_plan import plan_collection, write_staged_dataset
    from perception.workflow.labelling_steps import label_simulated
    from policy.task.task_spec import load_builtin
    from workcell.scene import BoardMode, SceneConfig
    from workcell.task_geometry import TaskKind
    from workcell.workcell import Workcell, WorkcellConfig

    spec = load_builtin(TaskKind.PEG)
    s = spec.s_uncon
    plan = plan_collection(((s.x.lo, s.x.hi), (s.y.lo, s.y.hi), (s.rz.lo, s.rz.hi)), 6, 2)
    root = home / "datasets" / "d"
    with Workcell(WorkcellConfig(scene=SceneConfig(board_mode=BoardMode.FREE))) as cell:
        write_staged_dataset(root, cell, plan, spec.key_poses["bottleneck"])
    label_simulated(root, 4)
    return root


# ---------------------------------------------------------------------- the run
@dataclass
class Tally:
    """Outcomes by section, the 5xx and the unexpected ones, the end states of the jobs that
    fuzzing started, how many requests held what the corpus must hold (:func:`oddities`)."""

    outcomes: dict[str, Counter] = field(default_factory=dict)
    server_errors: list[str] = field(default_factory=list)
    unexpected: list[str] = field(default_factory=list)
    jobs: Counter = field(default_factory=Counter)
    odd: Counter = field(default_factory=Counter)

    def add(self, section: str, outcome: str, what: str, want: str | None = None) -> None:
        self.outcomes.setdefault(section, Counter())[outcome] += 1
        if outcome.startswith("5") or outcome in ("ws:500", "ws:1011"):
            self.server_errors.append(f"{outcome} {what}"[:400])
        if want is not None and outcome != want:
            self.unexpected.append(f"{outcome} (want {want}) {what}"[:400])


def oddities(body, path_parts) -> list[str]:
    """What of the corpus's must-haves a request holds: a non-finite number in its body, a
    300-character path part."""
    text = body if isinstance(body, bytes) else b""
    odd = ["non-finite number"] if b"NaN" in text or b"Infinity" in text else []
    return odd + (["300-character path part"] if LONG in path_parts else [])


def fuzz_operations(url: str, app, runner: JobRunner, token: str | None, tally: Tally, n: int):
    """Schemathesis: up to ``n`` cases of each operation of ``app`` (served at ``url``, over
    ``runner``, with ``token``), each with the right token, a wrong one or none."""
    for result in fuzzed_schema(app).get_all_operations():
        operation = result.ok()

        @settings(
            max_examples=n, database=None, deadline=None, suppress_health_check=list(HealthCheck)
        )
        @given(case=operation.as_strategy(), auth=st.sampled_from(["right", "wrong", "none"]))
        def one(case, auth: str) -> None:
            response = case.call(base_url=url, headers=page_headers(token, auth))
            tally.odd.update(oddities(case.body, (case.path_parameters or {}).values()))
            tally.add("schemathesis", str(response.status_code), f"{case.method} {case.path}")
            cancel_started(runner, case, response)

        one()


def fuzz_relay(port: int, token: str | None, tally: Tally, n: int) -> None:
    """``n`` handshakes with the relay, each against what it must answer."""

    @settings(max_examples=n, database=None, deadline=None)
    @given(HANDSHAKES)
    def one(h: Handshake) -> None:
        tally.add("relay", relay_outcome(port, h), repr(h), expected(h, token))
        tally.odd.update(oddities(None, h.path.split("/")))

    one()


def repros(url: str, token: str | None, root: Path, tally: Tally) -> bool:
    """The issue's repros, each refused: a rebound page's job (403), cross-site forms to
    calibrate (403; 415 from a client that names no origin). Whether ``calibration.json``
    stayed as it was."""
    port = urlsplit(url).port
    before = (root / "calibration.json").read_bytes()
    rebound = page_headers(token) | {"Host": f"{EVIL}:{port}", "Origin": f"http://{EVIL}:{port}"}
    teach = json.dumps({"kind": "teach", "task": "peg"})
    r = requests.post(f"{url}/api/jobs", data=teach, headers=rebound, timeout=30)
    tally.add("repros", str(r.status_code), "rebound POST /api/jobs", "403")
    for kind in ("application/x-www-form-urlencoded", "multipart/form-data", "text/plain"):
        for origin, want in ((f"http://{EVIL}", "403"), (None, "415")):
            form = (
                page_headers(token)
                | {"Content-Type": kind}
                | ({"Origin": origin} if origin else {})
            )
            r = requests.post(
                f"{url}/api/datasets/d/calibrate", data="a=b", headers=form, timeout=30
            )
            tally.add("repros", str(r.status_code), f"{kind} POST calibrate from {origin}", want)
    return (root / "calibration.json").read_bytes() == before


def fuzz_server(token: str | None, args, tally: Tally) -> bool:
    """The whole corpus against one server of ``token``; whether the repros left the
    calibration as it was."""
    with tempfile.TemporaryDirectory(prefix="cm4rasse-fuzz-") as home, echo_view() as view:
        root = label_dataset(Path(home))
        runner = JobRunner(home)
        try:
            app = create_app(runner, token=token, viser_port=view)
            with serving(app) as url:
                for status in calibrate_at_once(url, page_headers(token), args.calibrations):
                    tally.add("calibrations", str(status), "concurrent POST calibrate", "200")
                unchanged = repros(url, token, root, tally)
                fuzz_relay(urlsplit(url).port, token, tally, args.handshakes)
                fuzz_operations(url, app, runner, token, tally, args.examples)
                tally.jobs.update(job_states(runner))
        finally:
            runner.shutdown()
    return unchanged


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--examples", type=int, default=150, help="schemathesis cases per operation")
    p.add_argument("--handshakes", type=int, default=300, help="relay handshakes per server")
    p.add_argument("--calibrations", type=int, default=16, help="calibrations sent at once")
    p.add_argument("--out", type=Path, default=Path("bench/results"))
    args = p.parse_args()
    tally, started = Tally(), time.monotonic()
    unchanged = [fuzz_server(token, args, tally) for token in (TOKEN, None)]
    total = Counter()
    for counts in tally.outcomes.values():
        total.update(counts)
    result = {
        "requests": sum(total.values()),
        "server_errors": len(tally.server_errors),
        "unexpected": len(tally.unexpected),
        "calibration_unchanged_by_repros": all(unchanged),
        "requests_with": dict(tally.odd),
        "jobs_started_by_fuzzing": dict(tally.jobs),
        "statuses": dict(sorted(total.items())),
        "by_section": {s: dict(sorted(c.items())) for s, c in tally.outcomes.items()},
        "seconds": round(time.monotonic() - started, 1),
        "settings": vars(args) | {"out": str(args.out)},
        "server_error_examples": tally.server_errors[:20],
        "unexpected_examples": tally.unexpected[:20],
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "fuzz.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps({k: result[k] for k in ("requests", "server_errors", "unexpected")}))


if __name__ == "__main__":
    main()
