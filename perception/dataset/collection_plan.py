"""Collection plans (eq. 9) and the capture of one sample's images with their ground truth.

A plan spreads m board placements over the unconstrained ranges ``S_uncon`` (a Latin
hypercube: every x, y and rz stratum is used once) and draws n offsets ``R_P`` around the
bottleneck for each. :func:`capture_sample` takes the eye-to-hand image with the arm at home
and the eye-in-hand image at the bottleneck plus the offset. :func:`write_staged_dataset` puts
the board at each placement by teleporting it — a staged dataset for calibration tests and
benchmarks, recorded as ``method: staged`` — while embodied collection has the robot pick and
place the board itself.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import NamedTuple

import numpy as np
from PIL import Image

from perception.dataset.directory import CAMERAS, Dataset, Sample
from perception.dataset.ground_truth import ImageTruth, eye_in_hand_truth, eye_to_hand_truth
from perception.dataset.staged_dir import staged_dir
from perception.errors import DatasetError
from workcell.errors import ConfigError
from workcell.maths.spatial import Pose, rpy_to_matrix
from workcell.scene import EYE_IN_HAND, EYE_TO_HAND
from workcell.variation import SceneVariation, Variator, camera_noise
from workcell.workcell import Workcell

Ranges = tuple[tuple[float, float], tuple[float, float], tuple[float, float]]


@dataclass(frozen=True)
class OffsetRange:
    """The box of offsets ``R_P`` (m) around the bottleneck, in the board frame: ``±xy``
    laterally, ``z`` vertically (never far below: the object must stay clear of the board)."""

    xy: float = 0.006
    z: tuple[float, float] = (-0.002, 0.010)

    def __post_init__(self) -> None:
        if not 0.0 <= self.xy <= 0.03 or not -0.004 <= self.z[0] <= self.z[1] <= 0.05:
            raise ConfigError("offsets: xy in [0, 30] mm, z within [-4, 50] mm and ordered")


@dataclass(frozen=True)
class CollectionPlan:
    """``placements`` ``(m, 3)`` of ``(x, y, rz)``, and ``offsets`` ``(m, n, 3)`` drawn from
    ``offset_range``."""

    placements: np.ndarray
    offsets: np.ndarray
    offset_range: OffsetRange


def latin_hypercube(n: int, ranges: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``n`` points in the box ``ranges`` ``(d, 2)``, one in each of n strata per dimension."""
    ranges = np.asarray(ranges, dtype=float)
    u = (np.argsort(rng.random((len(ranges), n)), axis=1).T + rng.random((n, len(ranges)))) / n
    return ranges[:, 0] + u * (ranges[:, 1] - ranges[:, 0])


def plan_collection(
    s_uncon: Ranges, m: int, n: int, offsets: OffsetRange | None = None, seed: int = 0
) -> CollectionPlan:
    """Eq. 9's sampling: m placements spread over ``S_uncon``, n offsets at each."""
    offsets = offsets or OffsetRange()
    if m < 1 or n < 1:
        raise ConfigError("a collection needs at least one point and one pose")
    rng = np.random.default_rng(seed)
    box = np.array([[-offsets.xy, offsets.xy], [-offsets.xy, offsets.xy], offsets.z])
    return CollectionPlan(
        latin_hypercube(m, np.array(s_uncon), rng),
        np.stack([latin_hypercube(n, box, rng) for _ in range(m)]),
        offsets,
    )


def commanded_board(cell: Workcell, placement: np.ndarray) -> Pose:
    """The board pose the robot believes for a placement ``(x, y, rz)`` (eq. 4's ``X_O``)."""
    x, y, rz = placement
    return Pose(np.array([x, y, cell.cfg.scene.resolved_board.z_con]), rpy_to_matrix(0.0, 0.0, rz))


def offset_pose(board: Pose, bottleneck_in_board: Pose, offset: np.ndarray) -> Pose:
    """The TCP pose at the bottleneck moved by ``R_P`` (board frame)."""
    X_m = board @ bottleneck_in_board
    return Pose(X_m.p + board.R @ np.asarray(offset, dtype=float), X_m.R)


class Shot(NamedTuple):
    """One saved image of a sample: its path in the dataset, its truth, the pixels saved."""

    image_id: str
    truth: ImageTruth
    image: np.ndarray


def snap(
    cell: Workcell,
    root: Path,
    camera: str,
    sample_id: str,
    record: Callable[[np.ndarray], np.ndarray] | None = None,
) -> Shot:
    """Render ``camera`` at the cell's present state and save the image (through ``record``,
    e.g. camera noise) under ``root``, with the ground truth of that state."""
    image_id = f"{camera}/{sample_id}.png"
    image = cell.render(camera)
    image = record(image) if record else image
    Image.fromarray(image).save(root / image_id)
    truth = eye_to_hand_truth(cell) if camera == EYE_TO_HAND else eye_in_hand_truth(cell)
    return Shot(image_id, truth, image)


