"""Schemathesis over the app's OpenAPI spec (issues 7 and 23): no request, however odd, gets a
5xx, and every answer conforms to the schema (documented status code, content type, body). The
app has a token (sent with every request, as the page's cookie would be); the strategies also
put non-finite numbers (NaN, Infinity) into bodies and 300-character parts into paths.

The app is the real one over a real :class:`JobRunner` in a temporary workspace whose children
are the real CLI; a job the fuzzer manages to start is cancelled at once (its process group
killed before the CLI has imported the simulator), so bad or merely large input never launches
real work and conflicts never pile up.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_headers_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from server.app import create_app
from server.jobs import JobRunner

CHECKS = [
    schemathesis.checks.not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_headers_conformance,
    response_schema_conformance,
]


#: The workspace, removed when the interpreter exits (schemathesis needs the app, hence the
#: runner, when it collects the operations).
HOME = tempfile.TemporaryDirectory(prefix="cm4rasse-fuzz-")
RUNNER = JobRunner(HOME.name)
TOKEN = "fuzz-token"
APP = create_app(RUNNER, token=TOKEN)
#: What the page sends: its token (as the session cookie) and, changing state, JSON.
HEADERS = {"X-Cm4rasse-Token": TOKEN, "Content-Type": "application/json"}
schema = schemathesis.openapi.from_asgi("/openapi.json", APP)
NON_FINITE = st.sampled_from([float("nan"), float("inf"), float("-inf")])


def _numbers(value, at=()) -> list[tuple]:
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


@schema.hook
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


@schema.hook
def flatmap_path_parameters(context, path_parameters):
    """The parameters, or one of them 300 characters long (past any file name's limit)."""
    if not path_parameters:
        return st.just(path_parameters)
    long = st.sampled_from(sorted(path_parameters)).map(lambda k: path_parameters | {k: "x" * 300})
    return st.one_of(st.just(path_parameters), long)


@pytest.fixture(scope="module")
def runner(_staged_dataset):
    """The runner, its workspace holding the small staged dataset ``d`` (the name the spec's
    examples use), so that labelling requests reach a real dataset too."""
    shutil.copytree(_staged_dataset, Path(HOME.name) / "datasets" / "d")
    yield RUNNER
    RUNNER.shutdown()


@schema.parametrize()
@settings(max_examples=50, deadline=None, suppress_health_check=list(HealthCheck))
def test_no_request_gets_a_server_error(case, runner) -> None:
    response = case.call_and_validate(headers=HEADERS, checks=CHECKS)
    if case.method == "POST" and case.path == "/api/jobs" and response.status_code == 201:
        job_id = response.json()["id"]
        runner.cancel(job_id)
        assert runner.wait(job_id, timeout=30).state == "cancelled"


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
def test_refusals_are_the_documented_ones(runner, method, path, url, body, status) -> None:
    """What the fuzzer found undocumented: each answer now conforms to the spec."""
    with TestClient(APP, headers=HEADERS) as client:
        response = client.request(method, url, content=body)
    assert response.status_code == status, response.text
    schema[path][method].validate_response(response)
