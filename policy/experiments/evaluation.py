"""Evaluation: N reproducible deployment trials, and their summary.

The semi-structured cell (a free board anywhere in S_uncon) or the classroom (the board
fixtured at its taught pose); the base policy alone, or with a trained residual (``ours`` or a
baseline, loaded from its run directory). Trial ``i`` of seed ``S`` draws the board placement
(x, y, rz uniformly in S_uncon) and the
direction of the injected goal error from its own generator ``(S, i)``, so a trial is the same
whichever worker runs it and however many trials run. Success is judged twice: by the policy's
own c4, and by the simulator's ground truth (object at the true seat depth, still in the hand);
a c4 that the truth contradicts is reported as ``false_success``.
"""

from __future__ import annotations

import functools
import json
import math
import multiprocessing as mp
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from policy.experiments.report_seeds import protocol
from policy.method_names import ALL, CELLS, CLASSIFIED, LOCALISATIONS, MODEL_FREE, POSE_SOURCES
from policy.method_names import RESIDUAL as RESIDUAL_METHODS
from policy.skills.baselines import CorrectedInsertion, OpenLoopInsertion, SpiralSearch, TaughtPose
from policy.skills.coarse_planner import PlannerConfig
from policy.skills.deployment import (
    ContactRich,
    NoResidual,
    OraclePose,
    PoseSource,
    Residual,
    SafetyLimits,
    TrialContext,
    deploy,
    planner_uncertainty,
)
from policy.skills.event_log import (
    RecordedPoseSource,
    RecordedResidual,
    event_logger,
    log_line,
    model_versions,
)
from policy.task.scene_file import SceneFile, load_scene
from policy.task.task_spec import TaskSpec, load_builtin
from recordings import McapRecorder
from workcell.errors import ConfigError
from workcell.recording.telemetry import CellTelemetry
from workcell.scene import TABLE_TEXTURES, BoardMode, SceneConfig
from workcell.task_geometry import TaskKind
from workcell.variation import Variator, camera_noise
from workcell.workcell import Workcell, WorkcellConfig

SEATED_TOLERANCE = 0.0005  # m: ground truth, along and across the fit's axis


#: Scene files are read once per process, not once per trial (a SceneFile is immutable).
_scene = functools.lru_cache(maxsize=8)(load_scene)


@dataclass(frozen=True)
class EvalConfig:
    task: TaskKind
    method: str = "base"
    pose_source: str = "oracle"
    error_mm: float = 0.0
    trials: int = 100
    seed: int = 0
    spec_path: str | None = None
    record_dir: str | None = None  # one MCAP per trial there, if set
    record_images: bool = False
    record_every: int = 4  # controller ticks per recorded state sample (4: 30 Hz)
    cell: str = "semi_structured"
    #: the trained residual's run directory, or b2's offset classifier (not the model-free)
    model: str | None = None
    detector: str | None = None  # global detector model (pose source "detector")
    calibration: str | None = None  # calibration.json of the cell (pose source "detector")
    attention_detector: str | None = None  # attention detector for the residual's crop
    scene: str | None = None  # scene-variation file or built-in name (None: no variation)
    #: How the detector's boxes become the board pose: "joint" (every box at once, two of
    #: three suffice) or "eq34" (the paper's eq. 3-4); see perception.localisation.
    localisation: str = "joint"

    def __post_init__(self) -> None:
        object.__setattr__(self, "task", TaskKind(self.task))
        if self.method not in ALL:
            raise ConfigError(f"method must be one of {', '.join(ALL)}, got {self.method!r}")
        if self.cell not in CELLS:
            raise ConfigError(f"cell must be one of {', '.join(CELLS)}, got {self.cell!r}")
        if (self.method in MODEL_FREE) != (self.model is None):
            raise ConfigError(
                f"methods {', '.join((*CLASSIFIED, *RESIDUAL_METHODS))} need their model (b2 its "
                f"--classifier, the residuals their --policy); {', '.join(MODEL_FREE)} take none"
            )
        if self.pose_source not in POSE_SOURCES:
            raise ConfigError(f"pose source must be one of {', '.join(POSE_SOURCES)}")
        if (self.method in CLASSIFIED) != (self.pose_source == "taught"):
            raise ConfigError("b2 starts from the taught pose (--pose-source taught), alone")
        if self.localisation not in LOCALISATIONS:
            raise ConfigError(f"localisation must be one of {', '.join(LOCALISATIONS)}")
        self.scene_file()  # a bad scene file fails here, before any worker starts
        if (self.pose_source == "detector") != bool(self.detector and self.calibration):
            raise ConfigError(
                "pose source 'detector' needs --detector MODEL and --calibration "
                "FILE (and the oracle neither)"
            )
        if self.error_mm < 0 or self.trials < 1:
            raise ConfigError("error_mm must be ≥ 0 and trials ≥ 1")

    def spec(self) -> TaskSpec:
        return TaskSpec.load(Path(self.spec_path)) if self.spec_path else load_builtin(self.task)

    def scene_file(self) -> SceneFile | None:
        return None if self.scene is None else _scene(self.scene)

    def recording(self, i: int) -> Path | None:
        """Trial ``i``'s MCAP file, if the run records."""
        if not self.record_dir:
            return None
        name = Path(self.spec_path).stem if self.spec_path else self.task
        return Path(self.record_dir) / f"{name}_{self.method}_s{self.seed}_t{i:04d}.mcap"


