"""Replaying a recording in the same viser scene: play/pause, speed, a timeline to scrub.

The recorded MuJoCo state (``/state``: qpos at every sample) is put back into a workcell of the
recorded task and drawn with :class:`CellScene`, so the replay shows exactly what was simulated;
the skill-graph node at each moment comes from ``/skill``.
"""

from __future__ import annotations

import bisect
import threading
import time
from pathlib import Path

import mujoco
import numpy as np
import viser

from recordings import RecordingError, info, iter_messages
from server.cell_scene import CellScene
from workcell.scene import BoardMode, SceneConfig
from workcell.task_geometry import TaskKind
from workcell.workcell import Workcell, WorkcellConfig

FRAME_HZ = 30.0


def _cell_for(path: Path, qpos_size: int) -> Workcell:
    """A workcell of the recorded task whose state vector matches the recording."""
    task = info(path).metadata.get("session", {}).get("task", "peg")
    for mode in (BoardMode.FREE, BoardMode.FIXTURED):
        cell = Workcell(WorkcellConfig(scene=SceneConfig(task=TaskKind(task), board_mode=mode)))
        if cell.model.nq == qpos_size:
            return cell
        cell.close()
    raise RecordingError(f"{path}: its state has {qpos_size} numbers, no {task} workcell has that")


class ReplayView:
    """A viser server replaying one recording. Use as a context manager."""

    def __init__(self, path: Path, host: str = "127.0.0.1", port: int = 8080) -> None:
        self.path = Path(path)
        states = list(iter_messages(self.path, {"/state"}))
        if not states:
            raise RecordingError(f"{self.path}: no /state messages to replay")
        self.times = [e.time for e in states]
        self.qpos = np.array([e.message["qpos"] for e in states])
        self.nodes = [
            (e.time, e.message["node"])
            for e in iter_messages(self.path, {"/skill"})
            if e.message["kind"] == "enter"
        ]
        self.cell = _cell_for(self.path, self.qpos.shape[1])
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self._build_gui()
        self.scene = CellScene(self.server, self.cell)
        self.playing = threading.Event()
        self.speed = 1.0
        self._stop = threading.Event()
        self.seek(self.times[0])
        self._thread = threading.Thread(target=self._run, name="replay", daemon=True)
        self._thread.start()

    @property
    def duration(self) -> float:
        return self.times[-1] - self.times[0]

    def _build_gui(self) -> None:
        gui = self.server.gui
        gui.add_markdown(f"### Replay: {self.path.name}")
        self._status = gui.add_markdown("")
        play = gui.add_button("Play / pause")
        play.on_click(
            lambda _: self.playing.clear() if self.playing.is_set() else self.playing.set()
        )
        speed = gui.add_slider("Speed", min=0.1, max=4.0, step=0.1, initial_value=1.0)
        speed.on_update(lambda _: setattr(self, "speed", float(speed.value)))
        self._timeline = gui.add_slider(
            "Time (s)", min=0.0, max=max(self.duration, 1e-3), step=0.01, initial_value=0.0
        )
        self._timeline.on_update(lambda _: self._on_scrub())

    def _on_scrub(self) -> None:
        t = self.times[0] + float(self._timeline.value)
        if abs(t - self.clock) > 0.02:  # a user's scrub, not our own timeline update
            self.seek(t)

    def seek(self, t: float) -> None:
        """Show the recorded state at time ``t`` (the last sample at or before it)."""
        self.clock = t
        i = max(0, bisect.bisect_right(self.times, t + 1e-9) - 1)
        self.t = self.times[i]
        self.cell.data.qpos[:] = self.qpos[i]
        m, d = self.cell.model, self.cell.data
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_camlight(m, d)  # camera poses are not part of mj_kinematics
        self.scene.publish()
        self._timeline.value = round(self.t - self.times[0], 2)
        j = bisect.bisect_right([n[0] for n in self.nodes], self.t) - 1
        node = self.nodes[j][1] if j >= 0 else "—"
        self._status.content = (
            f"**t** {self.t - self.times[0]:6.2f} / {self.duration:.2f} s · **node** {node}"
        )

    def _run(self) -> None:
        while not self._stop.is_set():
            if not self.playing.wait(timeout=0.1):
                continue
            t_next = self.clock + self.speed / FRAME_HZ
            if t_next > self.times[-1]:
                self.playing.clear()
                continue
            self.seek(t_next)
            time.sleep(1.0 / FRAME_HZ)  # playback pacing (wall clock), not synchronisation

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.server.stop()
        self.cell.close()

    def __enter__(self) -> ReplayView:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def replay(path: Path, host: str, port: int) -> None:
    with ReplayView(path, host, port) as view:
        print(f"replaying {path} ({view.duration:.1f} s) on http://{host}:{view.server.get_port()}")
        try:
            threading.Event().wait()
        except KeyboardInterrupt:
            pass
