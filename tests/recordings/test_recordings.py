"""Recordings: a real trial written to MCAP reads back exactly; files validate against their
schemas; a writer killed with SIGKILL loses at most the last second."""

from __future__ import annotations

import base64
import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import cv2
import mujoco
import numpy as np
import orjson
import pytest
from conftest import validate_mcap
from mcap.reader import make_reader

from policy.skills.coarse_planner import PlannerConfig
from policy.skills.deployment import NoResidual, OraclePose, SafetyLimits, TrialContext, deploy
from policy.skills.event_log import event_logger
from policy.task.task_spec import load_builtin
from recordings import (
    SCHEMAS,
    Info,
    McapRecorder,
    MemoryRecorder,
    RecordingError,
    being_written,
    info,
    iter_messages,
    timestamp,
)
from recordings.reader import Reading, _read_on
from recordings.recorder import SEND_INTERVAL
from workcell.recording.telemetry import CellTelemetry
from workcell.scene import BoardMode, SceneConfig
from workcell.task_geometry import TaskKind
from workcell.workcell import Workcell, WorkcellConfig


@pytest.fixture(scope="module")
def recorded_trial(tmp_path_factory):
    """One real deployment trial recorded twice: to MCAP and to memory."""
    path = tmp_path_factory.mktemp("rec") / "trial.mcap"
    memory = MemoryRecorder()
    cfg = WorkcellConfig(scene=SceneConfig(task=TaskKind.PEG, board_mode=BoardMode.FREE))
    with Workcell(cfg) as cell, McapRecorder(path) as rec:
        cell.reset((0.47, 0.03, 0.2))
        for r in (rec, memory):
            cell.observers.append(CellTelemetry(r, every=4, images=True))
        spec = load_builtin(TaskKind.PEG)
        ctx = TrialContext(cell, spec, OraclePose(), NoResidual(), PlannerConfig(), SafetyLimits())
        result = deploy(ctx, subscribers=[event_logger(rec), event_logger(memory)])
        rec.metadata("session", {"task": "peg", "method": "base", "outcome": str(result.outcome)})
    return path, memory, result


@pytest.mark.slow
def test_recording_reads_back_what_was_logged(recorded_trial) -> None:
    path, memory, result = recorded_trial
    assert str(result.outcome) == "success"
    entries = list(iter_messages(path))
    assert len(entries) == len(memory.messages)
    for e, (topic, schema, t, msg) in zip(entries, memory.messages, strict=True):
        assert (e.topic, e.schema) == (topic, schema) and e.time == pytest.approx(t, abs=1e-9)
        assert e.message == json.loads(orjson.dumps(msg, option=orjson.OPT_SERIALIZE_NUMPY))
    by_topic = {}
    for e in entries:
        by_topic.setdefault(e.topic, []).append(e.time)
    for topic, times in by_topic.items():
        assert all(b >= a for a, b in zip(times, times[1:], strict=False)), topic
    counts = info(path).counts
    assert counts["/state"] == counts["/tf"] == counts["/wrench"] > 100
    assert counts["/camera/eye_in_hand"] == counts["/camera/eye_to_hand"] > 10
    assert counts["/tf/board_estimate"] == 1
    assert info(path).metadata["session"]["outcome"] == "success"
    nodes = [
        e.message["node"] for e in entries if e.topic == "/skill" and e.message["kind"] == "enter"
    ]
    assert nodes == ["n1_global_perception", "n2_plan", "n3_contact_free", "n4_contact_rich"]


@pytest.mark.slow
def test_decoded_images_and_poses_equal_the_cell(recorded_trial) -> None:
    path, _, _ = recorded_trial
    img = next(e for e in iter_messages(path, {"/camera/eye_to_hand"}))
    rgb = cv2.imdecode(
        np.frombuffer(base64.b64decode(img.message["data"]), np.uint8), cv2.IMREAD_COLOR
    )
    assert rgb.shape == (480, 640, 3)
    state = next(e for e in iter_messages(path, {"/state"}))
    tf = next(e for e in iter_messages(path, {"/tf"}))
    (tcp,) = [x for x in tf.message["transforms"] if x["child_frame_id"] == "tcp"]
    # Replaying the recorded qpos through the model gives the recorded TCP pose.
    cell = Workcell(WorkcellConfig(scene=SceneConfig(task=TaskKind.PEG, board_mode=BoardMode.FREE)))
    cell.data.qpos[:] = state.message["qpos"]
    mujoco.mj_kinematics(cell.model, cell.data)
    tr = tcp["translation"]
    np.testing.assert_allclose(cell.tcp_pose().p, [tr["x"], tr["y"], tr["z"]], atol=1e-6)
    cell.close()


