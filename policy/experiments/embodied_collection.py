"""Embodied data collection (eq. 9): the skill graph in collection mode.

The robot moves the board itself. For each of the m placements of a collection plan
(``perception.dataset.collection_plan``: a Latin hypercube over ``S_uncon``, n offsets ``R_P`` at
each) one run of the graph of :func:`placement_graph`, built from the pick-and-place node bodies of
``policy.skills.pick_place``:

1. ``park``: it puts the slave object into the holder (``SceneConfig.holder``) — lowered until
   the wrist feels it stand — and lets go, so that the hand is free;
2. ``pick``: it grasps the board by its handle with the taught ``grasp`` pose at the pose it
   believes the board has (where it put it last), lifts it and re-zeroes the wrist sensor;
3. ``place``: it carries the board above the placement, lowers it until the wrist feels the
   table, lets go and retreats;
4. ``take``: it grasps the object in the holder again, as deep as it sat in the hand before,
   and re-references slip and the sensor;
5. ``eye_to_hand{j}``: at home, n eye-to-hand images, the scene's variation drawn anew for
   each; ``eye_in_hand{j}``: at the bottleneck plus each offset in turn (eq. 6's contact-free
   motion, then short moves from offset to offset), an eye-in-hand image, the scene drawn
   anew; finally back home. The paper too takes a point's global and local images apart; and
   each round trip home ↔ bottleneck creeps the peg some 0.3 mm along the pads (the model's
   soft contacts under the moves' accelerations), which n round trips would add up.

A sample records ``(I_eth, [x, y, rz])`` with the *commanded* placement — what the robot
believes; where the board really came to lie is the simulator's truth in the sample — and
``(I_eih, [Δx, Δy, Δz])``, the offset from the believed bottleneck that the robot's own
kinematics measured. Nothing is teleported after the first reset. The dataset has the format of
``perception.dataset.directory``, so calibration, auto-labelling and the detectors read it as they
read a staged one.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from perception.dataset.collection_plan import (
    CollectionPlan,
    OffsetRange,
    SceneDraws,
    Shot,
    collection_metadata,
    new_dataset_dir,
    new_sample,
    offset_pose,
    plan_collection,
    published,
    sample_id,
    save_dataset,
    snap,
)
from perception.dataset.directory import Dataset, Sample
from policy.skills.deployment import SafetyLimits, force_monitor, physics_monitor
from policy.skills.event_log import event_logger, log_line
from policy.skills.pick_place import (
    Grip,
    GuardedDescent,
    MotionConfig,
    Move,
    Tare,
    held_monitor,
    raised,
)
from policy.skills.skill_graph import Check, Outcome, SkillGraph
from policy.task.task_spec import TaskSpec, load_builtin
from recordings import McapRecorder, Recorder
from workcell.errors import Cm4rasseError, ConfigError
from workcell.maths.spatial import Pose
from workcell.parts import Part
from workcell.recording.cell_sample import frame_transform
from workcell.recording.telemetry import CellTelemetry, jpeg_image
from workcell.scene import EYE_IN_HAND, EYE_TO_HAND, TABLE_TEXTURES, BoardMode, SceneConfig
from workcell.task_geometry import HolderGeometry, TaskKind
from workcell.variation import SceneVariation, Variator
from workcell.workcell import Workcell, WorkcellConfig

#: Height (m) of the via point above a bottleneck offset: the coarse planner's approach height.
APPROACH = 0.05


class CollectionError(Cm4rasseError):
    """A collection run could not go on (a node aborted or timed out); names where and why."""


@dataclass(frozen=True)
class CollectionConfig:
    """m placements × n offsets, the scene's variation, and how the robot moves."""

    points: int
    poses: int
    seed: int = 0
    offsets: OffsetRange = field(default_factory=OffsetRange)
    variation: SceneVariation | None = None
    start: tuple[float, float, float] = (0.5, 0.0, 0.0)  # where the board lies at first (known)
    motion: MotionConfig = field(default_factory=MotionConfig)
    holder: HolderGeometry = field(default_factory=HolderGeometry)
    record_every: int = 4  # controller ticks per recorded state sample (4: 30 Hz)

    def __post_init__(self) -> None:
        if self.points < 1 or self.poses < 1:
            raise ConfigError("a collection needs at least one point and one pose")


@dataclass
class CollectionContext:
    """What the collection nodes share."""

    cell: Workcell
    spec: TaskSpec
    motion: MotionConfig
    root: Path
    believed: Pose  # the board pose the robot believes (eq. 4's X_O): where it put it last
    holder: HolderGeometry
    seat: Pose  # a parked object's frame in the holder, as the robot believes it holds it
    draws: SceneDraws | None = None
    recorder: Recorder | None = None
    limits: SafetyLimits = field(default_factory=SafetyLimits)
    holding: str | None = "object"
    grip_ref: Pose | None = None  # the held body's pose in the TCP frame at the grip (truth)
    contacts: dict[str, Pose] = field(default_factory=dict)  # TCP where a descent felt contact
    peak_force: float = 0.0
    samples: list[Sample] = field(default_factory=list)
    eye_to_hand: dict[str, Shot] = field(default_factory=dict)  # waiting for their partners


