"""The cell's state as recording messages (a tick observer feeding any ``Recorder``).

Timing: ``qpos`` is the state after the tick's last physics step; poses, wrench and setpoint are
what MuJoCo computed at that step's start, i.e. one 1.7 ms step earlier (the same lag a real
controller's sensor readings have).

Every tick (or every ``every``-th): the full MuJoCo state (qpos, qvel, act) so that a replay
redraws the exact scene, the TCP, object and true board poses as Foxglove FrameTransforms, the
zeroed wrench and the controller's setpoint, packed into one vector that the recording's
writer process turns into those messages (:mod:`workcell.recording.cell_sample`). Camera images
(JPEG) go out at the policy rate when asked for, since rendering is the dearest part.
"""

from __future__ import annotations

import base64
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np

from recordings import Recorder, timestamp
from workcell.controller import Setpoint
from workcell.recording.cell_sample import UNPACKER, pack
from workcell.scene import EYE_IN_HAND, EYE_TO_HAND
from workcell.workcell import Workcell


def jpeg_image(t: float, frame: str, rgb: np.ndarray, quality: int = 85) -> dict[str, Any]:
    ok, buf = cv2.imencode(".jpg", rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return {
        "timestamp": timestamp(t),
        "frame_id": frame,
        "data": base64.b64encode(buf.tobytes()).decode(),
        "format": "jpeg",
    }


class SessionClock:
    """Sim time over a whole session of one cell, whose own clock restarts at 0 on every
    reset and when MuJoCo resets a diverged state by itself. A tick observer: put it first in
    ``Workcell.observers``; call :meth:`before_reset` just before each ``cell.reset``."""

    def __init__(self, cell: Workcell, on_divergence: Callable[[], None] | None = None) -> None:
        self.cell, self.offset, self.on_divergence = cell, 0.0, on_divergence
        self._last, self.diverged = 0.0, False  # diverged: since the last reset
        cell.observers.insert(0, self)

    def __call__(self, cell: Workcell, _sp: Setpoint) -> None:
        if not self.diverged and cell.diverged():  # MuJoCo restarted the cell's clock
            self.diverged = True
            self.offset += self._last
            if self.on_divergence is not None:
                self.on_divergence()
        self._last = cell.time

    def before_reset(self) -> None:
        self.offset += self.cell.time
        self._last, self.diverged = 0.0, False

    def now(self) -> float:
        return self.offset + self.cell.time


class CellTelemetry:
    """Observer for ``Workcell.observers``: logs the cell every ``every``-th controller tick
    (4: 30 Hz, the rate viewers stream at; 1: all 120 Hz, four times the cost)."""

    def __init__(
        self,
        recorder: Recorder,
        every: int = 4,
        images: bool = False,
        clock: Callable[[Workcell], float] | None = None,
    ) -> None:
        self.recorder, self.every, self.images = recorder, every, images
        # a session's clock may run on over resets
        self.clock: Callable[[Workcell], float] = clock or (lambda cell: cell.time)
        self._tick = 0

    def __call__(self, cell: Workcell, sp: Setpoint) -> None:
        self._tick += 1
        if self._tick % self.every:
            return
        t, rec = self.clock(cell), self.recorder
        rec.log_packed(UNPACKER, t, pack(cell, sp))  # its messages: workcell.recording.cell_sample
        if self.images and self._tick % cell.cfg.ticks_per_policy_step == 0:
            for cam in (EYE_TO_HAND, EYE_IN_HAND):
                rec.log(
                    f"/camera/{cam}",
                    "foxglove.CompressedImage",
                    t,
                    jpeg_image(t, cam, cell.render(cam)),
                )
