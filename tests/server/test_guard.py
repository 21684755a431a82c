"""The dashboard's gate (issue 23): Host and Origin checked in every mode, no state change on
a body that is not JSON, the token on reads too, a random token by default on loopback."""

from __future__ import annotations

import http.client
import json
from urllib.parse import urlsplit

import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from perception.workflow.labelling_steps import label_simulated
from server.app import create_app, serving
from server.cli import _dashboard_url, _token, build_parser, main
from server.cli_options import parse_model
from server.guard import allowed_hosts, host_and_port
from server.jobs import JobRunner

JSON = {"Content-Type": "application/json"}
TEACH = {"kind": "teach", "task": "peg"}
#: The DNS-rebinding repro of the issue: a page of evil.example whose name now resolves to
#: loopback posts a job with the headers its browser sends.
REBOUND = {"Host": "evil.example:8000", "Origin": "http://evil.example:8000", **JSON}


@pytest.fixture(params=[None, "s3cret"], ids=["no-token", "token"])
def client(request, tmp_path):
    """A client of the app in either mode; with a token, the client sends it."""
    runner = JobRunner(tmp_path, program=("true",))
    token = {"X-Cm4rasse-Token": request.param} if request.param else {}
    with TestClient(create_app(runner, token=request.param), headers=JSON | token) as c:
        yield c, runner
    runner.shutdown()


def test_a_rebound_page_cannot_start_a_job_in_any_mode(client) -> None:
    c, runner = client
    r = c.post("/api/jobs", json=TEACH, headers=REBOUND)
    assert r.status_code == 403 and "Host" in r.json()["detail"]
    assert c.get("/api/jobs", headers={"Host": "evil.example:8000"}).status_code == 403
    assert c.get("/", headers={"Host": "evil.example"}).status_code == 403  # pages too
    assert runner.list() == []
    assert c.post("/api/jobs", json=TEACH).status_code == 201  # the server's own name


def test_a_page_of_another_origin_changes_nothing(client) -> None:
    c, runner = client
    for origin in ("http://127.0.0.1:9999", "http://evil.example", "null", "file://"):
        r = c.post("/api/jobs", json=TEACH, headers={"Origin": origin})
        assert r.status_code == 403 and "origin" in r.json()["detail"], origin
    assert runner.list() == []
    assert c.get("/api/jobs", headers={"Origin": "http://evil.example"}).status_code == 200
    assert (
        c.post("/api/jobs", json=TEACH, headers={"Origin": "http://testserver"}).status_code == 201
    )


def test_a_cross_site_form_post_is_refused_and_changes_nothing(client, staged_dataset) -> None:
    """403 from a page of another origin, 415 from a client that names none; the calibration
    stays as it was."""
    c, runner = client
    root = staged_dataset(runner.home)
    label_simulated(root, 4)
    assert c.post("/api/datasets/d/calibrate").status_code == 200
    before = (root / "calibration.json").read_bytes()
    form = {"Content-Type": "application/x-www-form-urlencoded"}
    for kind in (form, {"Content-Type": "text/plain"}, {"Content-Type": "multipart/form-data"}):
        assert c.post("/api/datasets/d/calibrate", content=b"a=b", headers=kind).status_code == 415
        cross_site = kind | {"Origin": "http://evil.example"}
        r = c.post("/api/datasets/d/calibrate", content=b"a=b", headers=cross_site)
        assert r.status_code == 403
    r = c.post("/api/jobs", content=json.dumps(TEACH), headers={"Content-Type": "text/plain"})
    assert r.status_code == 415 and runner.list() == []
    assert (
        c.delete("/api/datasets/d/labels/eye_to_hand/000000.png", headers=form).status_code == 415
    )
    assert (root / "calibration.json").read_bytes() == before
    r = c.post("/api/jobs", json=TEACH, headers={"Content-Type": "application/json; charset=utf-8"})
    assert r.status_code == 201