@dataclass(frozen=True)
class TrialResult:
    index: int
    success: bool
    outcome: str
    reason: str
    steps: int  # policy steps in n4 (contact-rich), the paper's step count
    total_steps: int
    sim_time: float
    peak_force: float
    board_displacement_mm: float
    board_xyrz: tuple[float, float, float]
    error_direction: float


def trial_setup(
    cfg: EvalConfig, spec: TaskSpec, i: int, scene: SceneFile | None = None
) -> tuple[tuple[float, float, float], float]:
    """Board placement and error direction of trial ``i``: a pure function of (seed, i). The
    board lies in the scene's workspace if there is a scene file, else in the spec's S_uncon
    (a scene wider than S_uncon puts some boards where c1 refuses them)."""
    rng = np.random.default_rng([cfg.seed, i])
    if scene is None:
        region = spec.s_uncon
    else:
        region = scene.s_uncon((spec.s_uncon.x.centre, spec.s_uncon.y.centre))
    return region.sample(rng), float(rng.uniform(0.0, 2.0 * math.pi))


def vary_scene(cell: Workcell, variator: Variator, scene: SceneFile, cfg: EvalConfig, i: int):
    """Trial ``i``'s draw of the scene's variation (its own generator: placements unchanged),
    and camera noise on every image perception renders."""
    rng = np.random.default_rng([cfg.seed, i, 1])
    variator.apply(scene.variation, rng)
    sigma = scene.variation.camera_noise
    cell.image_filter = (lambda image: camera_noise(image, sigma, rng)) if sigma > 0 else None


def seat_offset(cell: Workcell) -> tuple[float, float]:
    """Where the object's frame is from the true seat (m): along the fit's axis (positive: short
    of it) and across it."""
    _, seat = cell.fit_frames()
    d = seat.inverse().apply(cell.object_pose().p)  # in the seat frame: z along the fit's axis
    return float(d[2]), float(np.hypot(d[0], d[1]))


def ground_truth_seated(cell: Workcell) -> bool:
    """The simulator's verdict: the object's frame at the true seat (depth and axis), in hand."""
    along, across = seat_offset(cell)
    return bool(max(abs(along), across) <= SEATED_TOLERANCE and cell.slip().in_hand)


def run_trial(
    cell: Workcell,
    spec: TaskSpec,
    cfg: EvalConfig,
    i: int,
    limits: SafetyLimits | None = None,
    residual: Residual | None = None,
    pose_source: PoseSource | None = None,
    variator: Variator | None = None,
) -> TrialResult:
    scene = cfg.scene_file()
    board, direction = trial_setup(cfg, spec, i, scene)
    cell.reset(None if cfg.cell == "classroom" else board)
    if scene is not None:
        vary_scene(cell, variator or Variator(cell), scene, cfg, i)
    start_board, t0 = cell.board_pose(), cell.time
    offset = 0.001 * cfg.error_mm * np.array([math.cos(direction), math.sin(direction), 0.0])
    limits = limits or SafetyLimits()
    residual = residual or NoResidual()
    n4 = contact_rich_node(cfg.method, limits, residual)
    told = planner_uncertainty(0.001 * cfg.error_mm, residual)
    ctx = TrialContext(
        cell,
        spec,
        pose_source or OraclePose(),
        residual,
        PlannerConfig(),
        limits,
        offset,
        pose_uncertainty=told,
    )
    recording = cfg.recording(i)
    if recording is not None:
        with McapRecorder(recording) as rec:
            telemetry = CellTelemetry(rec, every=cfg.record_every, images=cfg.record_images)
            cell.observers.append(telemetry)
            ctx.residual = RecordedResidual(residual, rec)
            ctx.pose_source = RecordedPoseSource(ctx.pose_source, rec)
            try:
                result = deploy(ctx, subscribers=[event_logger(rec)], n4=n4)
            finally:
                cell.observers.remove(telemetry)
            why = f" ({result.reason})" if result.reason else ""
            log_line(rec, cell.time, f"trial {i}: {result.outcome}{why}", name="evaluate")
            rec.metadata(
                "session",
                {
                    "kind": "evaluate",
                    "task": str(cfg.task),
                    "method": cfg.method,
                    "pose_source": cfg.pose_source,
                    "seed": str(cfg.seed),
                    "trial": str(i),
                    "error_mm": str(cfg.error_mm),
                    "outcome": str(result.outcome),
                    "cell": cfg.cell,
                    "scene": str(cfg.scene),
                    "model": str(cfg.model),
                    "detector": str(cfg.detector),
                    "calibration": str(cfg.calibration),
                    "attention_detector": str(cfg.attention_detector),
                    **model_versions(
                        model=cfg.model,
                        detector=cfg.detector,
                        attention_detector=cfg.attention_detector,
                    ),
                },
            )
    else:
        result = deploy(ctx, n4=n4)
    success, outcome, reason = verdict(
        str(result.outcome),
        result.reason,
        ground_truth_seated(cell),
        seat_offset(cell),
        cell.slip().offset,
    )
    return TrialResult(
        index=i,
        success=success,
        outcome=outcome,
        reason=reason,
        steps=result.steps["n4_contact_rich"],
        total_steps=sum(result.steps.values()),
        sim_time=cell.time - t0,
        peak_force=float(ctx.peak_force),
        board_displacement_mm=1000
        * float(np.linalg.norm(cell.board_pose().p[:2] - start_board.p[:2])),
        board_xyrz=(round(board[0], 6), round(board[1], 6), round(board[2], 6)),
        error_direction=direction,
    )


