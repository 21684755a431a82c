"""The dashboard in a real browser (Debian's Chromium driven by Playwright): the 3D view
connects; a job started from the page reaches 100 % and shows its result; a long job is
cancelled from the page. Screenshots go to $CM4RASSE_SCREENSHOTS (default: the test's tmp dir)."""

from __future__ import annotations

import os
import socket
import threading
from pathlib import Path

import pytest
import uvicorn

from server.app import create_app
from server.jobs import JobRunner
from server.live_view import LiveView

pytestmark = pytest.mark.slow

CHROMIUM = "/usr/bin/chromium"
FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]  # fmt: skip


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def dashboard(tmp_path_factory):
    if not Path(CHROMIUM).exists():
        pytest.fail("Debian's chromium is missing: `make test` installs it (apt-get)")
    home = tmp_path_factory.mktemp("home")
    runner = JobRunner(home)
    with LiveView(port=_free_port(), record_dir=None) as view:
        app = create_app(runner, viser_port=view.server.get_port())
        port = _free_port()
        server = uvicorn.Server(
            uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning")
        )
        thread = threading.Thread(target=server.run, daemon=True)
        thread.start()
        while not server.started:  # uvicorn sets this once it listens
            thread.join(0.05)
        yield f"http://127.0.0.1:{port}", view
        server.should_exit = True
        thread.join(10)
    runner.shutdown()


@pytest.fixture(scope="module")
def page():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        yield browser.new_page(viewport={"width": 1280, "height": 800})
        browser.close()


def shots(tmp_path: Path) -> Path:
    d = Path(os.environ.get("CM4RASSE_SCREENSHOTS", tmp_path))
    d.mkdir(parents=True, exist_ok=True)
    return d


def test_3d_view_connects(dashboard, page, tmp_path) -> None:
    _, view = dashboard
    page.goto(f"http://127.0.0.1:{view.server.get_port()}/")
    page.get_by_text("Connected").wait_for(timeout=30000)
    page.get_by_text("cm4rasse workcell").wait_for(timeout=10000)
    page.screenshot(path=shots(tmp_path) / "viser_live_view.png")


def start_evaluation(page, url: str, trials: int):
    """Start an evaluation from the page's form; the newest job's table row."""
    page.goto(url)
    page.fill("input[name=trials]", str(trials))
    page.click("text=Start")
    return page.locator("#jobs tr").first


def test_job_from_the_page_reaches_100_percent(dashboard, page, tmp_path) -> None:
    row = start_evaluation(page, dashboard[0], trials=1)
    row.locator("text=succeeded").wait_for(timeout=120000)
    assert "100 %" in row.inner_text() and "success 1.000, 1 trials" in row.inner_text()
    page.screenshot(path=shots(tmp_path) / "dashboard_job_done.png")


def test_cancel_from_the_page(dashboard, page, tmp_path) -> None:
    row = start_evaluation(page, dashboard[0], trials=500)
    row.locator("text=Cancel").click(timeout=30000)
    row.locator("text=cancelled").wait_for(timeout=30000)
    page.screenshot(path=shots(tmp_path) / "dashboard_cancelled.png")