def test_websockets_of_another_host_or_origin_are_refused_before_accepting(tmp_path) -> None:
    with TestClient(create_app(JobRunner(tmp_path))) as c:
        for headers in ({"host": "evil.example"}, {"origin": "http://evil.example"}):
            with pytest.raises(WebSocketDisconnect) as refused:  # raised while connecting
                with c.websocket_connect("/viser/live", headers=headers):
                    pass
            assert refused.value.code == 1008


def test_allowed_host_names_and_ports(tmp_path) -> None:
    names, exact = allowed_hosts(["Dash.Example", "proxy.example:443", "[fd00::1]"])
    assert {"localhost", "127.0.0.1", "::1", "dash.example", "fd00::1"} <= names
    assert exact == {("proxy.example", 443)}
    for bad in ("a b", "user@host", "host:port", "host/path", ""):
        with pytest.raises(ValueError):
            allowed_hosts([bad])
    assert host_and_port("[::1]:8000") == ("::1", 8000) and host_and_port("x:99999") is None
    app = create_app(JobRunner(tmp_path), allow_hosts=["dash.example", "proxy.example:443"])
    with TestClient(app) as c:
        assert c.get("/api/health", headers={"Host": "dash.example"}).status_code == 200
        assert c.get("/api/health", headers={"Host": "dash.example:81"}).status_code == 403
        assert c.get("/api/health", headers={"Host": "proxy.example:443"}).status_code == 200
        assert c.get("/api/health", headers={"Host": "localhost"}).status_code == 200


def _status(url: str, host: str, path: str = "/api/health") -> int:
    parts = urlsplit(url)
    conn = http.client.HTTPConnection(parts.hostname, parts.port, timeout=10)
    try:
        conn.request("GET", path, headers={"Host": host})
        return conn.getresponse().status
    finally:
        conn.close()


def test_a_real_server_answers_its_own_names_on_its_own_port(tmp_path) -> None:
    runner = JobRunner(tmp_path)
    with serving(create_app(runner)) as url:
        port = urlsplit(url).port
        for host in (f"127.0.0.1:{port}", f"localhost:{port}", f"LOCALHOST:{port}"):
            assert _status(url, host) == 200, host
        for host in ("evil.example", f"evil.example:{port}", f"127.0.0.1:{port + 1}", "a@b", ""):
            assert _status(url, host) == 403, host


# ---------------------------------------------------------------------- serve's token
def _serve_args(*argv: str):
    """``cm4rasse serve``'s options, as its body gets them."""
    args = build_parser().parse_args(["serve", *argv])
    return parse_model(args.cm_model, args)


def test_loopback_serving_gets_a_random_token_per_run(monkeypatch) -> None:
    monkeypatch.delenv("CM4RASSE_TOKEN", raising=False)
    (first, made), (second, _) = _token(_serve_args()), _token(_serve_args())
    assert made and len(first) >= 32 and first != second
    assert _dashboard_url(_serve_args(), first) == f"http://127.0.0.1:8000/?token={first}"
    assert _dashboard_url(_serve_args("--host", "::1"), None) == "http://[::1]:8000/"
    assert _token(_serve_args("--no-token")) == (None, False)


def test_the_token_comes_from_a_file_or_the_environment(monkeypatch, tmp_path) -> None:
    monkeypatch.setenv("CM4RASSE_TOKEN", "from-env")
    assert _token(_serve_args("--host", "0.0.0.0")) == ("from-env", False)
    (tmp_path / "t").write_text("from-file\n")
    assert _token(_serve_args("--token-file", str(tmp_path / "t"))) == ("from-file", False)
    monkeypatch.delenv("CM4RASSE_TOKEN")
    assert _token(_serve_args("--token", "T")) == ("T", False)


@pytest.mark.parametrize(
    "argv",
    [
        ["--host", "0.0.0.0", "--no-token"],
        ["--host", "0.0.0.0"],
        ["--token-file", "/nonexistent"],
        ["--allow-host", "a b"],
    ],
)
def test_serve_refuses_in_one_line(argv, monkeypatch, capsys) -> None:
    monkeypatch.delenv("CM4RASSE_TOKEN", raising=False)
    assert main(["serve", *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("cm4rasse serve: ") and err.count("\n") == 1
