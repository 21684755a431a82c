"""Schemathesis over the app's OpenAPI spec (issues 7 and 23): no request, however odd, gets a
5xx, and every answer conforms to the schema (documented status code, content type, body); the
relay's websockets answer every handshake as they must. The corpus is ``bench/fuzz.py``'s
(which runs it thousands of requests long), here small: the app with a token (sent with every
request, as the page's cookie would be) and without one; non-finite numbers (NaN, Infinity) in
bodies and 300-character parts in paths.

The app is the real one over a real :class:`JobRunner` in a temporary workspace whose children
are the real CLI; a job the fuzzer manages to start is cancelled at once (its process group
killed before the CLI has imported the simulator), so bad or merely large input never launches
real work and conflicts never pile up.
"""

from __future__ import annotations

import importlib.util
import json
import shutil
import sys
import tempfile
from pathlib import Path
from urllib.parse import urlsplit

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_headers_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from server.app import create_app, serving
from server.jobs import JobRunner


def _bench(name: str):
    """The script ``bench/NAME.py`` as a module: the corpus is the benchmark's."""
    path = Path(__file__).resolve().parents[2] / "bench" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"bench_{name}", path)
    module = sys.modules[spec.name] = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


fuzz = _bench("fuzz")
CHECKS = [
    schemathesis.checks.not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_headers_conformance,
    response_schema_conformance,
]
#: The workspaces, removed when the interpreter exits (schemathesis needs the apps, hence the
#: runners, when it collects the operations).
HOMES = {mode: tempfile.TemporaryDirectory(prefix=f"cm4rasse-fuzz-{mode}-") for mode in "tn"}
RUNNERS = {mode: JobRunner(home.name) for mode, home in HOMES.items()}
TOKEN = fuzz.TOKEN
APP = create_app(RUNNERS["t"], token=TOKEN)
#: What the page sends: its token (as the session cookie) and, changing state, JSON.
HEADERS = fuzz.page_headers(TOKEN)
schema = fuzz.fuzzed_schema(APP)
open_schema = fuzz.fuzzed_schema(create_app(RUNNERS["n"]))
open_schema.config.phases.coverage.enabled = False  # the token app's run covers the edges
EXAMPLES = settings(max_examples=12, deadline=None, suppress_health_check=list(HealthCheck))


@pytest.fixture(scope="module")
def runners(_staged_dataset):
    """The runners, each workspace holding the small staged dataset ``d`` (the name the
    spec's examples use), so that labelling requests reach a real dataset too."""
    for home in HOMES.values():
        shutil.copytree(_staged_dataset, Path(home.name) / "datasets" / "d")
    yield RUNNERS
    for runner in RUNNERS.values():
        runner.shutdown()


@schema.parametrize()
@EXAMPLES
def test_no_request_gets_a_server_error(case, runners) -> None:
    response = case.call_and_validate(headers=HEADERS, checks=CHECKS)
    fuzz.cancel_started(runners["t"], case, response)


@open_schema.parametrize()
@EXAMPLES
def test_no_request_gets_a_server_error_without_a_token(case, runners) -> None:
    response = case.call_and_validate(headers=fuzz.page_headers(None), checks=CHECKS)
    fuzz.cancel_started(runners["n"], case, response)


@pytest.mark.parametrize("token", [TOKEN, None], ids=["token", "no-token"])
def test_the_relay_answers_every_handshake_as_it_must(tmp_path, token) -> None:
    """Host, Origin, token and path drawn: relayed to the view only when all is right."""
    with fuzz.echo_view() as view, serving(create_app(JobRunner(tmp_path), token, view)) as url:
        port = urlsplit(url).port

        @settings(max_examples=60, deadline=None, database=None)
        @given(fuzz.HANDSHAKES)
        def answered(h) -> None:
            assert fuzz.relay_outcome(port, h) == fuzz.expected(h, token), h

        answered()


@pytest.mark.parametrize(
    ("method", "path", "url", "body", "status"),
    [
        ("POST", "/api/jobs", "/api/jobs", b"t\xc3", 400),  # not UTF-8: FastAPI's 400
        (
            "PUT",
            "/api/datasets/{name}/labels/{image_id}",
            "/api/datasets/d/labels/a.png",
            b"t\xc3",
            400,
        ),
        ("POST", "/api/replay", "/api/replay", None, 422),  # pydantic's list, not a message
        ("GET", "/api/datasets/{name}/to-label", "/api/datasets/d/to-label?k=2", None, 422),
        ("GET", "/api/jobs/{job_id}/log", "/api/jobs/nope/log", None, 404),  # JSON, not text
    ],
)
def test_refusals_are_the_documented_ones(runners, method, path, url, body, status) -> None:
    """What the fuzzer found undocumented: each answer now conforms to the spec."""
    with TestClient(APP, headers=HEADERS) as client:
        response = client.request(method, url, content=body)
    assert response.status_code == status, response.text
    schema[path][method].validate_response(response)


def test_calibrations_at_once_get_no_server_error(tmp_path, staged_dataset) -> None:
    from perception.workflow.labelling_steps import label_simulated

    root = staged_dataset(tmp_path)
    label_simulated(root, 4)
    runner = JobRunner(tmp_path, program=("true",))
    try:
        with serving(create_app(runner, token=TOKEN)) as url:
            statuses = fuzz.calibrate_at_once(url, HEADERS, 8)
    finally:
        runner.shutdown()
    assert statuses == [200] * 8
    assert json.loads((root / "calibration.json").read_text())["schema"].startswith("cm4rasse.")
    assert not list(root.glob(".calibration.json.*"))  # no temporary file left behind
