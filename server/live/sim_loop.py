"""The child side of :mod:`server.live.sim_process`: the workcell, its pacing, commands and
frames.

Commands are read between controller ticks, so pause, reset and stop act at once even in the
middle of a trial (a reset or a new placement ends the trial as ``aborted by user``).

The loop stops by itself when the process that started it dies (killed, so it never sent
"stop"): an orphaned simulation would otherwise run on, a core busy, for ever.

The session's recording (one MCAP file per task loaded) runs on a session clock: the sim time
since the task was loaded, which a cell reset (whose own clock restarts at 0) does not set
back. Every command and every trial's outcome is a line on its ``/log`` channel.
"""

from __future__ import annotations

import os
import queue
import time
from pathlib import Path

import cv2
import numpy as np

from policy.residual.observation import OracleAttention
from policy.skills.coarse_planner import PlannerConfig
from policy.skills.deployment import (
    ContactRich,
    NoResidual,
    OraclePose,
    SafetyLimits,
    TrialContext,
    deploy,
    planner_uncertainty,
)
from policy.skills.event_log import event_logger, log_line, model_versions
from policy.skills.skill_graph import Event, Outcome, Subscriber
from policy.task.task_spec import load_task
from policy.task.teaching import Teacher
from recordings import McapRecorder
from server.live.protocol import IMAGE_HZ, STREAM_HZ, Frame, LiveStack
from workcell.controller import Setpoint
from workcell.errors import ConfigError
from workcell.maths.spatial import Pose
from workcell.probes import depth_below_entry
from workcell.recording.telemetry import CellTelemetry, SessionClock
from workcell.scene import EYE_IN_HAND, EYE_TO_HAND, BoardMode, SceneConfig
from workcell.workcell import Workcell, WorkcellConfig

IMMEDIATE = ("pause", "resume", "step", "speed", "stop", "images")


class Pacer:
    """``due(now)`` is true at most ``hz`` times per second on average, on a fixed schedule.

    Frames can only go out between controller ticks, so "at least 1/hz since the last one"
    would round every interval up to the tick grid (30 Hz on 120 Hz ticks: 5 ticks, 24 Hz).
    The schedule instead advances by exactly 1/hz, so early and late ticks average out; after
    a stall it restarts from now rather than sending a burst to catch up.
    """

    def __init__(self, hz: float) -> None:
        self.period = 1.0 / hz
        self._next = -float("inf")

    def due(self, now: float) -> bool:
        if now < self._next:
            return False
        late = now - self._next
        self._next = (self._next if late < self.period else now) + self.period
        return True


POLICY_TICKS = 24  # one 5 Hz policy step of the 120 Hz controller: what "step" advances
PATH_POINTS = 40
PANEL_SIZE = (320, 240)  # the eye-to-hand panel is rendered at this size, not resized down
JOG_SPEED = (0.05, 0.5)  # m/s and rad/s: how fast the held pose follows a jog target


class _Interrupt(Exception):
    """Unwinds a running trial: the user reset, placed the board, switched task or stopped."""


