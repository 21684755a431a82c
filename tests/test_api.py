"""The REST API: jobs run as real child processes; bad input is refused and changes nothing."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from recordings import McapRecorder, timestamp
from server.app import create_app
from server.jobs import JobRunner

pytestmark = pytest.mark.slow


@pytest.fixture
def api(tmp_path):
    runner = JobRunner(tmp_path)
    with TestClient(create_app(runner)) as client:
        yield client, runner
    runner.shutdown()


def test_evaluate_job_runs_to_100_percent_with_its_result(api) -> None:
    client, runner = api
    r = client.post("/api/jobs", json={"kind": "evaluate", "task": "peg", "trials": 2})
    assert r.status_code == 201, r.text
    job = runner.wait(r.json()["id"], timeout=120)
    got = client.get(f"/api/jobs/{job.id}").json()
    assert got["state"] == "succeeded" and got["progress"] == 1.0
    assert got["result"]["trials"] == 2 and got["result"]["success_rate"] == 1.0
    assert '"progress": 1.0' in client.get(f"/api/jobs/{job.id}/log").text
    assert [j["id"] for j in client.get("/api/jobs").json()["jobs"]] == [job.id]


def test_cancel_stops_a_running_job(api) -> None:
    client, runner = api
    job_id = client.post(
        "/api/jobs", json={"kind": "evaluate", "task": "gear", "trials": 500}
    ).json()["id"]
    assert client.post(f"/api/jobs/{job_id}/cancel").json()["state"] == "cancelled"
    job = runner.wait(job_id, timeout=60)
    assert job.state == "cancelled" and job.returncode != 0 and job.progress < 1.0


def test_a_restarted_server_lists_finished_jobs(api, tmp_path) -> None:
    client, runner = api
    job_id = client.post("/api/jobs", json={"kind": "evaluate", "task": "peg", "trials": 1}).json()[
        "id"
    ]
    runner.wait(job_id, timeout=120)
    again = JobRunner(tmp_path)
    assert again.get(job_id).state == "succeeded" and again.get(job_id).result["trials"] == 1


def test_two_jobs_writing_the_same_spec_are_refused(api) -> None:
    client, runner = api
    first = client.post("/api/jobs", json={"kind": "teach", "task": "peg"})
    second = client.post("/api/jobs", json={"kind": "teach", "task": "peg"})
    assert first.status_code == 201 and second.status_code == 409
    assert "already writing" in second.json()["detail"]
    client.post(f"/api/jobs/{first.json()['id']}/cancel")


@pytest.mark.parametrize(
    ("body", "status"),
    [
        ({"kind": "fly", "task": "peg"}, 422),
        ({"kind": "evaluate", "task": "screw"}, 422),
        ({"kind": "evaluate", "task": "peg", "trials": 0}, 422),
        ({"kind": "evaluate", "task": "peg", "error_mm": -1}, 422),
        ({"kind": "evaluate", "task": "peg", "surprise": 1}, 422),
    ],
)
def test_bad_job_requests_are_refused(api, body, status) -> None:
    client, runner = api
    r = client.post("/api/jobs", json=body)
    assert r.status_code == status and r.json()["detail"]
    assert runner.list() == []


def test_malformed_unknown_and_oversize(api) -> None:
    client, runner = api
    r = client.post("/api/jobs", content=b"{not json", headers={"Content-Type": "application/json"})
    assert r.status_code == 422
    assert client.get("/api/jobs/nope").status_code == 404
    assert client.post("/api/jobs/nope/cancel").status_code == 404
    big = b'{"kind": "evaluate", "task": "peg", "pad": "' + b"x" * 70000 + b'"}'
    assert (
        client.post(
            "/api/jobs", content=big, headers={"Content-Type": "application/json"}
        ).status_code
        == 413
    )
    assert runner.list() == []


def test_token_is_required_when_set(tmp_path) -> None:
    runner = JobRunner(tmp_path)
    with TestClient(create_app(runner, token="s3cret")) as client:
        assert client.post("/api/jobs", json={"kind": "teach", "task": "peg"}).status_code == 401
        assert client.get("/api/jobs").status_code == 200
        assert client.get("/openapi.json").status_code == 200


def _recording(path, session: dict[str, str], n: int = 50) -> bytes:
    """A small finished recording (scalars only) with ``session`` metadata; its bytes."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with McapRecorder(path) as rec:
        for i in range(n):
            rec.log("/scalars", "cm4rasse.Scalars", 0.1 * i, {"timestamp": timestamp(0.1 * i),
                                                              "values": {"i": i}})  # fmt: skip
        rec.metadata("session", session)
    return path.read_bytes()


def test_recordings_are_listed_with_their_state_not_refused(api, tmp_path) -> None:
    client, _ = api
    meta = {"kind": "evaluate", "task": "gear", "method": "base", "outcome": "success"}
    data = _recording(tmp_path / "recordings" / "eval" / "a.mcap", meta)
    _recording(tmp_path / "elsewhere" / "deep" / "b.mcap", {"kind": "live", "task": "peg"})
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    (tmp_path / "junk.mcap").write_bytes(b"no mcap here")
    rows = {r["path"]: r for r in client.get("/api/recordings").json()["recordings"]}
    assert set(rows) == {"recordings/eval/a.mcap", "elsewhere/deep/b.mcap", "cut.mcap", "junk.mcap"}
    a = rows["recordings/eval/a.mcap"]
    assert (a["state"], a["task"], a["method"], a["outcome"]) == ("complete", "gear", "base",
                                                                  "success")  # fmt: skip
    assert a["duration"] == pytest.approx(4.9) and a["messages"] == 50
    assert rows["elsewhere/deep/b.mcap"]["kind"] == "live"
    assert rows["cut.mcap"]["state"] == "truncated" and rows["cut.mcap"]["messages"] > 0
    junk = rows["junk.mcap"]
    assert junk["state"] == "unreadable" and "not an MCAP" in junk["error"]


@pytest.mark.parametrize(
    ("path", "status", "says"),
    [
        ("../outside.mcap", 422, "outside the workspace"),
        ("/etc/passwd", 422, "outside the workspace"),
        ("recordings/eval/a.json", 422, "not an MCAP"),
        ("recordings/missing.mcap", 404, "no recording"),
        ("a\x00.mcap", 422, "not a usable path"),
        ("recordings/eval/a.mcap", 422, "no /state messages"),  # real file, nothing to replay
    ],
)
def test_replay_refuses_what_it_cannot_replay(api, tmp_path, path, status, says) -> None:
    client, _ = api
    _recording(tmp_path / "recordings" / "eval" / "a.mcap", {"task": "peg"})
    (tmp_path / "recordings" / "eval" / "a.json").write_text("{}")
    r = client.post("/api/replay", json={"path": path})
    assert r.status_code == status and says in r.json()["detail"], r.text
    assert client.get("/api/replay").status_code == 404  # nothing opened
    assert client.post("/api/replay", json={"path": "x.mcap", "extra": 1}).status_code == 422
