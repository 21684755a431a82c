"""Replaying a recording in the same viser scene: play/pause, speed, a timeline to scrub.

The recorded MuJoCo state (``/state``: qpos at every sample) is put back into a workcell of the
recorded task and drawn with :class:`CellScene`, so the replay shows exactly what was simulated;
the panels are the live view's (:mod:`server.viewer.panels`): the skill graph from ``/skill``, the
force/torque plot from ``/wrench`` and, where recorded, the camera images from ``/camera/*``
with the attention box of the drawn state (the oracle's, as in the live view).

One thread draws: viser's callbacks only post a scrub or a play/pause and wake it, so a drag
that sends many slider updates is drawn once, and no CPU-bound work runs on viser's threads.
``cm4rasse recordings replay FILE --progress json`` runs this view in its own process (the
dashboard starts one per replay, see :mod:`server.replay.replay_host`), printing its state as
JSON lines.
"""

from __future__ import annotations

import base64
import bisect
import json
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import viser

from policy.residual.observation import OracleAttention
from recordings import RecordingError, info, iter_messages
from server.viewer.cell_scene import CellScene
from server.viewer.panels import PLOT_SECONDS, CameraPanels, WrenchPlot, skill_graph_markdown
from workcell.scene import EYE_IN_HAND, BoardMode, SceneConfig
from workcell.task_geometry import TaskKind
from workcell.workcell import Workcell, WorkcellConfig

FRAME_HZ = 30.0


@dataclass
class Track:
    """What a replay draws, read from the file in one pass."""

    times: list[float] = field(default_factory=list)
    qpos: list[list[float]] = field(default_factory=list)
    graph: list[tuple[float, str, str]] = field(default_factory=list)  # t, node entered, outcome
    wrench: list[list[float]] = field(default_factory=list)  # t, Fx, Fy, Fz, τx, τy, τz
    images: dict[str, tuple[list[float], list[str]]] = field(default_factory=dict)  # base64 JPEG


def read_track(path: Path) -> Track:
    track = Track()
    for e in iter_messages(path):
        m = e.message
        if e.topic == "/state":
            track.times.append(e.time)
            track.qpos.append(m["qpos"])
        elif e.topic == "/skill" and m["kind"] in ("enter", "end"):
            entered = m["kind"] == "enter"
            track.graph.append((e.time, m["node"] if entered else "", m["data"].get("outcome", "")))
        elif e.topic == "/wrench":
            track.wrench.append([e.time, *(m[k][a] for k in ("force", "torque") for a in "xyz")])
        elif e.schema == "foxglove.CompressedImage":
            times, data = track.images.setdefault(e.topic.rsplit("/", 1)[-1], ([], []))
            times.append(e.time)
            data.append(m["data"])
    if not track.times:
        raise RecordingError(f"{path}: no /state messages to replay")
    return track


def _cell_for(path: Path, qpos_size: int) -> Workcell:
    """A workcell of the recorded task whose state vector matches the recording."""
    task = info(path).metadata.get("session", {}).get("task", "peg")
    for mode in (BoardMode.FREE, BoardMode.FIXTURED):
        cell = Workcell(WorkcellConfig(scene=SceneConfig(task=TaskKind(task), board_mode=mode)))
        if cell.model.nq == qpos_size:
            return cell
        cell.close()
    raise RecordingError(f"{path}: its state has {qpos_size} numbers, no {task} workcell has that")


def _last_at(times: list[float], t: float) -> int:
    """Index of the last sample at or before ``t`` (the first one before the start)."""
    return max(0, bisect.bisect_right(times, t + 1e-9) - 1)


def _decode(jpeg_b64: str) -> np.ndarray:
    bgr = cv2.imdecode(np.frombuffer(base64.b64decode(jpeg_b64), np.uint8), cv2.IMREAD_COLOR)
    assert bgr is not None, "a replay's images are JPEGs the recorder wrote"
    return np.ascontiguousarray(bgr[:, :, ::-1])


