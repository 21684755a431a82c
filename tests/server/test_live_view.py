"""The live view: serves the page, runs the cell at real time, records, and frees its port."""

from __future__ import annotations

import os
import queue
import socket
import subprocess
import sys
import textwrap
import threading
import time
import urllib.request

import numpy as np
import pytest
from conftest import free_port, next_frame, record_one_trial, spec_on_part

from policy.task.task_spec import TaskSpec, load_builtin
from recordings import info, iter_messages
from server.live.live_view import LiveView
from server.live.protocol import command
from server.live.sim_loop import SimLoop
from workcell.maths.spatial import Pose

pytestmark = pytest.mark.slow


def _until(view: LiveView, predicate, timeout: float = 60.0):
    """Wait until the newest drawn frame satisfies ``predicate``; return that frame."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        f = view.last
        if f is not None and predicate(f):
            return f
        time.sleep(0.02)  # polling a condition with a deadline, not a fixed wait
    raise AssertionError(f"condition not met in {timeout} s; last frame: {view.last}")


def test_live_view_runs_the_cell_in_its_own_process_and_obeys_the_controls(tmp_path) -> None:
    port = free_port()
    with LiveView(port=port, record_dir=tmp_path, speed=4.0) as view:
        assert view.sim.process.pid != os.getpid() and view.sim.process.is_alive()
        assert urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10).status == 200
        t0 = _until(view, lambda f: True).t
        _until(view, lambda f: f.t > t0 + 1.0)  # the simulation advances
        view.sim.send("pause")
        paused = _until(view, lambda f: f.paused)
        view.sim.send("step")  # one policy step: 24 ticks of 1/120 s
        stepped = _until(view, lambda f: f.t >= paused.t + 0.19)
        assert stepped.paused and stepped.t < paused.t + 0.3
        view.sim.send("place", pose=[0.45, 0.05, 0.2])
        placed = _until(view, lambda f: abs(f.board[0] - 0.45) < 1e-3)
        np.testing.assert_allclose([placed.board[1], placed.board[5]], [0.05, 0.2], atol=1e-3)
        view.sim.send("resume")
        view.sim.send("trial")
        planned = _until(view, lambda f: f.plan is not None and f.images)
        assert planned.board_estimate is not None and planned.attention_box is not None
        # The skill-graph panel highlights the node the trial is in, as it changes.
        _until(view, lambda f: "**▶ n4_contact_rich**" in view._graph.content, timeout=120)
        done = _until(view, lambda f: f.outcome != "", timeout=120)
        assert done.outcome == "success", done.outcome
        _until(view, lambda f: "**ended:** success" in view._graph.content)
        view.sim.send("reset")
        reset = _until(view, lambda f: f.outcome == "" and f.t > done.t)
        assert reset.node == "idle" and reset.plan is None
        view.sim.send("place")  # at random in S_uncon
        moved = _until(view, lambda f: np.hypot(*np.subtract(f.board[:2], reset.board[:2])) > 1e-3)
        assert load_builtin("peg").s_uncon.contains(moved.board[0], moved.board[1], moved.board[5])
        view.sim.send("speed", value=0.5)  # paced: half real time, not as fast as it can
        first, wall = _until(view, lambda f: f.speed == 0.5), time.monotonic()
        later = _until(view, lambda f: f.t > first.t + 1.0)
        rate = (later.t - first.t) / (time.monotonic() - wall)
        assert 0.3 < rate < 0.7, rate
        view.sim.send("task", task="gear")
        gear = _until(view, lambda f: f.task == "gear")
        assert view.cell.model.nq == len(gear.qpos)
    with socket.socket() as s:  # the port is free again
        s.bind(("127.0.0.1", port))
    assert not view.sim.process.is_alive()
    paths = sorted(tmp_path.glob("live-*.mcap"))
    assert [p.name.split("-")[1] for p in paths] == ["gear", "peg"]
    peg = next(p for p in paths if "-peg-" in p.name)
    rec = info(peg)
    assert rec.complete and rec.counts["/state"] > 10 and rec.counts["/skill"] > 4
    # One clock over the whole session, though "place" restarted the cell's own at 0.
    times = [m.time for m in iter_messages(peg)]
    assert times == sorted(times)
    lines = [m.message["message"] for m in iter_messages(peg) if m.topic == "/log"]
    assert lines[:3] == ["command pause", "command step", "command place pose=[0.45, 0.05, 0.2]"]
    assert "trial: success" in lines and lines[-1] == "command task task=gear"


def test_a_viewer_gets_the_meshes_once_then_poses_frusta_and_trial_overlays(tmp_path) -> None:
    """What a browser receives over viser's wire during a trial: every mesh of the MuJoCo
    model created once, both camera frusta, the body poses streamed, and the trial's overlays
    (true and estimated board, planned path, exploration space W)."""
    import asyncio
    from collections import Counter

    from server.viewer.viser_wire import receive

    created: Counter = Counter()
    wanted = [("LineSegmentsMessage", "/overlays/path"), ("BoxMessage", "/overlays/W")]

    def take(_t: float, m: dict) -> bool:
        created[m["type"], m.get("name")] += 1
        streamed = created["SetPositionMessage", "/cell/wrist_3_link"] > 60
        return streamed and all(created[k] for k in wanted)

    with LiveView(port=free_port(), record_dir=tmp_path, speed=2.0) as view:
        _until(view, lambda f: True)
        view.sim.send("trial")
        url = f"ws://127.0.0.1:{view.server.get_port()}"
        asyncio.run(receive(url, 60.0, take))  # until the overlays and 60 poses (≈ 12 s)
        drawn = view.last
    meshes = {name: n for (kind, name), n in created.items() if kind == "MeshMessage"}
    assert len(meshes) > 20 and set(meshes.values()) == {1}, "each mesh sent once"
    assert all(name.startswith("/cell/") for name in meshes)
    frusta = {name for kind, name in created if kind == "CameraFrustumMessage"}
    assert frusta == {"/cameras/eye_to_hand", "/cameras/eye_in_hand"}
    frames = {name for kind, name in created if kind == "FrameMessage"}
    assert {"/overlays/board_true", "/overlays/board_estimate"} <= frames
    assert drawn.plan is not None, "the trial got past planning"
    assert all(created[k] for k in wanted), created
    wrist = created["SetPositionMessage", "/cell/wrist_3_link"]
    assert wrist > 60, wrist  # streamed (bench/stream_rate.py measures the rate: ≥ 20 Hz)


def test_replay_scrubs_to_the_recorded_state(tmp_path) -> None:
    from recordings import iter_messages
    from server.replay.replay_view import ReplayView, follow_commands

    path = record_one_trial(tmp_path)
    port = free_port()
    with ReplayView(path, port=port) as view:
        middle = view.times[0] + view.duration / 2
        view.seek(middle)
        tf = [e for e in iter_messages(path, {"/tf"}) if e.time <= middle][-1]
        (tcp,) = [x for x in tf.message["transforms"] if x["child_frame_id"] == "tcp"]
        tr = tcp["translation"]
        assert abs(view.t - tf.time) < 1e-9
        # Recorded transforms come from the kinematics MuJoCo computed at the start of the last
        # physics step, qpos from its end: they differ by one 1.7 ms step of motion (µm here).
        np.testing.assert_allclose(view.cell.tcp_pose().p, [tr["x"], tr["y"], tr["z"]], atol=2e-5)
        eye = view.cell.camera("eye_in_hand").world_from_camera.p  # cameras follow the arm too
        assert np.linalg.norm(eye - view.cell.tcp_pose().p) < 0.3
        assert (
            "n4_contact_rich" in view._status.content or "n3_contact_free" in view._status.content
        )
        # The dashboard's commands on stdin: a seek (clamped to the recording), junk ignored.
        states = []
        view._on_state = states.append

        def reaches(t: float) -> None:
            deadline = time.monotonic() + 30
            while not (states and abs(states[-1]["t"] - t) < 0.1):
                assert time.monotonic() < deadline, states[-3:]
                time.sleep(0.01)  # polling the drawing thread's reports with a deadline

        follow_commands(view, [f'{{"seek": {view.duration / 4}}}\n', "junk\n"])
        reaches(view.duration / 4)
        follow_commands(view, ['{"seek": 1e9}\n'])
        reaches(view.duration)
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))


def test_a_diverged_simulation_is_reset_and_the_session_clock_runs_on(tmp_path) -> None:
    commands, frames = queue.Queue(), queue.Queue()
    loop = SimLoop(commands, frames, "peg", speed=20.0, record_dir=tmp_path)
    ticks = []

    def blow_up(cell, _sp) -> None:  # in the loop's thread, as the physics would
        ticks.append(cell.time)
        if len(ticks) == 60:
            cell.data.qvel[0] = np.inf  # MuJoCo warns at the next step and resets the state

    loop.cell.observers.append(blow_up)
    thread = threading.Thread(target=loop.run, daemon=True)
    thread.start()
    try:
        seen = [next_frame(frames, lambda f: True)]
        while seen[-1].t < 2.0:  # well past the divergence at tick 60 (0.5 s)
            seen.append(next_frame(frames, lambda f: True))
    finally:
        commands.put(command("stop"))
        thread.join(timeout=30)
    assert min(ticks[60:]) < 0.1  # MuJoCo did restart its clock
    assert np.all(np.diff([f.t for f in seen]) >= 0) and not loop.cell.diverged()
    (path,) = tmp_path.glob("*.mcap")
    times = [m.time for m in iter_messages(path, {"/state"})]
    assert np.all(np.diff(times) > 0)  # the session's clock never ran back
    lines = [m.message["message"] for m in iter_messages(path, {"/log"})]
    assert any("diverged" in line for line in lines)


def test_teaching_jogs_the_tool_records_key_poses_and_saves_a_spec(tmp_path) -> None:
    commands, frames = queue.Queue(), queue.Queue()
    loop = SimLoop(commands, frames, "peg", speed=20.0, tasks_dir=tmp_path)
    thread = threading.Thread(target=loop.run, daemon=True)
    thread.start()
    try:
        first = next_frame(frames, lambda f: True)
        board, spec = Pose.from_xyzrpy(first.board), load_builtin("peg")
        commands.put(command("record", name="home"))
        targets = {"bottleneck": board @ spec.key_poses["bottleneck"]}
        # The "goal" is taught 3 mm under the bottleneck: above the entry, so no contact holds
        # the tool off its target (a real goal would be taught by pushing in, as teach does).
        targets["goal"] = Pose(targets["bottleneck"].p - [0, 0, 0.003], targets["bottleneck"].R)
        targets["grasp"] = Pose(targets["bottleneck"].p + [0.02, 0, 0.02], targets["goal"].R)
        for name, X in targets.items():
            commands.put(command("jog", pose=X.to_xyzrpy().tolist()))
            next_frame(frames, lambda f, X=X: Pose.from_xyzrpy(f.tcp).distance(X)[0] < 5e-4, 180)
            commands.put(command("record", name=name))
            next_frame(frames, lambda f, n=name: n in f.taught)
        commands.put(command("record", name="elbow"))
        error = next_frame(frames, lambda f: f.message.startswith("error"))
        assert "unknown key pose" in error.message
        commands.put(command("save_spec", name="bad name!"))
        next_frame(frames, lambda f: "use letters" in f.message)
        commands.put(command("save_spec", name="my_peg"))
        next_frame(frames, lambda f: f.message.startswith("saved"))
    finally:
        commands.put(command("stop"))
        thread.join(timeout=30)
    taught = TaskSpec.load(tmp_path / "my_peg.json")
    for name, X in targets.items():
        dp, dr = (board @ taught.key_poses[name]).distance(X)
        assert dp < 1e-3 and dr < np.radians(0.5), name


def test_a_taught_task_is_loaded_by_name_and_a_wrong_name_keeps_the_cell(tmp_path) -> None:
    """The live cell loads a task taught from a part file (the key) by its name, its part's
    scene and spec; a name that is no task is answered with an error and changes nothing."""
    from workcell.parts import builtin_part

    key = spec_on_part(builtin_part("key"))
    key.save(tmp_path / "key.json")
    commands, frames = queue.Queue(), queue.Queue()
    loop = SimLoop(commands, frames, "peg", speed=20.0, tasks_dir=tmp_path)
    thread = threading.Thread(target=loop.run, daemon=True)
    thread.start()
    try:
        next_frame(frames, lambda f: True)
        commands.put(command("task", task="key"))
        next_frame(frames, lambda f: f.task == "key")
        assert loop.spec.part == builtin_part("key") and loop.cell.cfg.scene.part.name == "key"
        commands.put(command("task", task="nothing"))
        error = next_frame(frames, lambda f: f.message.startswith("error"))
        assert "no task 'nothing'" in error.message and error.task == "key"
    finally:
        commands.put(command("stop"))
        thread.join(timeout=30)


def test_training_curves_follow_the_newest_run(tmp_path) -> None:
    import viser

    from server.viewer.panels import TrainingCurves

    run = tmp_path / "peg_ours_s0"
    run.mkdir()
    rows = ["episode,reward,length,success,E_r,E_r_next,wall_s,timesteps"]
    rows += [
        f"{i},{-10 + i},50,{i % 2},{0.002 + 0.0005 * (i // 5)},0.002,{i},{50 * i}"
        for i in range(1, 13)
    ]
    (run / "episodes.csv").write_text("\n".join(rows) + "\n")
    server = viser.ViserServer(port=free_port(), verbose=False)
    try:
        curves = TrainingCurves(server.gui, tmp_path)
        curves.refresh()
        ep, reward = curves.plots[0].data
        _, E_r = curves.plots[1].data
        assert list(ep) == list(range(1, 13)) and E_r[-1] == pytest.approx(3.0)
        assert reward[-1] == pytest.approx(np.mean(np.arange(3, 13) - 10))  # trailing 10-mean
        assert "peg_ours_s0" in curves.caption.content and "episode 12" in curves.caption.content
    finally:
        server.stop()


def test_camera_streaming_can_be_switched_off_and_on() -> None:
    commands, frames = queue.Queue(), queue.Queue()
    loop = SimLoop(commands, frames, "peg", speed=1.0)
    thread = threading.Thread(target=loop.run, daemon=True)
    thread.start()
    try:
        next_frame(frames, lambda f: bool(f.images))  # on by default
        commands.put(command("images", on=False))
        next_frame(frames, lambda f: not loop.images)
        while not frames.empty():  # frames made before the switch
            frames.get_nowait()
        # Frames go out at ≤ 30 Hz of wall time: 60 of them span ≥ 2 s, six image periods.
        seen = [next_frame(frames, lambda f: True) for _ in range(60)]
        assert all(not f.images for f in seen)
        commands.put(command("images", on=True))
        next_frame(frames, lambda f: bool(f.images), timeout=10)
    finally:
        commands.put(command("stop"))
        thread.join(timeout=30)


VIEWER = textwrap.dedent(
    """
    import time
    from server.live.sim_process import SimProcess
    sim = SimProcess("peg")
    while not sim.frames(timeout=1.0):  # the simulation runs
        pass
    print(sim.process.pid, flush=True)
    time.sleep(600)  # until killed
    """
)


def _state(pid: int) -> str | None:
    """The process's state letter (Z: exited, not yet reaped), None once it is gone."""
    try:
        return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return None


