"""The live view: serves the page, runs the cell at real time, records, and frees its port."""

from __future__ import annotations

import socket
import threading
import urllib.request

import numpy as np
import pytest

from recordings import info
from server.live_view import LiveView

pytestmark = pytest.mark.slow


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_live_view_serves_records_and_frees_the_port(tmp_path) -> None:
    port = _free_port()
    with LiveView(port=port, record_dir=tmp_path) as view:
        assert urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10).status == 200
        advanced = threading.Event()
        t0 = view.cell.time
        view.cell.observers.append(lambda cell, _sp: cell.time > t0 + 1.0 and advanced.set())
        assert advanced.wait(timeout=30), "the simulation did not advance"
    with socket.socket() as s:  # the port is free again
        s.bind(("127.0.0.1", port))
    (path,) = tmp_path.glob("live-*.mcap")
    rec = info(path)
    assert rec.complete and rec.counts["/state"] > 10


def test_replay_scrubs_to_the_recorded_state(tmp_path) -> None:
    from recordings import iter_messages
    from server.cli import main
    from server.replay_view import ReplayView

    assert main(["evaluate", "--task", "peg", "--trials", "1", "--record", str(tmp_path)]) == 0
    (path,) = tmp_path.glob("*.mcap")
    port = _free_port()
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
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))
