"""The dashboard's replay: one ``cm4rasse recordings replay FILE --progress json`` child
process at a time.

The replay's viser server runs in a process of its own, so reading a file and drawing it never
competes for the GIL with the dashboard's API and live view (a CPU-bound loop in viser's
process starves its websocket thread: viser issue 524). The child prints a ``ready`` line with
its port, then its state after every change (:meth:`ReplayView.state`); the host keeps the
newest, lets callers wait for a condition on it, and stops the child — by closing its stdin —
when another file is opened or the dashboard stops.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path

from server.api_models import ReplayState

ROOT = Path(__file__).resolve().parents[1]


class ReplayError(Exception):
    """The replay could not start, or it ended (the message says why)."""


class ReplayHost:
    """Starts, follows and stops the replay process; ``port=0`` lets the OS choose one."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0, start_timeout: float = 120.0):
        self.host, self.port, self.start_timeout = host, port, start_timeout
        self._open_lock = threading.Lock()  # one open/close at a time
        self._cond = threading.Condition()  # guards everything below
        self._proc: subprocess.Popen | None = None
        self._label, self._served_on, self._raw = "", None, None
        self._ended = False

    def open(self, path: Path, label: str) -> ReplayState:
        """Replay ``path`` (shown as ``label``) instead of the current one, once it is drawn."""
        with self._open_lock:
            self.close()
            err = tempfile.TemporaryFile("w+")  # noqa: SIM115 - closed below
            argv = [
                sys.executable,
                "-m",
                "server.cli",
                "recordings",
                "replay",
                str(path),
                "--host",
                self.host,
                "--port",
                str(self.port),
                "--progress",
                "json",
            ]
            proc = subprocess.Popen(
                argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=err, text=True, cwd=ROOT
            )
            with self._cond:
                self._proc, self._label, self._served_on, self._raw = proc, label, None, None
                self._ended = False
            threading.Thread(target=self._follow, args=(proc,), daemon=True).start()
            try:
                return self.wait(lambda _: True, self.start_timeout)
            except ReplayError as e:
                self.close()
                err.seek(0)
                lines = [x for x in err.read().splitlines() if x.strip()]
                raise ReplayError(f"cannot replay {label}: {lines[-1] if lines else e}") from None
            finally:
                err.close()

    def seek(self, t: float, timeout: float = 30.0) -> ReplayState:
        """Show the time ``t`` s from the start of the open replay; its state once there (the
        last sample at or before ``t``, within a tenth of a second of it)."""
        with self._cond:
            proc, state = self._proc, self._current()
            if proc is None or state is None:
                raise ReplayError("no replay is open")
            goal = min(max(t, 0.0), state.duration)
            assert proc.stdin is not None, "opened with stdin=PIPE"
            proc.stdin.write(json.dumps({"seek": goal}) + "\n")
            proc.stdin.flush()
        return self.wait(lambda s: goal - 0.1 <= s.t <= goal + 1e-6, timeout)

    def _follow(self, proc: subprocess.Popen) -> None:
        """Read the child's JSON lines into the newest state until it exits."""
        assert proc.stdout is not None, "opened with stdout=PIPE"
        for line in proc.stdout:
            try:
                msg = json.loads(line)
            except ValueError:
                continue
            with self._cond:
                if proc is not self._proc:
                    return
                if "ready" in msg:
                    self._served_on = int(msg["ready"]["port"])
                elif "replay" in msg:
                    self._raw = msg["replay"]
                self._cond.notify_all()
        with self._cond:
            if proc is self._proc:
                self._ended = True
                self._cond.notify_all()

    def _current(self) -> ReplayState | None:
        if self._ended or self._served_on is None or self._raw is None:
            return None
        return ReplayState(path=self._label, port=self._served_on, **self._raw)

    def state(self) -> ReplayState | None:
        """Where the open replay stands; ``None`` if none is open."""
        with self._cond:
            return self._current()

    def wait(self, predicate: Callable[[ReplayState], bool], timeout: float) -> ReplayState:
        """The first state that satisfies ``predicate`` (for tests, and for :meth:`open`)."""

        def met() -> bool:
            state = self._current()
            return self._ended or self._proc is None or (state is not None and predicate(state))

        with self._cond:
            if not self._cond.wait_for(met, timeout):
                raise ReplayError(f"no replay state satisfied the condition in {timeout:g} s")
            state = self._current()
            if state is None:
                raise ReplayError("the replay process ended")
            return state

    def close(self) -> None:
        """Stop the replay process, if any (closing its stdin ends it; killed if it hangs)."""
        with self._cond:
            proc, self._proc, self._raw = self._proc, None, None
            self._cond.notify_all()
        if proc is None:
            return
        assert proc.stdin is not None, "opened with stdin=PIPE"
        proc.stdin.close()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
