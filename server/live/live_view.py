"""The live 3D view of the workcell in the browser (viser), fed by the simulation process.

The workcell runs in its own process (:mod:`server.live.sim_process`); this process only draws its
frames: the cell's meshes (sent once per task) posed from the streamed joint state, the panels
and overlays of :mod:`server.viewer.panels`, and the controls that send commands back (pause, step,
reset, place the board at random or at a pose, switch task, speed, run a trial, teach a task).
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import viser

from policy.task.task_spec import load_task, taught_tasks
from server.live.protocol import Frame, LiveStack
from server.live.sim_process import SimProcess
from server.live.teach_panel import TeachPanel
from server.viewer.cell_scene import CellScene
from server.viewer.panels import (
    CameraPanels,
    TrainingCurves,
    TrialOverlays,
    WrenchPlot,
    skill_graph_markdown,
)
from workcell.scene import BoardMode, SceneConfig
from workcell.task_geometry import TaskKind
from workcell.workcell import Workcell, WorkcellConfig

CURVES_EVERY_S = 5.0  # how often the training curves look for new episodes


class LiveView:
    """Viser server + the simulation process. Use as a context manager; ``stop()`` frees both."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8080,
        task: TaskKind = TaskKind.PEG,
        speed: float = 1.0,
        record_dir: Path | None = None,
        tasks_dir: Path | None = None,
        runs_dir: Path | None = None,
        stack: LiveStack | None = None,
    ) -> None:
        self.sim = SimProcess(str(task), speed, record_dir, tasks_dir, stack)
        self.tasks_dir = tasks_dir
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.task, self.cell, self.scene = None, None, None
        self.last: Frame | None = None
        self.frames_drawn = 0
        self._build_gui(task, speed, runs_dir)
        self._show_task(str(task))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="live-view", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ gui
    def _build_gui(self, task: TaskKind, speed: float, runs_dir: Path | None) -> None:
        gui, send = self.server.gui, self.sim.send
        gui.add_markdown("### cm4rasse workcell (live)")
        self._status = gui.add_markdown("")
        with gui.add_folder("Cell"):
            self._pause = gui.add_button("Pause")
            self._pause.on_click(lambda _: self._toggle_pause())
            gui.add_button("Step (one policy step)").on_click(lambda _: send("step"))
            gui.add_button("Run trial (Alg. 1)").on_click(lambda _: send("trial"))
            gui.add_button("Reset").on_click(lambda _: send("reset"))
            gui.add_button("Place board at random").on_click(lambda _: send("place"))
            self._pose = gui.add_vector3("Board x, y (m), rz (rad)", (0.5, 0.0, 0.0), step=0.005)
            gui.add_button("Place board at this pose").on_click(
                lambda _: send("place", pose=list(self._pose.value))
            )
            self._tasks = gui.add_dropdown("Task", self._task_names(), initial_value=str(task))
            self._tasks.on_update(lambda _: send("task", task=self._tasks.value))
            s = gui.add_slider("Speed (× real time)", 0.1, 4.0, 0.1, initial_value=speed)
            s.on_update(lambda _: send("speed", value=float(s.value)))
        with gui.add_folder("Teach a task", expand_by_default=False):
            self.teach = TeachPanel(gui, send)
        with gui.add_folder("Skill graph"):
            self._graph = gui.add_markdown(skill_graph_markdown("idle", ""))
        with gui.add_folder("Force / torque (last 10 s)"):
            self.wrench_plot = WrenchPlot(gui)
        with gui.add_folder("Cameras"):
            stream = gui.add_checkbox("Stream camera images", initial_value=True)
            stream.on_update(lambda _: send("images", on=bool(stream.value)))
            self.cameras = CameraPanels(gui)
        self.training = None
        if runs_dir is not None:
            with gui.add_folder("Residual training", expand_by_default=False):
                self.training = TrainingCurves(gui, runs_dir)

    def _toggle_pause(self) -> None:
        paused = self.last is not None and self.last.paused
        self.sim.send("resume" if paused else "pause")

    # ------------------------------------------------------------------ drawing
    def _task_names(self) -> list[str]:
        """The tasks the dropdown offers: built-in, then taught in the session's folder."""
        if self.tasks_dir is None:
            return [str(t) for t in TaskKind]
        return [t["name"] for t in taught_tasks(self.tasks_dir) if "error" not in t]

    def _show_task(self, task: str) -> None:
        """(Re)build the scene for ``task``: its meshes once, then only poses."""
        if self.cell is not None:
            self.cell.close()
            self.server.scene.reset()
        part = load_task(self.tasks_dir, task).part
        scene = SceneConfig(part=part, board_mode=BoardMode.FREE)
        self.cell = Workcell(WorkcellConfig(scene=scene))
        self.scene = CellScene(self.server, self.cell)
        self.overlays = TrialOverlays(self.server.scene)
        self.teach.attach(self.server.scene)
        self.task = task

    def _draw(self, f: Frame) -> None:
        if f.task != self.task:
            self._show_task(f.task)
        if f.message.startswith("saved ") and (self.last is None or self.last.message != f.message):
            self._tasks.options = self._task_names()  # a task just taught is offered
        assert self.scene is not None, "__init__ shows the first task"
        self.scene.show(f.qpos)
        self.overlays.show(f.board, f.board_estimate, f.plan)
        self.wrench_plot.add(f.t, f.wrench)
        if f.images:
            self.cameras.show(f.images, f.attention_box, f.detections)
        w = f.wrench
        state = "paused" if f.paused else f"running ×{f.speed:g}"
        self._status.content = (
            f"**{f.task}** · {state} · **sim time** {f.t:7.2f} s · trials: {f.stack}  \n"
            f"**force** [{w[0]:+.2f}, {w[1]:+.2f}, {w[2]:+.2f}] N · "
            f"**object depth** {f.depth_mm:+.2f} mm · in hand: {f.in_hand}"
        )
        self._graph.content = skill_graph_markdown(f.node, f.outcome)
        self.teach.show(f)
        self._pause.label = "Resume" if f.paused else "Pause"
        self.last = f
        self.frames_drawn += 1

    def _run(self) -> None:
        next_curves = 0.0
        while not self._stop.is_set():
            frames = self.sim.frames(timeout=0.2)
            if self.training is not None and time.monotonic() >= next_curves:
                next_curves = time.monotonic() + CURVES_EVERY_S
                self.training.refresh()
            if not frames:
                continue
            with self.server.atomic():
                for f in frames[:-1]:  # behind: plot every sample, draw only the newest
                    self.wrench_plot.add(f.t, f.wrench)
                    if f.images:
                        self.cameras.show(f.images, f.attention_box, f.detections)
                self._draw(frames[-1])

    # ------------------------------------------------------------------ lifetime
    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.sim.stop()
        self.server.stop()
        assert self.cell is not None, "__init__ shows the first task"
        self.cell.close()

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