class Snap:
    """Draw the scene's variation, take one image of sample ``sid`` and keep it with its truth;
    condition: saved. The eye-in-hand image (at the offset) completes the sample with the
    placement ``board`` the robot commanded and the offset it measured from the bottleneck it
    believes."""

    condition_name = "saved"
    max_steps = 1

    def __init__(self, name: str, camera: str, sid: str, board: Pose, placement) -> None:
        self.name, self.camera, self.sid, self.board, self.placement = (
            name,
            camera,
            sid,
            board,
            placement,
        )

    def enter(self, ctx: CollectionContext) -> None:
        if ctx.draws:
            ctx.draws.apply()

    def step(self, ctx: CollectionContext) -> None:
        record = ctx.draws.record if ctx.draws else None
        shot = snap(ctx.cell, ctx.root, self.camera, self.sid, record)
        if self.camera == EYE_TO_HAND:
            ctx.eye_to_hand[self.sid] = shot
        else:
            X_m = self.board @ ctx.spec.key_poses["bottleneck"]
            offset = self.board.R.T @ (ctx.cell.tcp_pose().p - X_m.p)
            eth = ctx.eye_to_hand.pop(self.sid)
            ctx.samples.append(new_sample(self.sid, self.placement, offset, eth, shot))
        if ctx.recorder is not None:
            t = ctx.cell.time
            ctx.recorder.log(
                f"/camera/{self.camera}",
                "foxglove.CompressedImage",
                t,
                jpeg_image(t, self.camera, shot.image),
            )

    def condition(self, ctx: CollectionContext) -> Check:
        return Check(True, {"image": f"{self.camera}/{self.sid}.png"})


def _park_pose(ctx: CollectionContext) -> Pose:
    """The TCP that puts the object, as the robot believes it holds it, on the holder's seat."""
    return ctx.seat @ ctx.cell.cfg.grasp_config.object_in_tcp.inverse()


def _up(height: float) -> Callable[[CollectionContext], Pose]:
    return lambda ctx: raised(ctx.cell.tcp_pose(), height)


def _swap_nodes(m: MotionConfig, holder: HolderGeometry, board: Pose) -> list:
    """Park the object, pick the board where the robot believes it is, place it at ``board``,
    take the object back. Descents start ``hover`` above the expected contact (the park's
    above the sleeve or post as well: the robot knows its grasp of the object only nominally)
    and give up ``descent_margin`` past it."""
    park, place = holder.depth + m.hover, m.hover
    return [
        Move("park_over", lambda c: raised(_park_pose(c), park), approach=m.lift - park),
        GuardedDescent("park_descend", park, guided=True),
        Grip("park_release", closed=False, body="object"),
        Move("park_retreat", _up(m.lift), precise=False, slow=True),
        Tare("park_tare"),
        Move("pick_over", lambda c: c.believed @ c.spec.key_poses["grasp"], approach=m.lift),
        Grip("pick_grip", closed=True, body="board"),
        Move("pick_lift", _up(m.lift), precise=False, slow=True),
        Tare("pick_tare"),
        Move(
            "place_over",
            lambda c: raised(board @ c.spec.key_poses["grasp"], place),
            approach=m.lift - place,
            carry=True,
        ),
        GuardedDescent("place_descend", place),
        Grip("place_release", closed=False, body="board"),
        Move("place_retreat", _up(m.lift), precise=False, slow=True),
        Tare("place_tare"),
        Move("take_over", lambda c: c.contacts["park_descend"], approach=m.lift),
        Grip("take_grip", closed=True, body="object", settle=True),
        Move("take_lift", _up(m.lift), precise=False, slow=True),
        Tare("take_tare"),
    ]


def placement_graph(ctx: CollectionContext, plan: CollectionPlan, i: int) -> SkillGraph:
    """Eq. A-1 in collection mode for placement ``i``: move the board there, then take the
    n samples (steps 1–5 of the module's docstring)."""
    m, spec = ctx.motion, ctx.spec
    placement = plan.placements[i]
    board = spec.board_pose(*placement)
    home = ctx.cell.cfg.home_pose
    nodes = _swap_nodes(m, ctx.holder, board)
    nodes.append(Move("home_with_object", lambda c: home))
    sids = [sample_id(plan, i, j) for j in range(len(plan.offsets[i]))]
    nodes += [
        Snap(f"eye_to_hand{j}", EYE_TO_HAND, sid, board, placement) for j, sid in enumerate(sids)
    ]
    for j, (sid, offset) in enumerate(zip(sids, plan.offsets[i], strict=True)):
        target = offset_pose(board, spec.key_poses["bottleneck"], offset)
        nodes += [
            Move(f"offset{j}", lambda c, X=target: X, approach=0.0 if j else APPROACH),
            Snap(f"eye_in_hand{j}", EYE_IN_HAND, sid, board, placement),
        ]
    nodes.append(Move("home", lambda c: home, lift=APPROACH))
    return SkillGraph(nodes, monitors=[physics_monitor, force_monitor, held_monitor])


