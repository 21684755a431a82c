"""The live view: serves the page, runs the cell at real time, records, and frees its port."""

from __future__ import annotations

import socket
import threading
import urllib.request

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
