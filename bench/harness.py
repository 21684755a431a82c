"""What the benchmarks (and the browser tests, which load this file) share for driving the
dashboard on loopback: a free port, and Debian's Chromium launched as this project drives it
(headless, no sandbox, no GPU, nothing fetched from the network)."""

from __future__ import annotations

import socket

CHROMIUM = "/usr/bin/chromium"
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def free_port() -> int:
    """A loopback TCP port nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def launch_chromium(playwright):
    """Debian's Chromium with :data:`FLAGS`, from a ``sync_playwright()`` context."""
    return playwright.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