def test_the_simulation_stops_when_its_viewer_is_killed() -> None:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    viewer = subprocess.Popen(
        [sys.executable, "-c", VIEWER], stdout=subprocess.PIPE, text=True, env=env
    )
    try:
        sim_pid = int(viewer.stdout.readline())
        assert _state(sim_pid) not in (None, "Z")
    finally:
        viewer.kill()  # SIGKILL: no "stop" is ever sent
        viewer.wait()
    deadline = time.monotonic() + 60
    while _state(sim_pid) not in (None, "Z") and time.monotonic() < deadline:
        time.sleep(0.05)  # polling the process table with a deadline
    assert _state(sim_pid) in (None, "Z"), "the orphaned simulation is still running"


def test_serve_stops_cleanly_on_sigterm_and_finishes_its_recording(tmp_path) -> None:
    import signal

    port = free_port()
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    ports = [
        "--port",
        str(port),
        "--viser-port",
        str(free_port()),
        "--replay-port",
        str(free_port()),
    ]
    argv = [sys.executable, "-m", "server.cli", "--home", str(tmp_path), "serve", *ports]
    srv = subprocess.Popen(
        argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env
    )
    try:
        deadline = time.monotonic() + 120
        while True:  # until the API answers and the live cell (its own process) records
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{port}/api/health", timeout=5)
                if list((tmp_path / "recordings").glob("live-*.mcap")):
                    break
            except OSError:
                pass
            assert time.monotonic() < deadline and srv.poll() is None, "serve did not start"
            time.sleep(0.1)  # polling a port and a folder with a deadline
        srv.send_signal(signal.SIGTERM)
        assert srv.wait(timeout=60) == 0
    finally:
        if srv.poll() is None:
            srv.kill()
    (path,) = (tmp_path / "recordings").glob("live-*.mcap")
    assert info(path).complete  # closed by the live cell, not cut off
