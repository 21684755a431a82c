"""The REST API: jobs run as real child processes; bad input is refused and changes nothing."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import get_args

import pytest
from conftest import free_port, pin16, spec_on_part, true_marks
from fastapi.testclient import TestClient
from pydantic import TypeAdapter

from perception.dataset.label_set import LabelSet
from policy.method_names import Residual
from policy.residual.methods import METHODS
from recordings import McapRecorder, being_written, timestamp
from server.app import create_app
from server.cli import Run, build_parser
from server.cli_options import parse_model
from server.commands import BUILTIN_SCENES, JobRequest
from server.jobs import REPRODUCE_RENDERED, WRITES, JobRunner, job_command, rendered_set

pytestmark = pytest.mark.slow
#: What the page sends with every request that changes state (the server refuses others).
JSON = {"Content-Type": "application/json"}


@pytest.fixture
def api(tmp_path):
    runner = JobRunner(tmp_path)
    with TestClient(create_app(runner), headers=JSON) as client:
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
    result = f"jobs/{job.id}/result.json"
    assert client.get(f"/api/jobs/{job.id}/files").json()["files"] == [result]
    assert client.get(f"/api/jobs/{job.id}/files/{result}").json()["summary"]["trials"] == 2
    for other in (f"jobs/{job.id}/log.txt", "%2E%2E/%2E%2E/etc/passwd", "nothing", "a%00b"):
        r = client.get(f"/api/jobs/{job.id}/files/{other}")
        assert r.status_code == 404 and "is not a file that job" in r.json()["detail"], other
    assert client.get("/api/jobs/nope/files").status_code == 404


def test_cancel_stops_a_running_job(api) -> None:
    client, runner = api
    job_id = client.post(
        "/api/jobs", json={"kind": "evaluate", "task": "gear", "trials": 500}
    ).json()["id"]
    deadline = time.monotonic() + 120.0  # mid-way: after its first trials
    while client.get(f"/api/jobs/{job_id}").json()["progress"] == 0.0:
        assert time.monotonic() < deadline, "no progress in 120 s"
        time.sleep(0.1)  # polling the job's state with a deadline, not a fixed wait
    assert client.post(f"/api/jobs/{job_id}/cancel").json()["state"] == "cancelled"
    job = runner.wait(job_id, timeout=60)
    assert job.state == "cancelled" and job.returncode != 0 and 0.0 < job.progress < 1.0


def test_a_restarted_server_lists_finished_jobs(api, tmp_path) -> None:
    client, runner = api
    job_id = client.post("/api/jobs", json={"kind": "evaluate", "task": "peg", "trials": 1}).json()[
        "id"
    ]
    runner.wait(job_id, timeout=120)
    again = JobRunner(tmp_path)
    assert again.get(job_id).state == "succeeded" and again.get(job_id).result["trials"] == 1


def test_a_teach_job_teaches_a_part_file_of_the_workspace_by_its_name(api, tmp_path) -> None:
    client, runner = api
    (tmp_path / "parts").mkdir()
    (tmp_path / "parts" / "my-pin.part.json").write_text(json.dumps(pin16()))
    r = client.post("/api/jobs", json={"kind": "teach", "part": "my-pin"})
    assert r.status_code == 201, r.text
    job = runner.wait(r.json()["id"], timeout=120)
    assert job.state == "succeeded", job.error
    assert {"tasks/pin16.json", "tasks/pin16.part.json"} <= set(runner.files(job.id))
    missing = client.post("/api/jobs", json={"kind": "teach", "part": "no-such"})
    assert missing.status_code == 422 and "no-such.part.json" in missing.json()["detail"]


def test_two_jobs_writing_the_same_spec_are_refused(api) -> None:
    client, runner = api
    first = client.post("/api/jobs", json={"kind": "teach", "task": "peg"})
    second = client.post("/api/jobs", json={"kind": "teach", "task": "peg"})
    assert first.status_code == 201 and second.status_code == 409
    assert "already writing" in second.json()["detail"]
    client.post(f"/api/jobs/{first.json()['id']}/cancel")


#: The smallest request of every job kind.
MINIMAL = {
    "evaluate": {
        "task": "peg",
        "method": "ours",
        "policy": "run",
        "cell": "classroom",
        "record": True,
        "record_images": True,
        "pose_source": "detector",
        "detector": "d-global",
        "calibration": "d",
        "attention_detector": "d-attention",
        "scene": "mine",
        "spec": "taught",
    },
    "collect": {
        "task": "peg",
        "points": 3,
        "poses": 2,
        "scene": "clean",
        "record": False,
        "spec": "taught",
    },
    "reproduce": {"task": "gear", "budget": "quick"},
    "teach": {"task": "gear"},
    "train_policy": {"task": "peg", "method": "b4", "fresh": True},
    "label_simulated": {"dataset": "d", "k": 4},
    "calibrate": {"dataset": "d"},
    "autolabel": {"dataset": "d", "val_fraction": 0.25},
    "pretrain_detector": {"view": "global", "samples": 20, "boards": 2},
    "train_detector": {"dataset": "d", "view": "attention", "init": "pretrained-attention"},
    "eval_detector": {"dataset": "d", "model": "d-attention"},
    "train_classifier": {"dataset": "d", "epochs": 2},
}


def test_the_api_knows_every_residual_method_scene_and_rendered_set() -> None:
    from perception.workflow.detector_runs import synthetic_name
    from perception.workflow.pretraining_set import SyntheticConfig
    from policy.experiments.reproduce import BUDGETS
    from policy.task.scene_file import BUILTIN_DIR

    assert get_args(Residual) == tuple(METHODS)
    assert set(BUILTIN_SCENES) == {p.stem for p in BUILTIN_DIR.glob("*.json")}
    assert rendered_set(9, 3, 0) == synthetic_name(SyntheticConfig(9, 3, seed=0))
    assert set(REPRODUCE_RENDERED) == set(BUDGETS)
    for name, budget in BUDGETS.items():  # as pretrain_detectors renders it
        assert REPRODUCE_RENDERED[name] == (budget.synthetic, min(4, budget.synthetic))


@pytest.mark.parametrize("budget", ["quick", "hour", "full"])
def test_the_reproduce_job_reserves_what_reproduce_names(budget, tmp_path) -> None:
    from policy.experiments.reproduce import VIEWS, Names

    n = Names("gear", budget)
    request = TypeAdapter(JobRequest).validate_python(
        {"kind": "reproduce", "task": "gear", "budget": budget}
    )
    _, writes = job_command(request, tmp_path, tmp_path / "jobs" / "j")
    named = {
        tmp_path / "datasets" / n.dataset,
        tmp_path / "policies" / n.policy,
        tmp_path / "reports" / n.report,
        tmp_path / "recordings" / f"collect_{n.dataset}.mcap",
        *(tmp_path / "models" / m for v in VIEWS for m in (n.pretrained(v), n.detector(v))),
        tmp_path / "models" / n.classifier,
    }
    assert named <= writes and len(writes - named) == 1  # and the rendered set


@pytest.mark.parametrize("kind", sorted(WRITES))
def test_every_job_kind_is_a_command_line_the_cli_takes(kind, tmp_path) -> None:
    """The job's command line parses back into the same request, and its names into the
    workspace paths the command will use."""
    request = TypeAdapter(JobRequest).validate_python({"kind": kind, **MINIMAL[kind]})
    command, writes = job_command(request, tmp_path, tmp_path / "jobs" / "j")
    args = build_parser().parse_args(["--home", str(tmp_path), *command])
    assert args.cm_model is type(request) and not args.cm_alias and args.json
    parsed = parse_model(args.cm_model, args)
    assert parsed.model_dump() == request.model_dump()
    run = Run(tmp_path)
    if kind == "evaluate":  # names in the workspace become its paths
        assert (args.out, args.record_dir) == (
            tmp_path / "jobs/j/result.json",
            tmp_path / "recordings/j",
        )
        paths = {f: run.path(parsed, f) for f in ("policy", "detector", "attention_detector")}
        assert paths == {
            "policy": str(tmp_path / "policies/run"),
            "detector": str(tmp_path / "models/d-global"),
            "attention_detector": str(tmp_path / "models/d-attention"),
        }
        assert run.path(parsed, "calibration") == str(tmp_path / "datasets/d/calibration.json")
        assert run.path(parsed, "scene") == str(tmp_path / "scenes/mine.json")
    if kind in ("evaluate", "collect"):  # a spec the teaching panel saved, by its name
        assert run.path(parsed, "spec") == str(tmp_path / "tasks/taught.json")
    if kind == "collect":  # a built-in scene by name
        assert run.path(parsed, "scene") == "clean"
        assert writes == {tmp_path / "datasets/peg_embodied_3x2_s0"}  # not recorded
    assert writes and all(tmp_path in w.parents for w in writes)


@pytest.fixture
def idle(tmp_path):
    """An API whose jobs run a stand-in that only waits (to hold its outputs)."""
    sleeper = (sys.executable, "-c", "import time; time.sleep(60)")
    runner = JobRunner(tmp_path, program=sleeper)
    with TestClient(create_app(runner), headers=JSON) as client:
        yield client
    runner.shutdown()


@pytest.mark.parametrize(
    ("first", "second", "refused"),
    [
        ({"kind": "train_policy", "task": "peg"}, {"kind": "train_policy", "task": "peg"}, True),
        (
            {"kind": "train_policy", "task": "peg"},
            {"kind": "train_policy", "task": "peg", "name": "peg_ours_s0"},
            True,
        ),
        (
            {"kind": "train_policy", "task": "peg"},
            {"kind": "train_policy", "task": "peg", "seed": 1},
            False,
        ),
        ({"kind": "label_simulated", "dataset": "d"}, {"kind": "calibrate", "dataset": "d"}, True),
        ({"kind": "autolabel", "dataset": "d"}, {"kind": "calibrate", "dataset": "e"}, False),
        (
            {"kind": "train_detector", "dataset": "d", "view": "global"},
            {
                "kind": "train_detector",
                "dataset": "e",
                "view": "global",
                "name": "d-global-scratch",
            },
            True,
        ),
        (
            {"kind": "pretrain_detector", "view": "global"},
            {"kind": "pretrain_detector", "view": "attention"},
            True,
        ),  # one rendered set
        (
            {"kind": "pretrain_detector", "view": "global"},
            {"kind": "pretrain_detector", "view": "attention", "seed": 1},
            False,
        ),
        (
            {"kind": "eval_detector", "dataset": "d", "model": "m"},
            {"kind": "eval_detector", "dataset": "d", "model": "m"},
            False,
        ),
        (
            {"kind": "collect", "task": "peg", "points": 3, "poses": 2},
            {
                "kind": "collect",
                "task": "gear",
                "points": 1,
                "poses": 1,
                "dataset": "peg_embodied_3x2_s0",
            },
            True,
        ),
        (
            {"kind": "collect", "task": "peg", "points": 3, "poses": 2, "dataset": "d"},
            {"kind": "label_simulated", "dataset": "d"},
            True,
        ),
        (
            {"kind": "collect", "task": "peg", "points": 3, "poses": 2},
            {"kind": "collect", "task": "peg", "points": 3, "poses": 2, "seed": 1},
            False,
        ),
        (
            {"kind": "reproduce", "task": "peg"},
            {"kind": "reproduce", "task": "gear"},
            True,
        ),  # the pre-trained detectors are shared
        (
            {"kind": "reproduce", "task": "peg", "budget": "quick"},
            {"kind": "pretrain_detector", "view": "global", "samples": 24, "boards": 4},
            True,
        ),
        (
            {"kind": "reproduce", "task": "peg"},
            {"kind": "train_policy", "task": "peg", "name": "repro-full-peg-ours"},
            True,
        ),
        (
            {"kind": "reproduce", "task": "peg"},
            {"kind": "calibrate", "dataset": "repro-full-gear"},
            False,
        ),
        (
            {"kind": "reproduce", "task": "peg", "budget": "quick"},
            {"kind": "reproduce", "task": "peg", "budget": "hour"},
            False,
        ),  # side by side
    ],
)
def test_jobs_that_write_the_same_output_are_refused(idle, first, second, refused) -> None:
    assert idle.post("/api/jobs", json=first).status_code == 201
    r = idle.post("/api/jobs", json=second)
    assert r.status_code == (409 if refused else 201), r.text
    if refused:
        assert "is already writing" in r.json()["detail"]
    assert len(idle.get("/api/jobs").json()["jobs"]) == (1 if refused else 2)


def test_a_taught_task_is_listed_and_can_be_named_by_a_run(idle, tmp_path) -> None:
    from workcell.parts import builtin_part

    key = spec_on_part(builtin_part("key"))
    key.save(tmp_path / "tasks" / "key.json")
    (tmp_path / "tasks" / "broken.json").write_text("{")
    tasks = {t["name"]: t for t in idle.get("/api/tasks").json()["tasks"]}
    assert tasks["peg"]["builtin"] and tasks["gear"]["kind"] == "gear"
    assert tasks["key"] == {
        "name": "key",
        "builtin": False,
        "kind": "peg",
        "part": "key",
        "error": None,
    }
    assert "not valid JSON" in tasks["broken"]["error"]
    assert "key.part" not in tasks  # a part file beside a spec is no task
    r = idle.post("/api/jobs", json={"kind": "evaluate", "task": "key"})
    assert r.status_code == 201, r.text
    r = idle.post("/api/jobs", json={"kind": "collect", "task": "nothing", "points": 2, "poses": 1})
    assert r.status_code == 422 and "no task 'nothing'" in r.json()["detail"]


@pytest.mark.parametrize(
    ("body", "says"),
    [
        ({"kind": "fly", "task": "peg"}, "kind"),
        ({"kind": "evaluate", "task": "screw"}, "task"),
        ({"kind": "evaluate", "task": "peg", "trials": 0}, "trials"),
        ({"kind": "evaluate", "task": "peg", "error_mm": -1}, "error_mm"),
        ({"kind": "evaluate", "task": "peg", "surprise": 1}, "surprise"),
        ({"kind": "train_policy", "task": "peg", "method": "sac"}, "method"),
        ({"kind": "train_policy", "task": "peg", "episodes": 0}, "episodes"),
        ({"kind": "train_policy", "task": "peg", "name": "../escape"}, "name"),
        ({"kind": "train_policy", "task": "peg", "threads": 99}, "threads"),
        ({"kind": "label_simulated", "dataset": "d", "k": 1}, "k"),
        ({"kind": "label_simulated", "dataset": "d", "sigma": -2}, "sigma"),
        ({"kind": "calibrate"}, "dataset"),
        ({"kind": "calibrate", "dataset": "a/b"}, "dataset"),
        ({"kind": "calibrate", "dataset": "d", "refine_attention": "m"}, "needs refine_global"),
        ({"kind": "autolabel", "dataset": ".hidden"}, "dataset"),
        ({"kind": "autolabel", "dataset": "d", "val_fraction": 1.0}, "val_fraction"),
        ({"kind": "pretrain_detector", "view": "side"}, "view"),
        ({"kind": "pretrain_detector", "view": "global", "samples": 4, "boards": 5}, "boards"),
        ({"kind": "train_detector", "dataset": "d", "view": "global", "lr": 0}, "lr"),
        ({"kind": "train_detector", "dataset": "d", "view": "global", "epochs": "many"}, "epochs"),
        ({"kind": "eval_detector", "dataset": "d", "model": "m", "split": "test"}, "split"),
        ({"kind": "eval_detector", "dataset": "d"}, "model"),
        (
            {"kind": "evaluate", "task": "peg", "pose_source": "detector", "detector": "m"},
            "calibration",
        ),
        ({"kind": "evaluate", "task": "peg", "detector": "m", "calibration": "d"}, "'oracle'"),
        ({"kind": "evaluate", "task": "peg", "method": "ours"}, "need a policy"),
        ({"kind": "evaluate", "task": "peg", "policy": "m"}, "need a policy, the others none"),
        ({"kind": "evaluate", "task": "peg", "method": "b2"}, "b2 needs its classifier"),
        ({"kind": "evaluate", "task": "peg", "method": "b2", "classifier": "c"}, "taught pose"),
        ({"kind": "evaluate", "task": "peg", "record_dir": "/tmp/x"}, "record_dir"),
        ({"kind": "evaluate", "task": "peg", "pose_source": "camera"}, "pose_source"),
        ({"kind": "evaluate", "task": "peg", "detector": "../m"}, "detector"),
        ({"kind": "evaluate", "task": "peg", "attention_detector": "/abs"}, "attention_detector"),
        ({"kind": "evaluate", "task": "peg", "scene": "a/b"}, "scene"),
        ({"kind": "collect", "task": "peg", "points": 0, "poses": 2}, "points"),
        ({"kind": "collect", "task": "peg", "points": 3}, "poses"),
        ({"kind": "collect", "task": "peg", "points": 3, "poses": 2, "dataset": "../x"}, "dataset"),
        ({"kind": "collect", "task": "peg", "points": 3, "poses": 2, "scene": ".."}, "scene"),
        ({"kind": "reproduce", "task": "screw"}, "task"),
        ({"kind": "reproduce", "task": "peg", "budget": "maybe"}, "budget"),
        ({"kind": "reproduce", "task": "peg", "methods": ["ours", "b4"]}, "methods"),
        ({"kind": "reproduce", "task": "peg", "methods": []}, "methods"),
        ({"kind": "reproduce", "task": "peg", "methods": "ours"}, "methods"),
        ({"kind": "reproduce", "task": "peg", "methods": ["ours", "ours"]}, "named twice"),
        ({"kind": "teach", "task": "peg", "part": "p"}, "one of them"),
        ({"kind": "teach", "part": "../p"}, "part"),
    ],
)
def test_bad_job_requests_are_refused(api, tmp_path, body, says) -> None:
    client, runner = api
    r = client.post("/api/jobs", json=body)
    assert r.status_code == 422 and says in str(r.json()["detail"]), r.text
    assert runner.list() == [] and [p.name for p in tmp_path.iterdir()] == ["jobs"]


def _run(client, runner, body: dict, timeout: float = 180) -> dict:
    r = client.post("/api/jobs", json=body)
    assert r.status_code == 201, r.text
    job = runner.wait(r.json()["id"], timeout=timeout)
    assert job.state == "succeeded", runner.log(job.id)
    return client.get(f"/api/jobs/{job.id}").json()


def test_dataset_and_detector_jobs_run_with_progress_and_results(
    api, tmp_path, staged_dataset
) -> None:
    client, runner = api
    staged_dataset(tmp_path)
    labelled = _run(client, runner, {"kind": "label_simulated", "dataset": "d", "k": 4})
    assert len(labelled["result"]["images"]["eye_in_hand"]) == 4
    std = _run(client, runner, {"kind": "calibrate", "dataset": "d"})["result"]["std"]
    assert std["all"]["cTr_px"] < 5.0
    counts = _run(client, runner, {"kind": "autolabel", "dataset": "d"})["result"]["images"]
    assert counts == {"train": 10, "val": 2}
    body = {
        "kind": "train_detector",
        "dataset": "d",
        "view": "attention",
        "epochs": 2,
        "width": 4,
        "batch_size": 4,
    }
    trained = _run(client, runner, body)
    assert trained["progress"] == 1.0 and trained["result"]["epochs"] == 2
    assert '"progress": 0.5' in client.get(f"/api/jobs/{trained['id']}/log").text
    assert Path(trained["result"]["model"]) == tmp_path / "models/d-attention-scratch/model.pt"
    assert trained["outputs"] == ["models/d-attention-scratch"]
    body = {"kind": "eval_detector", "dataset": "d", "model": "d-attention-scratch"}
    figures = _run(client, runner, body)["result"]
    assert figures["view"] == "attention" and 0.0 <= figures["mAP50_95"] <= 1.0
    _run(
        client,
        runner,
        {
            "kind": "train_detector",
            "dataset": "d",
            "view": "global",
            "epochs": 1,
            "width": 4,
            "batch_size": 4,
        },
    )
    refit = {
        "kind": "calibrate",
        "dataset": "d",
        "refine_global": "d-global-scratch",
        "refine_attention": "d-attention-scratch",
    }
    refined = client.post("/api/jobs", json=refit).json()["id"]
    job = runner.wait(refined, timeout=180)
    log = runner.log(job.id)  # a refit reports image by image
    assert '"progress": 0.5' in log and '"total": 24' in log, log
    # A 1-epoch detector may find too little to refit from: then the job fails saying so.
    assert job.state == "succeeded" or "cannot" in log or "too few" in log, log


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


def test_an_oversize_chunked_body_is_refused_while_read(api) -> None:
    """No Content-Length to check up front: the limit holds as the body streams in."""
    client, runner = api

    def chunks():
        yield b'{"kind": "evaluate", "task": "peg", "pad": "'
        for _ in range(20):
            yield b"x" * 4096
        yield b'"}'

    r = client.post("/api/jobs", content=chunks(), headers={"Content-Type": "application/json"})
    assert r.status_code == 413 and "over" in r.json()["detail"]
    assert runner.list() == []


def test_token_is_required_when_set(tmp_path) -> None:
    runner = JobRunner(tmp_path)
    with TestClient(create_app(runner, token="s3cret"), headers=JSON) as client:
        assert client.post("/api/jobs", json={"kind": "teach", "task": "peg"}).status_code == 401
        marks = {"roi": {"occluded": True}}
        assert client.put("/api/datasets/d/labels/a.png", json=marks).status_code == 401
        assert client.post("/api/datasets/d/calibrate").status_code == 401
        for read in ("/api/jobs", "/api/recordings", "/api/datasets", "/api/replay"):
            assert client.get(read).status_code == 401, read  # reads too
        for public in ("/api/health", "/api/config", "/openapi.json", "/", "/label.html"):
            assert client.get(public).status_code == 200, public
        wrong, right = {"X-Cm4rasse-Token": "s3cre"}, {"X-Cm4rasse-Token": "s3cret"}
        assert client.post("/api/datasets/d/calibrate", headers=wrong).status_code == 401
        # The right token gets past the check to the route itself (no dataset "d": 404).
        r = client.post("/api/datasets/d/calibrate", headers=right)
        assert r.status_code == 404 and "d" in r.json()["detail"]
        assert client.get("/api/jobs", headers=right).status_code == 200
        assert client.get("/api/jobs?token=s3cret").status_code == 200


def test_a_page_load_with_the_token_sets_a_session_cookie_of_this_run(tmp_path) -> None:
    runner = JobRunner(tmp_path)
    with TestClient(create_app(runner, token="s3cret"), headers=JSON) as client:
        assert "set-cookie" not in client.get("/?token=wrong").headers
        cookie = client.get("/?token=s3cret").headers["set-cookie"]
        assert all(a in cookie for a in ("HttpOnly", "SameSite=Strict", "Path=/"))
        assert "max-age" not in cookie.lower() and "expires" not in cookie.lower()
        value = client.cookies["cm4rasse_token"]
        assert "s3cret" not in value
        assert client.get("/api/jobs").status_code == 200  # the cookie alone lets it in
    with TestClient(create_app(runner, token="s3cret"), headers=JSON) as restarted:
        restarted.cookies.set("cm4rasse_token", value)
        assert restarted.get("/api/jobs").status_code == 401  # void once the run ends
        again = restarted.get("/label.html?token=s3cret").headers["set-cookie"]
        assert again.startswith("cm4rasse_token=") and value not in again


def test_the_3d_views_are_relayed_behind_the_token(tmp_path) -> None:
    import viser
    from starlette.websockets import WebSocketDisconnect

    live = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    protocol = [f"viser-v{viser.__version__}"]
    app = create_app(JobRunner(tmp_path), token="s3cret", viser_port=live.get_port())
    try:
        with TestClient(app) as client:
            # No token: accepted, then closed with 1008 (not an HTTP refusal).
            with client.websocket_connect("/viser/live", subprotocols=protocol) as ws:
                assert ws.accepted_subprotocol == protocol[0]
                with pytest.raises(WebSocketDisconnect) as refused:
                    ws.receive_bytes()
            assert refused.value.code == 1008
            assert client.get("/viser/live/").status_code == 401
            assert client.get("/viser/live/?token=wrong").status_code == 401
            assert client.get("/viser/live/?token=%C3%A9").status_code == 401  # not a 500
            r = client.get("/viser/live/?token=s3cret")
            assert r.status_code == 200 and "<title>Viser</title>" in r.text
            assert "s3cret" not in client.cookies["cm4rasse_token"]  # a digest of it
            with client.websocket_connect("/viser/live", subprotocols=protocol) as ws:
                assert ws.accepted_subprotocol == protocol[0]  # the cookie let it in
                assert len(ws.receive_bytes()) > 0  # viser's first message, relayed
            elsewhere = {"origin": "http://127.0.0.1:9999"}  # a page of another origin
            with pytest.raises(WebSocketDisconnect) as refused:  # refused before accepting
                with client.websocket_connect("/viser/live", protocol, headers=elsewhere):
                    pass
            assert refused.value.code == 1008
            assert client.get("/viser/live").status_code == 200  # the websocket's URL too
            assert client.get("/viser/replay/").status_code == 404  # no replay open
    finally:
        live.stop()


def _recording(path, session: dict[str, str], n: int = 50) -> bytes:
    """A small finished recording (scalars only) with ``session`` metadata; its bytes."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with McapRecorder(path) as rec:
        for i in range(n):
            rec.log(
                "/scalars",
                "cm4rasse.Scalars",
                0.1 * i,
                {"timestamp": timestamp(0.1 * i), "values": {"i": i}},
            )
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
    assert (a["state"], a["task"], a["method"], a["outcome"]) == (
        "complete",
        "gear",
        "base",
        "success",
    )
    assert a["duration"] == pytest.approx(4.9) and a["messages"] == 50
    assert rows["elsewhere/deep/b.mcap"]["kind"] == "live"
    assert rows["cut.mcap"]["state"] == "truncated" and rows["cut.mcap"]["messages"] > 0
    junk = rows["junk.mcap"]
    assert junk["state"] == "unreadable" and "not an MCAP" in junk["error"]


