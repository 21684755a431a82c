"""A live 3D view of the simulated workcell in the browser (viser).

The simulation runs in its own thread at real time (or ``speed`` × real time), paced by a
tick observer; poses are streamed to viser at 30 Hz. The dashboard issue moves the simulation
into its own process; this view is the seed it grows from.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import viser

from policy.coarse_planner import PlannerConfig
from policy.deployment import NoResidual, OraclePose, SafetyLimits, TrialContext, deploy
from policy.skill_graph import Event
from policy.task_spec import load_builtin
from policy.telemetry import event_logger
from recordings import McapRecorder
from server.cell_scene import CellScene
from workcell.controller import Setpoint
from workcell.probes import depth_below_entry
from workcell.scene import BoardMode, SceneConfig
from workcell.task_geometry import TaskKind
from workcell.telemetry import CellTelemetry
from workcell.workcell import Workcell, WorkcellConfig

STREAM_HZ = 30.0


class LiveView:
    """Viser server + the workcell thread. Use as a context manager; ``stop()`` frees the port."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8080,
        task: TaskKind = TaskKind.PEG,
        speed: float = 1.0,
        record_dir: Path | None = None,
    ) -> None:
        self.speed = speed
        self.cell = Workcell(
            WorkcellConfig(scene=SceneConfig(task=task, board_mode=BoardMode.FREE))
        )
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self._commands: queue.Queue[Callable[[], None]] = queue.Queue()
        self._stop = threading.Event()
        self._wall0 = time.perf_counter()
        self._sim0 = self.cell.time
        self._last_publish = -1.0
        self._rng = np.random.default_rng(0)
        self.spec = load_builtin(task)
        self._node = "idle"
        self._build_gui()
        self.scene = CellScene(self.server, self.cell)
        self._publish()
        self.recorder = None
        if record_dir is not None:
            path = Path(record_dir) / f"live-{task}-{time.strftime('%Y%m%d-%H%M%S')}.mcap"
            self.recorder = McapRecorder(path)
            self.recorder.metadata("session", {"kind": "live", "task": str(task)})
            self.cell.observers.append(CellTelemetry(self.recorder, every=4))
        self.cell.observers.append(self._on_tick)
        self._thread = threading.Thread(target=self._run, name="workcell", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ scene
    def _publish(self) -> None:
        self.scene.publish()
        w = self.cell.wrench()
        self._status.content = (
            f"**sim time** {self.cell.time:7.2f} s · "
            f"**force** [{w[0]:+.2f}, {w[1]:+.2f}, {w[2]:+.2f}] N  \n"
            f"**object depth** {1000 * depth_below_entry(self.cell):+.2f} mm · "
            f"in hand: {self.cell.slip().in_hand}  \n"
            f"**skill graph** {self._node}"
        )

    # ------------------------------------------------------------------ gui
    def _build_gui(self) -> None:
        gui = self.server.gui
        gui.add_markdown("### cm4rasse workcell")
        self._status = gui.add_markdown("")
        gui.add_button("Place board at random").on_click(
            lambda _: self._commands.put(self._random_board)
        )
        gui.add_button("Run trial (base policy, oracle pose)").on_click(
            lambda _: self._commands.put(self._run_trial)
        )
        gui.add_button("Reset").on_click(lambda _: self._commands.put(self.cell.reset))

    def _random_board(self) -> None:
        ws = self.cell.cfg.scene.workspace
        h = ws.size / 2
        x, y = ws.centre[0] + self._rng.uniform(-h, h), ws.centre[1] + self._rng.uniform(-h, h)
        self.cell.reset((x, y, self._rng.uniform(-np.pi / 4, np.pi / 4)))

    def _run_trial(self) -> None:
        """Alg. 1 on the board as it lies, the current node shown as it changes."""
        ctx = TrialContext(
            self.cell, self.spec, OraclePose(), NoResidual(), PlannerConfig(), SafetyLimits()
        )
        subscribers = [self._on_event] + ([event_logger(self.recorder)] if self.recorder else [])
        result = deploy(ctx, subscribers=subscribers)
        self._node = f"ended: {result.outcome}" + (f" ({result.reason})" if result.reason else "")

    def _on_event(self, event: Event) -> None:
        if event.kind == "enter":
            self._node = event.node

    # ------------------------------------------------------------------ loop
    def _on_tick(self, cell: Workcell, _sp: Setpoint) -> None:
        if cell.time - self._last_publish >= 1.0 / STREAM_HZ:
            self._last_publish = cell.time
            self._publish()
        ahead = (cell.time - self._sim0) / self.speed - (time.perf_counter() - self._wall0)
        if ahead > 0:
            time.sleep(ahead)
        if self._stop.is_set():
            raise _Stopped

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                try:
                    self._commands.get(timeout=0.0)()
                    self._resync()
                except queue.Empty:
                    self.cell.step(Setpoint(self.cell.tcp_pose()), ticks=12)
        except _Stopped:
            pass

    def _resync(self) -> None:
        self._wall0, self._sim0 = time.perf_counter(), self.cell.time
        self._last_publish = -1.0

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.server.stop()
        self.cell.close()
        if self.recorder is not None:
            self.recorder.close()

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


class _Stopped(Exception):
    """Raised inside the simulation thread to unwind a long command when the view stops."""