class SimLoop:
    def __init__(
        self,
        commands,
        frames,
        task,
        speed,
        record_dir=None,
        tasks_dir=None,
        stack=None,
        parent: int | None = None,
    ) -> None:
        self.commands, self.frames = commands, frames
        self.speed, self.record_dir = speed, record_dir
        self.tasks_dir = Path(tasks_dir) if tasks_dir else None
        self.paused, self.running, self.in_trial, self.step_budget = False, True, False, 0
        self.images = True
        self.pending: list[dict] = []  # commands that end a trial, applied after it unwinds
        self.rng = np.random.default_rng(0)
        self.recorder = None
        self._parent = parent or os.getppid()  # the pid whose death stops the loop
        self.stack = stack or LiveStack()
        self._load(task)
        self.perception = LivePerception(self.stack)
        self.message = self.perception.error

    # ------------------------------------------------------------------ set-up
    def _load(self, task: str) -> None:
        """Load task ``task`` (built-in, or taught under the session's tasks folder): its
        spec, and a cell of its part; a name that is no task fails first, the cell kept."""
        spec = load_task(self.tasks_dir, task)
        if getattr(self, "cell", None) is not None:
            self.cell.close()
        if self.recorder is not None:
            self.recorder.close()
        self.spec, self.task = spec, task
        scene = SceneConfig(part=self.spec.part, board_mode=BoardMode.FREE)
        self.cell = Workcell(WorkcellConfig(scene=scene))
        self.node, self.outcome = "idle", ""
        self.estimate, self.plan = None, None
        self.teacher, self.message = Teacher(self.cell), ""
        self.hold = self.jog_target = None
        self.recorder = None
        self.clock = SessionClock(self.cell, on_divergence=self._note_divergence)
        if self.record_dir is not None:
            stamp = time.strftime("%Y%m%d-%H%M%S")
            self.recorder = McapRecorder(Path(self.record_dir) / f"live-{task}-{stamp}.mcap")
            stack = self.stack
            self.recorder.metadata(
                "session",
                {
                    "kind": "live",
                    "task": task,
                    "detector": str(stack.detector),
                    "calibration": str(stack.calibration),
                    "policy": str(stack.policy),
                    **model_versions(
                        detector=stack.detector,
                        policy=stack.policy,
                        attention_detector=stack.attention_detector,
                    ),
                },
            )
            telemetry = CellTelemetry(self.recorder, every=4, clock=lambda _: self.session_time)
            self.cell.observers.append(telemetry)
        self.cell.observers.insert(1, self._on_tick)  # after the clock, before the telemetry
        self._resync()
        self._frame_pace, self._image_pace = Pacer(STREAM_HZ), Pacer(IMAGE_HZ)

    @property
    def session_time(self) -> float:
        """The recording's clock: sim time since the task was loaded, across cell resets."""
        return self.clock.now()

    def _reset_cell(self, board_xyrz: tuple[float, float, float] | None = None) -> None:
        self.clock.before_reset()
        self.cell.reset(board_xyrz)

    def _note_divergence(self) -> None:
        """MuJoCo reset a diverged state itself, its clock too (the session clock runs on):
        say so. A trial then ends as physics_diverged; the loop resets the cell after it."""
        self._resync()
        self._log("the simulation diverged (NaN/Inf in the state); MuJoCo reset it")

    def _log(self, message: str) -> None:
        if self.recorder is not None:
            log_line(self.recorder, self.session_time, message, name="live")

    def _resync(self) -> None:
        self._wall0, self._sim0 = time.perf_counter(), self.cell.time

    # ------------------------------------------------------------------ main loop
    def run(self) -> None:
        try:
            while self.running:
                self._drain(in_tick=False)
                if self.paused and self.step_budget == 0:
                    self._send()
                    time.sleep(1.0 / STREAM_HZ)  # idle while paused: frame pacing only
                    self._resync()
                    continue
                if self.clock.diverged:  # idle (jogging, holding): start the cell afresh
                    self._reset_cell()
                    self._resync()
                self.cell.step(Setpoint(self._hold_pose()), ticks=12)
        finally:
            self.cell.close()
            if self.recorder is not None:
                self.recorder.close()

    def _on_tick(self, cell: Workcell, _sp: Setpoint) -> None:
        """After every controller tick: commands, pausing, real-time pacing, frames."""
        self._drain(in_tick=True)
        if self.step_budget > 0:
            self.step_budget -= 1
        while self.in_trial and self.paused and self.step_budget == 0:
            self._send()
            time.sleep(1.0 / STREAM_HZ)  # paused mid-trial: frame pacing only
            self._drain(in_tick=True)
            self._resync()
        ahead = (cell.time - self._sim0) / self.speed - (time.perf_counter() - self._wall0)
        if ahead > 0:
            time.sleep(ahead)
        self._send()

    # ------------------------------------------------------------------ commands
    def _drain(self, in_tick: bool) -> None:
        """Apply pause/resume/step/speed/stop at once; the commands that change the cell wait
        for the loop, and interrupt a running trial."""
        while True:
            try:
                cmd = self.commands.get_nowait()
            except queue.Empty:
                break
            args = (f"{k}={v}" for k, v in cmd.items() if k != "op")
            self._log(" ".join(["command", cmd["op"], *args]))
            if cmd["op"] in IMMEDIATE:
                self._immediate(cmd)
            elif not (cmd["op"] == "trial" and self.in_trial):
                self.pending.append(cmd)
        if in_tick:
            if self.in_trial and (self.pending or not self.running):
                raise _Interrupt
            return
        while self.pending and self.running:
            self._change(self.pending.pop(0))
            self._resync()

    def _immediate(self, cmd: dict) -> None:
        op = cmd["op"]
        if op == "pause":
            self.paused = True
        elif op == "resume":
            self.paused, self.step_budget = False, 0
        elif op == "step":
            self.step_budget = int(cmd.get("ticks", POLICY_TICKS))
        elif op == "speed":
            self.speed = float(np.clip(cmd["value"], 0.05, 20.0))
            self._resync()
        elif op == "stop":
            self.running = False
        elif op == "images":
            self.images = bool(cmd["on"])  # rendering is the dearest part of a tick

    def _change(self, cmd: dict) -> None:
        op = cmd["op"]
        if op == "reset":
            self._clear_trial()
            self._reset_cell()
        elif op == "place":
            self._clear_trial()
            self._reset_cell(tuple(cmd["pose"]) if cmd.get("pose") else self._random_pose())
        elif op == "task":
            try:
                self._load(str(cmd["task"]))
                self.message = self.perception.error
            except ConfigError as e:
                self.message = f"error: {e}"
        elif op == "trial":
            self._trial()
        else:
            self._teach(cmd)

    def _random_pose(self) -> tuple[float, float, float]:
        return self.spec.s_uncon.sample(self.rng)

    def _clear_trial(self) -> None:
        self.node, self.outcome, self.estimate, self.plan = "idle", "", None, None
        self.hold = self.jog_target = None

    def _hold_pose(self) -> Pose:
        """Where the idle robot is held: its pose, or a jog on its way to the jog target."""
        if self.hold is None:
            return self.cell.tcp_pose()
        if self.jog_target is not None:
            dt = 12 / self.cell.cfg.controller.rate_hz
            self.hold = self.hold.toward(self.jog_target, JOG_SPEED[0] * dt, JOG_SPEED[1] * dt)
        return self.hold

    # ------------------------------------------------------------------ teaching
    def _teach(self, cmd: dict) -> None:
        """Jog, gripper, record a key pose, save the taught spec; answers in ``message``."""
        op = cmd["op"]
        try:
            if op == "jog":
                self.jog_target = Pose.from_xyzrpy(cmd["pose"])
                self.hold = self.hold or self.cell.tcp_pose()
                self.message = ""
            elif op == "gripper":
                self.cell.set_gripper(closed=bool(cmd["closed"]))
            elif op == "record":
                self.teacher.record(str(cmd["name"]))
                self.message = f"recorded {cmd['name']}"
            elif op == "save_spec":
                self.message = f"saved {self._save_spec(str(cmd['name']))}"
        except (ConfigError, KeyError, ValueError) as e:
            self.message = f"error: {e}"

    def _save_spec(self, name: str) -> Path:
        if self.tasks_dir is None:
            raise ConfigError("this session has no workspace to save task specs in")
        if not name.replace("-", "").replace("_", "").isalnum():
            raise ConfigError(f"task name {name!r}: use letters, digits, - and _")
        path = self.tasks_dir / f"{name}.json"
        self.teacher.spec(name).save(path)
        return path

    # ------------------------------------------------------------------ a trial (Alg. 1)
    def _trial(self) -> None:
        self._clear_trial()
        p, limits = self.perception, SafetyLimits()
        residual = p.residual_for(self.task) or NoResidual()
        ctx = TrialContext(
            self.cell,
            self.spec,
            p.pose or OraclePose(),
            residual,
            PlannerConfig(),
            limits,
            pose_uncertainty=planner_uncertainty(0.0, residual),
        )
        subscribers: list[Subscriber] = [lambda e: self._on_event(e, ctx)]
        if self.recorder is not None:
            subscribers.append(event_logger(self.recorder, lambda: self.clock.offset))
        self.node, self.in_trial = "starting", True
        try:
            n4 = ContactRich(limits.cr_steps, base=getattr(residual, "base", True))
            result = deploy(ctx, subscribers=subscribers, n4=n4)
            self.outcome = str(result.outcome) + (f" ({result.reason})" if result.reason else "")
            if result.outcome is Outcome.DIVERGED:
                self._reset_cell()
                self._resync()
        except _Interrupt:
            self.outcome = "aborted by user"
        finally:
            self.in_trial = False
        self._log(f"trial: {self.outcome}")

    def _on_event(self, e: Event, ctx: TrialContext) -> None:
        if e.kind == "enter":
            self.node = e.node
        if ctx.X_O is not None and self.estimate is None:
            self.estimate = ctx.X_O.to_xyzrpy().tolist()
        if ctx.plan is not None and self.plan is None:
            self.plan = _plan_overlay(ctx)

    # ------------------------------------------------------------------ frames
    def _send(self) -> None:
        now = time.perf_counter()
        if not self._frame_pace.due(now):
            return
        if os.getppid() != self._parent:  # the viewer's process died without stopping us
            self.running = False
            return
        cell = self.cell
        frame = Frame(
            task=self.task,
            t=self.session_time,  # continuous across resets, as the recording
            qpos=cell.data.qpos.copy(),
            wrench=cell.wrench(),
            paused=self.paused,
            speed=self.speed,
            node=self.node,
            outcome=self.outcome,
            depth_mm=1000 * depth_below_entry(cell),
            in_hand=cell.slip().in_hand,
            board=cell.board_pose().to_xyzrpy().tolist(),
            tcp=cell.tcp_pose().to_xyzrpy().tolist(),
            taught={k: v.to_xyzrpy().tolist() for k, v in self.teacher.poses.items()},
            message=self.message,
            board_estimate=self.estimate,
            plan=self.plan,
            stack=self.perception.describe(self.task),
        )
        if self.images and not self.clock.diverged and self._image_pace.due(now):
            self._add_images(frame)
        try:
            self.frames.put_nowait(frame)
        except queue.Full:
            pass  # the viewer is behind: drop this frame, never stall the simulation

    def _add_images(self, frame: Frame) -> None:
        p = self.perception
        eih = self.cell.render(EYE_IN_HAND)
        frame.attention_box = (p.attention or OracleAttention()).roi(self.cell, eih)
        if p.pose is None:  # nothing to detect: render the panel at its own size
            eth = self.cell.render(EYE_TO_HAND, *PANEL_SIZE)
        else:  # the detector sees the full image, the panel a reduced copy with its boxes
            eth, frame.detections = p.detections(self.cell.render(EYE_TO_HAND), PANEL_SIZE)
        frame.images = {EYE_TO_HAND: eth, EYE_IN_HAND: eih}