def verdict(
    outcome: str, reason: str, seated: bool, offset: tuple[float, float], slip: float
) -> tuple[bool, str, str]:
    """A trial judged twice: by the policy's own c4 (``outcome``) and by the simulator's truth
    (``seated``; ``offset`` from the seat along and across the axis, m; ``slip`` in the hand,
    m). Success needs both; a c4 the truth contradicts is relabelled ``false_success``, with
    where the object really is. Returns (success, outcome, reason)."""
    if outcome != "success":
        return False, outcome, reason
    if seated:
        return True, outcome, reason
    along, across = offset
    return (
        False,
        "false_success",
        (
            f"c4 held but the object is {1000 * along:+.2f} mm along the axis from the seat, "
            f"{1000 * across:.2f} mm off it; {1000 * slip:.2f} mm moved in the hand"
        ),
    )


def _cell(cfg: EvalConfig, spec: TaskSpec) -> Workcell:
    """The cell of the trials of ``spec``'s part, with distractor and texture slots when a
    scene file asks."""
    mode = BoardMode.FIXTURED if cfg.cell == "classroom" else BoardMode.FREE
    variation = cfg.scene_file()
    distractors, textures = (0, 0)
    if variation is not None:
        distractors, textures = variation.variation.distractors, len(TABLE_TEXTURES)
    scene = SceneConfig(
        part=spec.part, board_mode=mode, distractors=distractors, table_textures=textures
    )
    return Workcell(WorkcellConfig(scene=scene))


def contact_rich_node(method: str, limits: SafetyLimits, residual: Residual) -> ContactRich:
    """n4 of a method: open-loop for baseline 1, corrected by the eye-in-hand classifier (the
    residual's) for baseline 2, no base motion for baseline 3."""
    if method == "b1":
        return OpenLoopInsertion(limits.cr_steps)
    if method in CLASSIFIED:
        assert isinstance(residual, SpiralSearch) and residual.classifier is not None
        return CorrectedInsertion(limits.cr_steps, residual.classifier)
    return ContactRich(limits.cr_steps, base=getattr(residual, "base", True))


def _residual(cfg: EvalConfig) -> Residual:
    if cfg.method == "spiral":
        return SpiralSearch()
    if cfg.method in CLASSIFIED:
        return SpiralSearch(name="b2", classifier=_classifier(cfg))
    if cfg.model is None:
        return NoResidual()
    from policy.residual.agent import SacResidual  # torch + SB3 only when a model is used

    attention = None
    if cfg.attention_detector:
        from perception.localisation import DetectorAttention

        attention = DetectorAttention.load(cfg.attention_detector)
    residual = SacResidual(Path(cfg.model), attention)  # a model: checked just above
    if residual.card.task != str(cfg.task) or residual.card.method != cfg.method:
        raise ConfigError(
            f"{cfg.model} was trained for {residual.card.task}/{residual.card.method}, "
            f"not {cfg.task}/{cfg.method}"
        )
    return residual


def _classifier(cfg: EvalConfig):
    """b2's offset classifier, checked to be the task's."""
    from perception.offset_classifier import OffsetClassifier  # torch only when it is used

    assert cfg.model is not None  # EvalConfig refuses b2 without its classifier
    classifier = OffsetClassifier.load(Path(cfg.model))
    if classifier.meta.get("task") != str(cfg.task):
        raise ConfigError(
            f"{cfg.model} was trained for {classifier.meta.get('task')}, not {cfg.task}"
        )
    return classifier