@pytest.mark.slow
def test_file_validates_with_summary_and_schemas(recorded_trial) -> None:
    path, _, _ = recorded_trial
    assert validate_mcap(path)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert {s.name for s in summary.schemas.values()} <= set(SCHEMAS)


WRITER = textwrap.dedent(
    """
    import sys, time
    from recordings import McapRecorder, timestamp
    rec = McapRecorder(sys.argv[1], flush_interval=1.0)
    t0 = time.monotonic()
    i = 0
    while True:
        t = time.monotonic() - t0
        rec.log("/scalars", "cm4rasse.Scalars", t, {"timestamp": timestamp(t), "values": {"i": i}})
        i += 1
        if i == 1:
            print("started", flush=True)
        time.sleep(0.002)
    """
)


@pytest.mark.parametrize("whom", ["session", "group"])
def test_sigkill_loses_at_most_the_last_second(tmp_path, whom) -> None:
    """SIGKILL to the session alone: its writer process finishes the file, and only the last
    hand-over interval is lost. SIGKILL to the whole process group (the writer process too):
    the file stays unfinished and reads back up to at most one flush interval before."""
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(path)],
        stdout=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    assert proc.stdout.readline().strip() == "started"
    t_start = time.monotonic()
    deadline = t_start + 60.0  # the writer process's first fsync, however loaded the box
    while not list(iter_messages(path)):
        assert time.monotonic() < deadline, "nothing durable in 60 s"
        time.sleep(0.05)  # polling the file with a deadline, not a fixed wait
    until = time.monotonic() + 1.6  # then on for longer than one flush interval
    while time.monotonic() < until:
        time.sleep(0.05)
    if whom == "session":
        os.kill(proc.pid, signal.SIGKILL)
    else:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    killed_at = time.monotonic() - t_start
    if whom == "session":  # the writer process ends when its input does: wait for the file
        deadline = time.monotonic() + 30.0
        while not info(path).complete and time.monotonic() < deadline:
            time.sleep(0.05)  # polling the file with a deadline, not a fixed wait
    entries = list(iter_messages(path))
    assert entries, "nothing survived"
    lost = killed_at - entries[-1].time
    values = [e.message["values"]["i"] for e in entries]
    assert values == list(range(len(values)))  # no gaps, no corruption
    if whom == "session":
        assert info(path).complete and lost <= SEND_INTERVAL + 0.3  # plus start-up skew
    else:
        assert not info(path).complete and lost <= 1.0 + 0.3
    assert not being_written(path)  # its writer's lock went with it: the file may be deleted


def test_a_packed_cell_sample_unpacks_to_what_the_cell_reads() -> None:
    """``cell_sample.messages`` inverts ``pack``: compared with the cell's own readings, not
    with another run of the same unpacker."""
    from workcell.controller import Setpoint
    from workcell.maths.spatial import Pose
    from workcell.recording.cell_sample import messages, pack

    with Workcell() as cell:
        cell.reset()
        cell.step(Setpoint(cell.tcp_pose()), ticks=3)
        X = cell.tcp_pose()
        sp = Setpoint(Pose(X.p + [0.01, 0, 0], X.R), F_d=[0, 0, 2, 0, 0, 0])
        got = {topic: m for topic, _schema, m in messages(1.5, pack(cell, sp))}
        np.testing.assert_array_equal(got["/state"]["qpos"], cell.data.qpos)
        np.testing.assert_array_equal(got["/state"]["qvel"], cell.data.qvel)
        poses = {"tcp": cell.tcp_pose(), "object": cell.object_pose(), "board": cell.board_pose()}
        for tf in got["/tf"]["transforms"]:
            pose = poses[tf["child_frame_id"]]
            t, q = tf["translation"], tf["rotation"]
            np.testing.assert_array_equal([t["x"], t["y"], t["z"]], pose.p)
            np.testing.assert_array_equal([q["w"], q["x"], q["y"], q["z"]], pose.quat)
        w = got["/wrench"]
        F = cell.wrench()
        assert [w["force"][k] for k in "xyz"] + [w["torque"][k] for k in "xyz"] == F.tolist()
        s = got["/setpoint"]
        assert [s["position"][k] for k in "xyz"] == sp.X_d.p.tolist()
        assert s["wrench"] == sp.F_d.tolist() and s["stiffness"] == sp.K.tolist()
        assert s["damping"] is None and got["/state"]["timestamp"] == timestamp(1.5)