def collection_cell(part: Part, cfg: CollectionConfig) -> Workcell:
    """The semi-structured cell of ``part`` with the holder, and the variation's slots if it
    has one."""
    v = cfg.variation
    scene = SceneConfig(
        part=part,
        board_mode=BoardMode.FREE,
        board_xyrz=cfg.start,
        holder=cfg.holder,
        distractors=v.distractors if v else 0,
        table_textures=len(TABLE_TEXTURES) if v else 0,
    )
    return Workcell(WorkcellConfig(scene=scene))


@contextlib.contextmanager
def _recording(path: Path | None, cell: Workcell, cfg: CollectionConfig) -> Iterator:
    """The session's MCAP (issue 8): the cell's state, skill events, the images taken."""
    if path is None:
        yield None
        return
    with McapRecorder(path) as rec:
        telemetry = CellTelemetry(rec, every=cfg.record_every)
        cell.observers.append(telemetry)
        try:
            yield rec
        finally:
            cell.observers.remove(telemetry)


def _seat(cell: Workcell, holder: HolderGeometry) -> Pose:
    """A parked object's frame, oriented so that the tool keeps its home orientation."""
    home, grasp = cell.cfg.home_pose, cell.cfg.grasp_config.object_in_tcp
    return Pose(np.array([*holder.xy, holder.height]), home.R @ grasp.R)


def collect(
    root: Path,
    spec: TaskSpec,
    cfg: CollectionConfig,
    record: Path | None = None,
    progress: Callable[[int, int], None] | None = None,
    overwrite: bool = False,
) -> Dataset:
    """Run the collection (eq. 9) and write the dataset to ``root``; the session's MCAP to
    ``record`` if given. Raises :class:`CollectionError` if a node aborts or times out, after
    writing the samples already taken (the dataset's ``collection.outcome`` says why it
    stopped), so that one failed motion does not cost the placements before it.

    The dataset is written under a temporary name and becomes ``root`` when the collection
    ends (``new_dataset_dir``: a dataset there, or what a killed collection left of one, is
    refused unless ``overwrite``); the recording's session outcome is ``success`` only for a
    collection that ran to its end, and a killed one has none."""
    plan = plan_collection(spec.s_uncon.bounds, cfg.points, cfg.poses, cfg.offsets, cfg.seed)
    with new_dataset_dir(root, overwrite) as staging:
        with collection_cell(spec.resolved_part, cfg) as cell, _recording(record, cell, cfg) as rec:
            cell.reset(cfg.start)
            ctx = _context(staging, spec, cfg, cell, rec)
            outcome = "interrupted"  # what the recording says if anything else stops it
            try:
                stopped = _placements(ctx, plan, progress)
                outcome = str(stopped) if stopped else "success"
            finally:
                if rec is not None:
                    rec.metadata("session", _session(root, spec, cfg, outcome))
            if stopped and not ctx.samples:
                raise stopped
            dataset = _save(ctx, plan, cfg, outcome)
    if stopped:
        raise CollectionError(
            f"{stopped}; the {len(ctx.samples)} samples taken before it are written to {root}"
        ) from None
    return published(dataset, root)


def _context(
    root: Path, spec: TaskSpec, cfg: CollectionConfig, cell: Workcell, rec: Recorder | None
) -> CollectionContext:
    """The nodes' shared state at the start, the samples to go to ``root``."""
    rng = np.random.default_rng(cfg.seed)
    draws = SceneDraws(Variator(cell), cfg.variation, rng) if cfg.variation else None
    believed = spec.board_pose(*cfg.start)
    seat = _seat(cell, cfg.holder)
    return CollectionContext(cell, spec, cfg.motion, root, believed, cfg.holder, seat, draws, rec)


def _placements(
    ctx: CollectionContext, plan: CollectionPlan, progress: Callable[[int, int], None] | None
) -> CollectionError | None:
    """Every placement of the plan in turn; the error that stopped them, if one did."""
    total = plan.offsets.shape[0] * plan.offsets.shape[1]
    try:
        for i in range(len(plan.placements)):
            _run_placement(ctx, plan, i)
            if progress:
                progress(len(ctx.samples), total)
    except CollectionError as e:
        return e
    return None