def capture_sample(
    cell: Workcell,
    root: Path,
    sample_id: str,
    placement,
    offset,
    bottleneck_in_board: Pose,
    camera: Callable[[np.ndarray], np.ndarray] | None = None,
) -> Sample:
    """With the arm at home and the board placed: both images of one sample, and their truth.

    ``camera``, if given, turns each rendered image into the recorded one (camera noise).
    Leaves the arm at the bottleneck plus ``offset`` (teleported), holding what it held.
    """
    eth = snap(cell, root, EYE_TO_HAND, sample_id, camera)
    board = commanded_board(cell, placement)
    cell.teleport_tcp(offset_pose(board, bottleneck_in_board, offset))
    eih = snap(cell, root, EYE_IN_HAND, sample_id, camera)
    return new_sample(sample_id, placement, offset, eth, eih)


def new_sample(sample_id: str, placement, offset, eth: Shot, eih: Shot) -> Sample:
    """A sample from its commanded placement, its offset and its two images."""
    images = {EYE_TO_HAND: eth.image_id, EYE_IN_HAND: eih.image_id}
    truth = {EYE_TO_HAND: eth.truth, EYE_IN_HAND: eih.truth}
    return Sample(sample_id, _floats(placement), _floats(offset), images, truth)


def sample_id(plan: CollectionPlan, point: int, pose: int) -> str:
    return f"{point * plan.offsets.shape[1] + pose:06d}"


def _floats(v: Iterable[float]) -> tuple[float, float, float]:
    """A placement's or an offset's three numbers as Python floats."""
    a, b, c = (float(x) for x in v)
    return a, b, c


@contextmanager
def new_dataset_dir(root: Path, overwrite: bool = False) -> Iterator[Path]:
    """An empty dataset directory with a folder per camera, under a temporary name that
    becomes ``root`` when the body ends (:func:`perception.dataset.staged_dir.staged_dir`):
    refuses an existing dataset, or what a killed run left of one, unless ``overwrite``."""
    with staged_dir(root, overwrite, DatasetError) as staging:
        for c in CAMERAS:
            (staging / c).mkdir()
        yield staging


def published(dataset: Dataset, root: Path) -> Dataset:
    """A dataset written into :func:`new_dataset_dir`'s staging folder, at ``root``."""
    return replace(dataset, root=Path(root))


def collection_metadata(
    method: str, plan: CollectionPlan, seed: int, variation: SceneVariation | None, **extra
) -> dict:
    """The dataset's ``collection`` record: how the samples were made."""
    m, n = plan.offsets.shape[:2]
    return {
        "method": method,
        "points": int(m),
        "poses": int(n),
        "seed": seed,
        "offsets": asdict(plan.offset_range),
        "variation": variation.to_json() if variation else None,
        **extra,
    }


def save_dataset(root: Path, cell: Workcell, samples: list[Sample], collection: dict) -> Dataset:
    """Write the manifest of a collected dataset (``perception.dataset.directory``'s format)."""
    sizes = {c: (cell.camera(c).width, cell.camera(c).height) for c in CAMERAS}
    dataset = Dataset(Path(root), str(cell.cfg.scene.task), sizes, collection, samples)
    dataset.save()
    return dataset


@dataclass
class SceneDraws:
    """Per-sample draws of a scene variation from one generator: the scene (:meth:`apply`) and
    the camera noise on each of the sample's images (:meth:`record`)."""

    variator: Variator
    variation: SceneVariation
    rng: np.random.Generator

    def apply(self) -> None:
        self.variator.apply(self.variation, self.rng)

    def record(self, image: np.ndarray) -> np.ndarray:
        return camera_noise(image, self.variation.camera_noise, self.rng)


def write_staged_dataset(
    root: Path,
    cell: Workcell,
    plan: CollectionPlan,
    bottleneck_in_board: Pose,
    seed: int = 0,
    variation: SceneVariation | None = None,
) -> Dataset:
    """A dataset whose board placements are teleported (not picked and placed by the robot).

    With ``variation``, every sample gets its own draw of the scene (colours, light,
    distractors; the cell needs the slots) and camera noise, seeded by ``seed``.
    """
    rng = np.random.default_rng(seed)
    draws = SceneDraws(Variator(cell), variation, rng) if variation else None
    samples = []
    with new_dataset_dir(root) as staging:
        for i, placement in enumerate(plan.placements):
            for j, offset in enumerate(plan.offsets[i]):
                cell.reset(tuple(placement))
                if draws:
                    draws.apply()
                sid = sample_id(plan, i, j)
                record = draws.record if draws else None
                samples.append(
                    capture_sample(
                        cell, staging, sid, placement, offset, bottleneck_in_board, record
                    )
                )
        collection = collection_metadata("staged", plan, seed, variation)
        dataset = save_dataset(staging, cell, samples, collection)
    return published(dataset, root)
