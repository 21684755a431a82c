"""Schemathesis over the app's OpenAPI spec (issue 7): no request, however odd, gets a 5xx, and
every answer conforms to the schema (documented status code, content type, body).

The app is the real one over a real :class:`JobRunner` in a temporary workspace whose children
are the real CLI; a job the fuzzer manages to start is cancelled at once (its process group
killed before the CLI has imported the simulator), so bad or merely large input never launches
real work and conflicts never pile up.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, settings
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
APP = create_app(RUNNER)
schema = schemathesis.openapi.from_asgi("/openapi.json", APP)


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
    response = case.call_and_validate(checks=CHECKS)
    if case.method == "POST" and case.path == "/api/jobs" and response.status_code == 201:
        job_id = response.json()["id"]
        runner.cancel(job_id)
        assert runner.wait(job_id, timeout=30).state == "cancelled"


@pytest.mark.parametrize(
    ("method", "path", "url", "body", "status"),
    [
        ("POST", "/api/jobs", "/api/jobs", b"t\xc3", 400),  # not UTF-8: FastAPI's 400
        ("PUT", "/api/datasets/{name}/labels/{image_id}", "/api/datasets/d/labels/a.png",
         b"t\xc3", 400),
        ("POST", "/api/replay", "/api/replay", None, 422),  # pydantic's list, not a message
        ("GET", "/api/datasets/{name}/to-label", "/api/datasets/d/to-label?k=2", None, 422),
        ("GET", "/api/jobs/{job_id}/log", "/api/jobs/nope/log", None, 404),  # JSON, not text
    ],
)  # fmt: skip
def test_refusals_are_the_documented_ones(runner, method, path, url, body, status) -> None:
    """What the fuzzer found undocumented: each answer now conforms to the spec."""
    headers = {"Content-Type": "application/json"}
    with TestClient(APP) as client:
        response = client.request(method, url, content=body, headers=headers)
    assert response.status_code == status, response.text
    schema[path][method].validate_response(response)