def test_a_dead_writer_process_is_an_error_and_the_next_recorder_gets_a_new_one(tmp_path) -> None:
    from recordings.recorder import WriterProcess

    rec = McapRecorder(tmp_path / "a.mcap")
    rec.log("/scalars", "cm4rasse.Scalars", 0.0, {"timestamp": timestamp(0.0), "values": {}})
    WriterProcess.get().proc.kill()
    with pytest.raises(OSError, match="writer process|recording failed"):
        rec.close()
    with McapRecorder(tmp_path / "b.mcap") as again:  # a fresh writer process
        again.log("/scalars", "cm4rasse.Scalars", 0.0, {"timestamp": timestamp(0.0), "values": {}})
    assert info(tmp_path / "b.mcap").complete


def test_one_files_error_leaves_the_others_writing(tmp_path) -> None:
    """A file whose writing fails (here: an unpacker that does not exist) fails at its close;
    another file open in the same writer process is finished whole."""
    good, bad = McapRecorder(tmp_path / "good.mcap"), McapRecorder(tmp_path / "bad.mcap")
    bad.log_packed("nowhere.module:nothing", 0.0, np.zeros(3))
    for i in range(50):
        t = 0.01 * i
        good.log("/scalars", "cm4rasse.Scalars", t, {"timestamp": timestamp(t), "values": {}})
    with pytest.raises(OSError, match="nowhere"):
        bad.close()
    good.close()
    assert info(tmp_path / "good.mcap").complete
    assert info(tmp_path / "good.mcap").counts == {"/scalars": 50}


def test_unreadable_files_get_a_clear_error(tmp_path) -> None:
    bogus = tmp_path / "x.mcap"
    bogus.write_bytes(b"not an mcap file at all")
    with pytest.raises(RecordingError, match="not an MCAP"):
        list(iter_messages(bogus))
    with pytest.raises(RecordingError):
        info(tmp_path / "missing.mcap")


def test_unknown_schema_is_refused(tmp_path) -> None:
    with McapRecorder(tmp_path / "a.mcap") as rec, pytest.raises(KeyError, match="unknown schema"):
        rec.log("/x", "my.Thing", 0.0, {})


@pytest.mark.slow
def test_evaluate_records_each_trial_and_info_reads_it(tmp_path, capsys) -> None:
    from server.cli import main

    argv = [
        "policy",
        "evaluate",
        "--task",
        "gear",
        "--trials",
        "1",
        "--record",
        "--record-dir",
        str(tmp_path),
        "--progress",
        "json",
    ]
    assert main(argv) == 0
    (path,) = tmp_path.glob("*.mcap")
    capsys.readouterr()
    assert main(["recordings", "info", str(path), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["complete"] and d["metadata"]["session"]["outcome"] == "success"
    assert d["counts"]["/state"] > 100 and d["duration"] > 5.0


def _scalars_file(path) -> None:
    with McapRecorder(path) as rec:
        rec.metadata("session", {"task": "peg", "method": "base"})
        for i in range(300):
            t = 0.01 * i
            rec.log("/scalars", "cm4rasse.Scalars", t, {"timestamp": timestamp(t), "values": {}})
        rec.metadata("session", {"task": "peg", "method": "base", "outcome": "success"})


def test_info_from_the_summary_equals_reading_the_file_through(tmp_path) -> None:
    path = tmp_path / "a.mcap"
    _scalars_file(path)
    through = Reading(Info(str(path), False, False))
    with open(path, "rb") as stream:
        _read_on(through, stream)
    assert info(path) == through.info
    assert info(path).metadata["session"]["outcome"] == "success"


@pytest.mark.parametrize("cut", ["half", 12])  # inside a chunk; inside the first record header
def test_a_cut_file_is_listed_as_truncated(tmp_path, cut) -> None:
    path = tmp_path / "a.mcap"
    _scalars_file(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2 if cut == "half" else cut])
    got = info(path)
    assert got.truncated and not got.complete


def test_an_idle_recorder_still_makes_its_last_message_durable(tmp_path) -> None:
    """A paused live cell logs a line and then nothing: the line must reach the disk anyway."""
    path = tmp_path / "idle.mcap"
    rec = McapRecorder(path, flush_interval=0.2)
    try:
        rec.log(
            "/log",
            "foxglove.Log",
            0.5,
            {
                "timestamp": timestamp(0.5),
                "level": 2,
                "message": "command pause",
                "name": "live",
                "file": "",
                "line": 0,
            },
        )
        deadline = time.monotonic() + 10.0
        entries = []
        while not entries and time.monotonic() < deadline:
            time.sleep(0.05)  # polling the file with a deadline, not a fixed wait
            entries = list(iter_messages(path))
        assert [e.message["message"] for e in entries] == ["command pause"]
        assert info(path).state == "open"  # being written, not cut short
    finally:
        rec.close()
    assert info(path).complete