class LivePerception:
    """A :class:`LiveStack` loaded in the simulation process. If any part fails to load, the
    whole stack is left out (its error kept for the viewer) and trials fall back to the oracle
    and the base policy, so a bad model file never stops the live cell."""

    def __init__(self, stack: LiveStack) -> None:
        self.pose = self.attention = self.residual = None
        self.error = ""
        try:
            self._load(stack)
        except Exception as e:  # noqa: BLE001 - any damaged model file: report, fall back
            self.pose = self.attention = self.residual = None
            self.error = f"error: live stack: {type(e).__name__}: {e}"

    def _load(self, stack: LiveStack) -> None:
        """Torch and the models only when the stack names some."""
        if not (stack.attention_detector or stack.detector or stack.policy):
            return
        from perception.calibration.calibration_file import Calibration
        from perception.detector.model import Detector
        from perception.localisation import DetectorAttention, DetectorPose
        from policy.residual.agent import SacResidual

        if stack.attention_detector:
            self.attention = DetectorAttention.load(stack.attention_detector)
        if stack.detector:
            assert (
                stack.calibration is not None
            ), "a live stack's detector comes with its calibration"
            cal = Calibration.load(Path(stack.calibration)).eye_to_hand
            self.pose = DetectorPose(Detector.load(Path(stack.detector)), cal)
        if stack.policy:
            self.residual = SacResidual(Path(stack.policy), self.attention)

    def residual_for(self, task: str):
        """The trained residual if it was trained for ``task``, else None (base policy)."""
        r = self.residual
        return r if r is not None and r.card.task == task else None

    def describe(self, task: str) -> str:
        r = self.residual_for(task)
        policy = f"residual {r.name}" if r else "base policy"
        return f"{policy}, {'detector' if self.pose else 'oracle'} pose"

    def detections(self, image: np.ndarray, size: tuple[int, int]):
        """The panel copy of the eye-to-hand ``image`` and the best box per class in it."""
        pose = self.pose
        assert pose is not None, "detections are drawn only under a detector pose"
        best = pose.detector.best_per_class(image, pose.min_score)
        sx, sy = size[0] / image.shape[1], size[1] / image.shape[0]
        scaled = {
            c: (d.score, (d.box[0] * sx, d.box[1] * sy, d.box[2] * sx, d.box[3] * sy))
            for c, d in best.items()
        }
        return cv2.resize(image, size, interpolation=cv2.INTER_AREA), scaled


def _plan_overlay(ctx: TrialContext) -> dict:
    plan = ctx.coarse_plan
    ts = np.linspace(0.0, plan.tau_cf.duration, PATH_POINTS)
    path = [plan.tau_cf.at(t).p for t in ts]
    ts = np.linspace(0.0, plan.tau_cr.duration, PATH_POINTS // 2)
    path += [plan.tau_cr.at(t).p for t in ts]
    return {
        "X_g": plan.X_g.to_xyzrpy().tolist(),
        "X_m": plan.X_m.to_xyzrpy().tolist(),
        "W": plan.W.tolist(),
        "path": np.array(path).tolist(),
    }