def _pose_source(cfg: EvalConfig) -> PoseSource:
    """The oracle, the taught pose (b2), or the global detector with the cell's calibration
    (eq. 2–4)."""
    if cfg.pose_source == "oracle":
        return OraclePose()
    if cfg.pose_source == "taught":
        return TaughtPose()
    from perception.calibration.calibration_file import Calibration
    from perception.detector.model import Detector
    from perception.localisation import DetectorPose

    assert cfg.calibration is not None and cfg.detector is not None  # EvalConfig checks
    calibration = Calibration.load(Path(cfg.calibration)).eye_to_hand
    return DetectorPose(Detector.load(Path(cfg.detector)), calibration, fit=cfg.localisation)


_WORKER: dict = {}  # per worker process: its cell, spec, slots and config, built once


def _slots(cfg: EvalConfig) -> dict:
    """What one process builds once for all its trials."""
    spec = cfg.spec()  # read once: the cell is built from its part
    cell = _cell(cfg, spec)
    return {
        "cell": cell,
        "spec": spec,
        "cfg": cfg,
        "residual": _residual(cfg),
        "pose_source": _pose_source(cfg),
        "variator": Variator(cell) if cfg.scene else None,
    }


def _run(slots: dict, i: int) -> TrialResult:
    w = slots
    return run_trial(
        w["cell"],
        w["spec"],
        w["cfg"],
        i,
        residual=w["residual"],
        pose_source=w["pose_source"],
        variator=w["variator"],
    )


def _init_worker(cfg: EvalConfig) -> None:
    """A worker's cell and models; an error is kept for the first trial to raise, since a
    pool whose initializer raises starts new workers for ever instead of failing."""
    try:
        _WORKER.update(_slots(cfg))
    except Exception as e:  # noqa: BLE001 — any failure, re-raised in the parent by _work
        _WORKER["error"] = e


def _work(i: int) -> TrialResult:
    if "error" in _WORKER:
        raise _WORKER["error"]
    return _run(_WORKER, i)


def run_trials(
    cfg: EvalConfig, workers: int = 1, indices: Sequence[int] | None = None
) -> Iterator[TrialResult]:
    """Trials ``indices`` (default: all of ``cfg.trials``), in that order, on ``workers``
    processes (each builds its cell once). A trial depends on (seed, index) only, so a subset
    reruns exactly the trials of a full run."""
    indices = range(cfg.trials) if indices is None else indices
    if workers <= 1:
        slots = _slots(cfg)
        for i in indices:
            yield _run(slots, i)
        return
    ctx = mp.get_context("spawn")
    with ctx.Pool(workers, initializer=_init_worker, initargs=(cfg,)) as pool:
        yield from pool.imap(_work, indices)


def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a success rate (sound at 0 and n successes)."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def summarize(cfg: EvalConfig, trials: list[TrialResult]) -> dict:
    ok = [t for t in trials if t.success]
    steps = np.array([t.steps for t in ok], dtype=float)
    lo, hi = wilson_interval(len(ok), len(trials))
    return {
        "config": {k: str(v) if isinstance(v, TaskKind) else v for k, v in asdict(cfg).items()},
        "trials": len(trials),
        "success_rate": len(ok) / len(trials),
        "success_ci95": [lo, hi],
        "steps_mean": float(steps.mean()) if len(ok) else None,
        "steps_std": float(steps.std()) if len(ok) else None,
        "sim_time_mean": float(np.mean([t.sim_time for t in ok])) if ok else None,
        "peak_force_max": float(max(t.peak_force for t in trials)),
        "board_displacement_mm_mean": float(np.mean([t.board_displacement_mm for t in trials])),
        "failures": dict(Counter(t.outcome for t in trials if not t.success)),
        "protocol": protocol(cfg.seed),
    }


def evaluate(
    cfg: EvalConfig, workers: int = 1, progress: Callable[[int, int, dict], None] | None = None
) -> dict:
    """Run the trials and return ``{"summary": …, "trials": […]}``; ``progress`` is told of
    each trial as it ends (trials done, trials in all, the trial's result and recording)."""
    results = []
    for r in run_trials(cfg, workers):
        results.append(r)
        if progress:
            recording = cfg.recording(r.index)
            trial = asdict(r) | {"recording": None if recording is None else str(recording)}
            progress(len(results), cfg.trials, trial)
    return {"summary": summarize(cfg, results), "trials": [asdict(r) for r in results]}


def write_json(path: Path, payload: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload, indent=2) + "\n")