def _session(root: Path, spec: TaskSpec, cfg: CollectionConfig, outcome: str) -> dict:
    """The recording's ``session`` metadata."""
    return {
        "kind": "collect",
        "task": str(spec.task),
        "dataset": str(root),
        "points": str(cfg.points),
        "poses": str(cfg.poses),
        "seed": str(cfg.seed),
        "outcome": outcome,
    }


def _save(
    ctx: CollectionContext, plan: CollectionPlan, cfg: CollectionConfig, outcome: str
) -> Dataset:
    """The manifest of the samples taken, with how and why the collection ended."""
    extra = {
        "start": list(cfg.start),
        "holder": asdict(cfg.holder),
        "sim_time": ctx.cell.time,
        "outcome": outcome,
        "part": ctx.spec.resolved_part.name,
        "part_sha256": ctx.spec.resolved_part.digest,
    }
    Dataset.save_part(ctx.root, ctx.spec.resolved_part)
    meta = collection_metadata("embodied", plan, cfg.seed, cfg.variation, **extra)
    return save_dataset(ctx.root, ctx.cell, ctx.samples, meta)


def _run_placement(ctx: CollectionContext, plan: CollectionPlan, i: int) -> None:
    graph = placement_graph(ctx, plan, i)
    if ctx.recorder is not None:
        graph.subscribe(event_logger(ctx.recorder))
        x, y, rz = plan.placements[i]
        log_line(
            ctx.recorder,
            ctx.cell.time,
            f"placement {i}: x {x:.4f} m, y {y:.4f} m, rz {np.degrees(rz):.2f}°",
        )
    result = graph.run(ctx, clock=lambda: ctx.cell.time)
    if result.outcome is not Outcome.SUCCESS:
        node = result.events[-1].node
        raise CollectionError(f"placement {i}: {result.outcome} in {node}: {result.reason}")
    ctx.believed = ctx.spec.board_pose(*plan.placements[i])
    if ctx.recorder is not None:
        t = ctx.cell.time
        ctx.recorder.log(
            "/tf/board_estimate",
            "foxglove.FrameTransform",
            t,
            frame_transform(t, "world", "board_estimate", ctx.believed),
        )


def placement_errors(dataset: Dataset) -> dict:
    """Commanded vs true board pose over a dataset's samples (the simulator's truth, as the
    eye-to-hand image saw it): mean and max in mm (x, y) and degrees (rz), and the mean
    error in the commanded board's frame (mm: how the board lands off, if always alike)."""
    cmd = np.array([s.placement for s in dataset.samples])
    true = np.array([s.true(EYE_TO_HAND).board for s in dataset.samples])
    d = true[:, :2] - cmd[:, :2]
    c, s = np.cos(cmd[:, 2]), np.sin(cmd[:, 2])
    in_board = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)
    mm = 1000.0 * np.linalg.norm(d, axis=1)
    deg = np.degrees(np.abs(np.angle(np.exp(1j * (true[:, 5] - cmd[:, 2])))))
    return {
        "mean_mm": float(mm.mean()),
        "max_mm": float(mm.max()),
        "mean_deg": float(deg.mean()),
        "max_deg": float(deg.max()),
        "bias_in_board_mm": (1000.0 * in_board.mean(axis=0)).round(3).tolist(),
    }


def run_collection(
    home: Path,
    task: TaskKind,
    cfg: CollectionConfig,
    name: str | None = None,
    spec_path: str | None = None,
    record: bool = True,
    progress: Callable[[int, int], None] | None = None,
    overwrite: bool = False,
) -> dict:
    """``cm4rasse dataset collect``: collect into ``HOME/datasets/NAME`` (``overwrite``: replacing
    what is there), record the session to ``HOME/recordings/collect_NAME.mcap``; the figures
    (sim and wall seconds per sample, and the placement error against the simulator's
    truth)."""
    spec = TaskSpec.load(Path(spec_path)) if spec_path else load_builtin(task)
    if spec.task != task:
        raise ConfigError(f"{spec_path}: a {spec.task} spec, but --task is {task}")
    name = name or f"{task}_embodied_{cfg.points}x{cfg.poses}_s{cfg.seed}"
    mcap = home / "recordings" / f"collect_{name}.mcap" if record else None
    t0 = time.perf_counter()
    dataset = collect(home / "datasets" / name, spec, cfg, mcap, progress, overwrite)
    wall, n = time.perf_counter() - t0, len(dataset.samples)
    return {
        "written": str(dataset.root),
        "recording": str(mcap) if mcap else None,
        "samples": n,
        "sim_s_per_sample": dataset.collection["sim_time"] / n,
        "wall_s_per_sample": wall / n,
        "placement_error": placement_errors(dataset),
    }