def _listed(client) -> set[str]:
    return {r["path"] for r in client.get("/api/recordings").json()["recordings"]}


def test_a_recording_is_deleted_unless_it_is_still_written(idle, tmp_path) -> None:
    """A finished file goes (204), and a crash's unfinished one; a link, as a link; one a
    writer holds open, or a running job writes, stays (409); paths that name no recording, or
    a link from outside the workspace, are refused."""
    client, rec = idle, tmp_path / "recordings"
    data = _recording(rec / "old" / "done.mcap", {"kind": "evaluate"})
    (rec / "old" / "cut.mcap").write_bytes(data[: len(data) // 2])
    (tmp_path / "link.mcap").symlink_to(rec / "old" / "done.mcap")
    outside = tmp_path.parent / f"{tmp_path.name}-outside.mcap"  # a link from outside, leading in
    outside.symlink_to(rec / "old" / "done.mcap")
    r = client.delete(f"/api/recordings/..%2F{outside.name}")
    assert r.status_code == 422 and outside.is_symlink()
    outside.unlink()
    assert client.delete("/api/recordings/link.mcap").status_code == 204
    assert (rec / "old" / "done.mcap").is_file() and not (tmp_path / "link.mcap").exists()
    with McapRecorder(rec / "live.mcap") as live:  # open, as the live session's is
        live.log("/scalars", "cm4rasse.Scalars", 0.0, {"timestamp": timestamp(0.0), "values": {}})
        deadline = time.monotonic() + 30
        while not being_written(rec / "live.mcap"):  # once its writer process has it
            assert time.monotonic() < deadline, "the writer process never opened the file"
            time.sleep(0.01)  # polling the file's lock with a deadline
        r = client.delete("/api/recordings/recordings/live.mcap")
        assert r.status_code == 409 and "still being written" in r.json()["detail"]
    assert client.delete("/api/recordings/recordings/live.mcap").status_code == 204  # closed
    assert client.delete("/api/recordings/recordings/old/cut.mcap").status_code == 204  # a crash's
    assert client.delete("/api/recordings/recordings/old/done.mcap").status_code == 204
    assert _listed(client) == set()
    job = client.post("/api/jobs", json={"kind": "evaluate", "task": "peg", "record": True})
    written = rec / job.json()["id"] / "t.mcap"
    _recording(written, {"kind": "evaluate"})
    r = client.delete(f"/api/recordings/recordings/{job.json()['id']}/t.mcap")
    assert r.status_code == 409 and "already writing" in r.json()["detail"] and written.is_file()
    for path, status in (("..%2Fx.mcap", 422), ("recordings/none.mcap", 404), ("a.json", 422)):
        assert client.delete(f"/api/recordings/{path}").status_code == status, path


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
    assert client.delete("/api/replay").status_code == 204  # closing none is no error
    assert client.post("/api/replay", json={"path": "x.mcap", "extra": 1}).status_code == 422


# ---------------------------------------------------------------------- labelling
@pytest.fixture
def labelling(api, tmp_path, staged_dataset):
    """The API over a workspace holding the small staged dataset ``d``; its images to label."""
    client, _ = api
    root = staged_dataset(tmp_path)
    images = client.get("/api/datasets/d/to-label", params={"k": 4}).json()["images"]
    return client, root, images


def _put(client, image_id: str, marks: dict, what: str = "labels"):
    return client.put(f"/api/datasets/d/{what}/{image_id}", json=marks)


def test_labels_are_saved_per_image_finished_or_not(labelling) -> None:
    client, root, images = labelling
    from perception.calibration.calibration_file import choose_images
    from perception.dataset.directory import Dataset

    chosen = choose_images(Dataset.load(root), 4)
    assert [i["id"] for i in images] == chosen["eye_to_hand"] + chosen["eye_in_hand"]
    (listed,) = client.get("/api/datasets").json()["datasets"]
    assert (listed["name"], listed["samples"], listed["labelled"], listed["calibrated"]) == (
        "d",
        12,
        0,
        False,
    )
    eth, eih = images[0]["id"], images[4]["id"]
    png = client.get(f"/api/datasets/d/images/{eth}")
    assert png.headers["content-type"] == "image/png" and png.content == (root / eth).read_bytes()

    marks = true_marks(root, eth)
    first = {"points": {"board_origin": marks["points"]["board_origin"]}}
    assert _put(client, eth, first).json() == {"id": eth, "finished": False}
    state = client.get("/api/datasets/d/labels").json()
    assert state["images"] == {} and state["drafts"][eth]["points"] == first["points"]
    assert _put(client, eth, marks).json()["finished"]
    assert _put(client, eih, true_marks(root, eih)).json()["finished"]
    state = client.get("/api/datasets/d/labels").json()
    assert set(state["images"]) == {eth, eih} and state["drafts"] == {}
    labels = LabelSet.load(root / "labels/manual.json")
    assert labels.annotator == "human" and labels.images[eth].size == (640, 480)
    assert client.delete(f"/api/datasets/d/labels/{eth}").status_code == 204
    assert set(LabelSet.load(root / "labels/manual.json").images) == {eih}


def test_label_calibrate_review_and_export(labelling, api) -> None:
    client, root, images = labelling
    for i in images:
        assert _put(client, i["id"], true_marks(root, i["id"])).status_code == 200
    cal = client.post("/api/datasets/d/calibrate")
    assert cal.status_code == 200, cal.text
    std = cal.json()["std"]
    assert set(std) == {"manual", "all"} and std["manual"]["cTr_px"] < 1.0
    assert std["all"]["cTr_px"] < 3.0 and std["all"]["J_px"] < 3.0
    assert client.get("/api/datasets/d/calibration").json()["std"] == std
    auto = client.get("/api/datasets/d/autolabels").json()
    assert len(auto["images"]) == 24 and auto["classes"]["eye_in_hand"] == ["roi"]
    by_id = {a["id"]: a for a in auto["images"]}
    rejected, corrected = "eye_to_hand/000003.png", "eye_in_hand/000005.png"
    assert len(by_id[rejected]["boxes"]) == 3
    assert client.put(f"/api/datasets/d/rejected/{rejected}").status_code == 204
    box = {"roi": {"top_left": [10, 20], "bottom_right": [110, 120]}}
    assert _put(client, corrected, box, "corrections").status_code == 200
    auto = {a["id"]: a for a in client.get("/api/datasets/d/autolabels").json()["images"]}
    assert auto[rejected]["rejected"] and auto[corrected]["boxes"] == [[0, 10, 20, 110, 120]]
    _run(client, api[1], {"kind": "autolabel", "dataset": "d", "val_fraction": 0.0})
    coco = json.loads((root / "export/global/coco/train.json").read_text())
    assert len(coco["images"]) == 11 and rejected not in {i["file_name"] for i in coco["images"]}
    coco = json.loads((root / "export/attention/coco/train.json").read_text())
    (image,) = [i for i in coco["images"] if i["file_name"] == corrected]
    (ann,) = [a for a in coco["annotations"] if a["image_id"] == image["id"]]
    assert ann["bbox"] == [10, 20, 100, 100]
    assert client.delete(f"/api/datasets/d/rejected/{rejected}").status_code == 204
    assert not client.get("/api/datasets/d/autolabels").json()["images"][3]["rejected"]


OUTSIDE = {"points": {"board_origin": {"uv": [700.0, 10.0]}}}


@pytest.mark.parametrize(
    ("method", "url", "body", "status", "says"),
    [
        ("put", "labels/{eth}", OUTSIDE, 422, "lies outside the 640×480 image"),
        (
            "put",
            "labels/{eth}",
            {"points": {"board_origin": {"uv": [1, 2], "occluded": True}}},
            422,
            "a point is",
        ),
        ("put", "labels/{eth}", {"points": {"handle": {"uv": [1, 2]}}}, 422, "handle"),
        ("put", "labels/{eth}", {"points": {"feature_1": {"uv": [1, "x"]}}}, 422, "uv"),
        ("put", "labels/{eth}", {"roi": {"occluded": True}}, 422, "with 'points' alone"),
        (
            "put",
            "labels/{eih}",
            {"roi": {"top_left": [90, 90], "bottom_right": [10, 10]}},
            422,
            "above and left of bottom_right",
        ),
        ("put", "labels/{eih}", {"roi": {"top_left": [9, 9]}}, 422, "an ROI is"),
        ("put", "labels/{eih}", {}, 422, "with 'roi' alone"),
        ("put", "labels/eye_to_hand/999999.png", OUTSIDE, 404, "no image"),
        ("put", "labels/eye_to_hand%2F..%2Fdataset.json", OUTSIDE, 404, "no image"),
        (
            "put",
            "corrections/{eth}",
            {"points": {"board_origin": {"uv": [5, 5]}}},
            422,
            "marks every named point",
        ),
        ("get", "images/eye_to_hand%2F..%2Fdataset.json", None, 404, "no image"),
        ("get", "to-label?k=1", None, 422, "k"),
        ("post", "calibrate", None, 422, "0 labels cannot fix 3 unknowns"),
        ("get", "autolabels", None, 422, "run cm4rasse dataset calibrate first"),
        ("get", "calibration", None, 422, "run cm4rasse dataset calibrate first"),
        ("put", "rejected/nope.png", None, 404, "no image"),
    ],
)
def test_bad_labelling_requests_are_refused_and_change_nothing(
    labelling, method, url, body, status, says
) -> None:
    client, root, images = labelling
    eth, eih = images[0]["id"], images[4]["id"]
    _put(client, eih, true_marks(root, eih))
    before = {p: p.read_bytes() for p in root.rglob("*") if p.is_file()}
    kwargs = {} if body is None else {"json": body}
    r = client.request(method, f"/api/datasets/d/{url.format(eth=eth, eih=eih)}", **kwargs)
    assert r.status_code == status and says in str(r.json()["detail"]), r.text
    assert {p: p.read_bytes() for p in root.rglob("*") if p.is_file()} == before


def test_unknown_or_unnamed_datasets_malformed_json_and_images_outside(labelling) -> None:
    client, root, images = labelling
    assert client.get("/api/datasets/none/labels").status_code == 404
    assert client.get("/api/datasets/.hidden/labels").status_code == 422
    r = client.put(
        f"/api/datasets/d/labels/{images[0]['id']}",
        content=b"{no json",
        headers={"Content-Type": "application/json"},
    )
    assert r.status_code == 422 and not (root / "labels").exists()
    manifest = json.loads((root / "dataset.json").read_text())
    manifest["samples"][0]["images"]["eye_to_hand"] = "../../../../../../etc/hostname"
    (root / "dataset.json").write_text(json.dumps(manifest))
    r = client.get("/api/datasets/d/images/../../../../../../etc/hostname")
    assert r.status_code == 404
    r = client.get("/api/datasets/d/images/" + "%2E%2E%2F" * 6 + "etc/hostname")
    assert r.status_code == 404 and "not a file inside the workspace" in r.json()["detail"]


def test_labels_are_refused_while_a_job_writes_the_dataset(idle, tmp_path, staged_dataset):
    root = staged_dataset(tmp_path)
    assert (
        idle.post("/api/jobs", json={"kind": "label_simulated", "dataset": "d"}).status_code == 201
    )
    eth = "eye_to_hand/000000.png"
    r = idle.put(f"/api/datasets/d/labels/{eth}", json=true_marks(root, eth))
    assert r.status_code == 409 and "is already writing" in r.json()["detail"]
    assert idle.post("/api/datasets/d/calibrate").status_code == 409
    assert not (root / "labels").exists()
