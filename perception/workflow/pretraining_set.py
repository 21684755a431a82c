"""The detectors' pre-training set: a large procedurally varied set the project renders itself.

Boards vary (both tasks; the plate's size, the features' and the insertion structure's places
on it), and so does every sample's scene (``workcell.variation``: table colour and texture,
light, board colours, distractors, camera noise); placements are uniform over ``S_uncon``, the
eye-in-hand offsets wider than a collection's (laterally the curriculum's ±20 mm). Labels come
from the simulator's ground truth (``perception.labelling.autolabel.true_boxes``): the same box
definitions as the auto-labels of a task's own data. Written as a dataset directory
(``cm4rasse.dataset/1``, method ``synthetic``) with the usual YOLO / COCO export, so that
pre-training and fine-tuning read one format.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from functools import partial
from pathlib import Path

import numpy as np

from perception.dataset.collection_plan import OffsetRange, Ranges, capture_sample
from perception.dataset.directory import CAMERAS, MANIFEST, Dataset
from perception.errors import DatasetError
from perception.labelling.autolabel import truth_labels
from perception.labelling.export import export_all
from workcell.errors import ConfigError
from workcell.maths.spatial import Pose
from workcell.scene import BoardMode, SceneConfig
from workcell.task_geometry import DEFAULT_FEATURES, BoardGeometry, TaskKind
from workcell.variation import SceneVariation, Variator, camera_noise
from workcell.workcell import Workcell, WorkcellConfig

#: Share of the placements held out for validation during pre-training.
VAL_FRACTION = 0.1


def _wide_offsets() -> OffsetRange:
    return OffsetRange(xy=0.02, z=(-0.004, 0.03))


@dataclass(frozen=True)
class SyntheticConfig:
    """How large and how varied the pre-training set is. Board variants alternate the tasks;
    the first two are the default peg and gear boards, the others are drawn."""

    samples: int = 2000
    boards: int = 6
    #: lights from dim to saturating (the semi-structured cell draws 0.6–1.5×), so that the
    #: detector also finds the board in a darker or a brighter cell than the task's own
    variation: SceneVariation = field(default_factory=lambda: SceneVariation(light=(0.3, 2.5)))
    offsets: OffsetRange = field(default_factory=_wide_offsets)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.samples < 2 or not 1 <= self.boards <= self.samples:
            raise ConfigError("a synthetic set needs ≥ 2 samples and 1 … samples board variants")

    def to_json(self) -> dict:
        return asdict(self)


def board_variant(i: int, rng: np.random.Generator) -> tuple[TaskKind, BoardGeometry]:
    """Board variant ``i``: the task alternates; from ``i = 2`` on, the plate's size and the
    places of the features and of the insertion structure are drawn (all on the plate)."""
    task = (TaskKind.PEG, TaskKind.GEAR)[i % 2]
    if i < 2:
        return task, BoardGeometry()
    hx, hy = rng.uniform(0.085, 0.1), rng.uniform(0.06, 0.07)
    offset, y = rng.uniform(0.05, hx - 0.015), rng.uniform(0.0, 0.04)
    disc, square = DEFAULT_FEATURES
    geometry = BoardGeometry(
        plate_half=(hx, hy, 0.0125),
        features=(replace(disc, xy=(-offset, y)), replace(square, xy=(offset, y))),
        insertion_xy=(rng.uniform(-0.015, 0.015), rng.uniform(0.045, 0.06)),
    )
    return task, geometry


def _bottleneck(default: Pose, geometry: BoardGeometry) -> Pose:
    """The task's bottleneck moved with the insertion structure of a board variant."""
    shift = np.subtract(geometry.insertion_xy, BoardGeometry().insertion_xy)
    return Pose(default.p + [*shift, 0.0], default.R)


def render_synthetic(
    root: Path,
    cfg: SyntheticConfig,
    s_uncon: Ranges,
    bottlenecks: dict[TaskKind, Pose],
    progress: Callable[[int, int], None] | None = None,
) -> Dataset:
    """Render the set into ``root`` and export it; ``bottlenecks``: each task's taught
    bottleneck TCP pose in the board frame."""
    root = Path(root)
    if (root / MANIFEST).exists():
        raise DatasetError(f"{root}: a dataset exists already")
    for c in CAMERAS:
        (root / c).mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(cfg.seed)
    ranges = np.array(s_uncon, dtype=float)
    bounds = np.linspace(0, cfg.samples, cfg.boards + 1).round().astype(int)
    samples, boards = [], []
    noise = partial(camera_noise, sigma=cfg.variation.camera_noise, rng=rng)
    for k in range(cfg.boards):
        task, geometry = board_variant(k, rng)
        boards.append({"task": str(task), "geometry": asdict(geometry)})
        scene = SceneConfig(
            task=task,
            board_mode=BoardMode.FREE,
            board=geometry,
            distractors=cfg.variation.distractors,
            table_textures=4,
        )
        bottleneck = _bottleneck(bottlenecks[task], geometry)
        with Workcell(WorkcellConfig(scene=scene)) as cell:
            vary = Variator(cell)
            for i in range(bounds[k], bounds[k + 1]):
                placement = rng.uniform(ranges[:, 0], ranges[:, 1])
                offset = rng.uniform(*_offset_box(cfg.offsets))
                cell.reset(tuple(placement))
                vary.apply(cfg.variation, rng)
                sid = f"{i:06d}"
                samples.append(
                    capture_sample(cell, root, sid, placement, offset, bottleneck, noise)
                )
                if progress:
                    progress(i + 1, cfg.samples)
            sizes = {c: (cell.camera(c).width, cell.camera(c).height) for c in CAMERAS}
    collection = {"method": "synthetic", "config": cfg.to_json(), "boards": boards}
    dataset = Dataset(root, "synthetic", sizes, collection, samples)
    export_all(dataset, truth_labels(dataset), VAL_FRACTION, cfg.seed)
    dataset.save()  # last: a set with a manifest is complete
    return dataset


def _offset_box(r: OffsetRange) -> tuple[np.ndarray, np.ndarray]:
    return np.array([-r.xy, -r.xy, r.z[0]]), np.array([r.xy, r.xy, r.z[1]])
