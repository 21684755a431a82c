"""The live workcell in its own process, so the viser server's process never runs physics.

A CPU-bound simulation loop in the process that serves viser starves its websocket thread and
blanks the page (viser issue 524). Here the child process owns the ``Workcell``: it runs at real
time (or ``speed`` × real time), executes commands (pause, step, reset, place the board, switch
task, run a trial of Alg. 1) and sends :class:`Frame` snapshots back — joint state, wrench,
skill-graph node, plan overlays and, less often, camera images with the attention box. The
parent only draws them. Teaching (jog the tool, open/close the gripper, record key poses, save a
task spec) goes through the same commands.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
from pathlib import Path
from typing import Any

from server.live.protocol import Frame, LiveStack, command


class SimProcess:
    """Parent side: start the child, send commands, receive the newest frames."""

    def __init__(
        self,
        task: str,
        speed: float = 1.0,
        record_dir: Path | None = None,
        tasks_dir: Path | None = None,
        stack: LiveStack | None = None,
    ) -> None:
        ctx = mp.get_context("spawn")
        self._commands = ctx.Queue()
        self._frames = ctx.Queue(maxsize=8)
        self.process = ctx.Process(
            target=_main,
            args=(
                self._commands,
                self._frames,
                task,
                speed,
                record_dir,
                tasks_dir,
                stack,
                os.getpid(),
            ),
            name="cm4rasse-sim",
            daemon=True,
        )
        self.process.start()

    def send(self, op: str, **args: Any) -> None:
        self._commands.put(command(op, **args))

    def frames(self, timeout: float) -> list[Frame]:
        """Every frame that has arrived, waiting up to ``timeout`` seconds for the first."""
        try:
            out = [self._frames.get(timeout=timeout)]
        except queue.Empty:
            return []
        while True:
            try:
                out.append(self._frames.get_nowait())
            except queue.Empty:
                return out

    def stop(self) -> None:
        if self.process.is_alive():
            self._commands.put(command("stop"))
            self.process.join(timeout=10.0)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(timeout=5.0)


def _main(commands, frames, task, speed, record_dir, tasks_dir, stack, parent) -> None:
    from server.live.sim_loop import SimLoop  # imported in the child only: MuJoCo lives here

    frames.cancel_join_thread()  # exit even if the viewer stopped reading (frames are disposable)
    SimLoop(commands, frames, task, speed, record_dir, tasks_dir, stack, parent).run()