class ReplayView:
    """A viser server replaying one recording. Use as a context manager.

    ``on_state`` is called with :meth:`state` after every change (a drawn time, play/pause).
    """

    def __init__(
        self,
        path: Path,
        host: str = "127.0.0.1",
        port: int = 8080,
        on_state: Callable[[dict], None] | None = None,
    ) -> None:
        self.path = Path(path)
        self.track = read_track(self.path)
        self.times = self.track.times
        self.qpos = np.array(self.track.qpos)
        self.cell = _cell_for(self.path, self.qpos.shape[1])
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self._lock = threading.RLock()
        self._on_state = on_state
        self.playing = threading.Event()
        self.speed = 1.0
        self._target: float | None = None  # a scrub the drawing thread has yet to show
        self._wake, self._stop = threading.Event(), threading.Event()
        self._build_gui()
        self.scene = CellScene(self.server, self.cell)
        self.seek(self.times[0])
        self._thread = threading.Thread(target=self._run, name="replay", daemon=True)
        self._thread.start()

    @property
    def duration(self) -> float:
        return self.times[-1] - self.times[0]

    # ------------------------------------------------------------------ gui
    def _build_gui(self) -> None:
        gui = self.server.gui
        gui.add_markdown(f"### Replay: {self.path.name}")
        self._status = gui.add_markdown("")
        gui.add_button("Play / pause").on_click(lambda _: self.toggle())
        speed = gui.add_slider("Speed", min=0.1, max=4.0, step=0.1, initial_value=1.0)
        speed.on_update(lambda _: self._set_speed(float(speed.value)))
        end = float(np.ceil(max(self.duration, 0.01) * 100) / 100)  # a round mark at the end
        self._timeline = gui.add_slider("Time (s)", min=0.0, max=end, step=0.01, initial_value=0.0)
        self._timeline.on_update(self._on_scrub)
        with gui.add_folder("Skill graph"):
            self._graph = gui.add_markdown("")
        self._wrench = np.array(self.track.wrench).reshape(-1, 7)
        self._plotted_to = -np.inf  # the wrench plot holds the samples up to this time
        self.wrench_plot = self.cameras = None
        if len(self._wrench):
            with gui.add_folder(f"Force / torque (last {PLOT_SECONDS:g} s)"):
                self.wrench_plot = WrenchPlot(gui)
        if self.track.images:
            with gui.add_folder("Cameras"):
                self.cameras = CameraPanels(gui)
            self._shown = dict.fromkeys(self.track.images, -1)  # image index on show

    def _on_scrub(self, event: viser.GuiEvent) -> None:
        if event.client is None:
            return  # our own timeline update from seek()
        self._target = self.times[0] + float(self._timeline.value)
        self._wake.set()

    def _set_speed(self, speed: float) -> None:
        with self._lock:
            self.speed = speed
            self._report()

    def toggle(self) -> None:
        """Play or pause; playing from the end starts over."""
        with self._lock:
            if self.playing.is_set():
                self.playing.clear()
            else:
                if self.clock >= self.times[-1]:
                    self._target = self.times[0]
                self.playing.set()
            self._wake.set()
            self._report()

    # ------------------------------------------------------------------ drawing
    def seek(self, t: float) -> None:
        """Show the recorded state at time ``t`` (the last sample at or before it)."""
        with self._lock, self.server.atomic():
            self.clock = t
            i = _last_at(self.times, t)
            self.t = self.times[i]
            self.scene.show(self.qpos[i])
            self._plot_to(self.t)
            self._show_images()
            self._timeline.value = round(self.t - self.times[0], 2)
            active, outcome = self.graph_at(self.t)
            self._graph.content = skill_graph_markdown(active, outcome)
            self._status.content = (
                f"**t** {self.t - self.times[0]:6.2f} / {self.duration:.2f} s · "
                f"**node** {active or outcome}"
            )
            self._report()

    def scrub_to(self, t: float) -> None:
        """Show the time ``t`` s from the recording's start (clamped to it), as a move of the
        timeline does: the drawing thread seeks there."""
        self._target = self.times[0] + min(max(t, 0.0), self.duration)
        self._wake.set()

    def _plot_to(self, t: float) -> None:
        """Feed the plot the samples it lacks: those since the last time shown, or after a
        jump back (where the plot starts over), those of the window before ``t``."""
        if self.wrench_plot is None:
            return
        times = self._wrench[:, 0]
        if t >= self._plotted_to:
            lo = np.searchsorted(times, max(self._plotted_to, t - PLOT_SECONDS), side="right")
        else:
            lo = np.searchsorted(times, t - PLOT_SECONDS)
        hi = np.searchsorted(times, t + 1e-9, side="right")
        for row in self._wrench[lo:hi]:
            self.wrench_plot.add(row[0] - self.times[0], row[1:])
        self._plotted_to = t

    def _show_images(self) -> None:
        """The images recorded last before the drawn time, the attention box on the wrist's."""
        if self.cameras is None:
            return
        changed = {}
        for name, (times, data) in self.track.images.items():
            j = _last_at(times, self.t)
            if j != self._shown[name]:
                self._shown[name] = j
                changed[name] = _decode(data[j])
        eih = changed.get(EYE_IN_HAND)
        self.cameras.show(changed, None if eih is None else OracleAttention().roi(self.cell, eih))

    def graph_at(self, t: float) -> tuple[str, str]:
        """The node active at ``t`` and, once the graph ended, its outcome."""
        j = bisect.bisect_right([g[0] for g in self.track.graph], t + 1e-9) - 1
        return ("idle", "") if j < 0 else self.track.graph[j][1:]

    def state(self) -> dict:
        """Where the replay is: time from the start, playing, speed, node, TCP position."""
        active, outcome = self.graph_at(self.t)
        return {
            "t": round(self.t - self.times[0], 6),
            "duration": self.duration,
            "playing": self.playing.is_set(),
            "speed": self.speed,
            "node": active or f"ended: {outcome}",
            "tcp": self.cell.tcp_pose().p.tolist(),
        }

    def _report(self) -> None:
        if self._on_state is not None:
            self._on_state(self.state())

    def _run(self) -> None:
        """The drawing thread: a pending scrub first, else the next frame while playing."""
        last = time.perf_counter()
        while not self._stop.is_set():
            self._wake.wait(timeout=1.0 / FRAME_HZ if self.playing.is_set() else 0.5)
            self._wake.clear()  # the wait paces playback (wall clock) and wakes on a scrub
            now, target = time.perf_counter(), self._target
            elapsed, last = now - last, now
            if target is not None:
                self._target = None
                self.seek(target)
            elif self.playing.is_set():
                self._advance(elapsed)

    def _advance(self, elapsed: float) -> None:
        t_next = min(self.clock + self.speed * elapsed, self.times[-1])
        self.seek(t_next)
        if t_next >= self.times[-1]:
            self.toggle()  # pause at the end

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=5.0)
        self.server.stop()
        self.cell.close()

    def __enter__(self) -> ReplayView:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def follow_commands(view: ReplayView, lines) -> None:
    """The dashboard's commands to the replay, one JSON object per line until the input
    closes: ``{"seek": t}`` shows the time ``t`` s from the start; anything else is said on
    stderr and ignored."""
    for line in lines:
        try:
            command = json.loads(line)
            view.scrub_to(float(command["seek"]))
        except (ValueError, KeyError, TypeError) as e:
            print(
                f"cm4rasse recordings replay: ignored {line.strip()!r} ({e})",
                file=sys.stderr,
                flush=True,
            )


def replay(path: Path, host: str, port: int, progress: str = "bar") -> None:
    """Serve a replay until Ctrl-C; with ``progress="json"`` print a ``ready`` line, then the
    state after every change, follow the commands on stdin (:func:`follow_commands`) and stop
    when it closes (the dashboard that started it)."""
    out = threading.Lock()

    def emit(kind: str, value: dict) -> None:
        with out:
            sys.stdout.write(json.dumps({kind: value}) + "\n")
            sys.stdout.flush()

    on_state = (lambda s: emit("replay", s)) if progress == "json" else None
    with ReplayView(path, host, port, on_state) as view:
        if progress == "json":
            emit("ready", {"port": view.server.get_port(), "duration": view.duration})
            follow_commands(view, sys.stdin)
            return
        print(f"replaying {path} ({view.duration:.1f} s) on http://{host}:{view.server.get_port()}")
        try:
            threading.Event().wait()
        except KeyboardInterrupt:
            pass
