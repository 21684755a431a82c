"""A collected dataset (eq. 9): images with the robot's placement and offset, on disk.

Layout of a dataset directory (``HOME/datasets/NAME``)::

    dataset.json            manifest, schema ``cm4rasse.dataset/1``
    eye_to_hand/000000.png  one image per sample, taken with the arm at home
    eye_in_hand/000000.png  one image per sample, taken at the bottleneck plus the offset
    labels/manual.json      the few manual labels (perception.dataset.label_set)
    part.json               the part file it was collected with (``workcell.parts``)

A sample pairs ``(I_eth, [x, y, rz])`` — the placement the robot commanded, which is what it
believes, not where the board came to lie — with ``(I_eih, [Δx, Δy, Δz])``, the offset ``R_P``
from the bottleneck pose expressed in the board frame (so that eq. 12's Jacobian does not depend
on where the board lies). ``collection`` records how the data were made (method, m points, n
poses, seed, scene variation settings, and the part's name and ``part_sha256``). ``truth`` is
the simulator's ground truth per camera; a dataset from a real cell has none.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from perception.dataset.ground_truth import ImageTruth
from perception.errors import DatasetError
from perception.json_files import expect_numbers, expect_object, read_json, write_json_atomic
from workcell.parts import Part, PartError, builtin_part, load_part, part_json
from workcell.scene import EYE_IN_HAND, EYE_TO_HAND
from workcell.task_geometry import TaskKind

SCHEMA = "cm4rasse.dataset/1"
CAMERAS = (EYE_TO_HAND, EYE_IN_HAND)
MANIFEST = "dataset.json"
MANUAL_LABELS = "labels/manual.json"
PART_FILE = "part.json"


@dataclass(frozen=True)
class Sample:
    """One sample of eq. 9: both images, the commanded placement and the bottleneck offset."""

    id: str
    placement: tuple[float, float, float]  # commanded board (x, y, rz) in the base frame
    offset: tuple[float, float, float]  # R_P = (Δx, Δy, Δz), m, in the board frame
    images: dict[str, str]  # camera → image path relative to the dataset directory
    truth: dict[str, ImageTruth] | None = None

    def true(self, camera: str) -> ImageTruth:
        """The simulator's truth of ``camera``'s image (a simulated dataset's sample)."""
        assert self.truth is not None, f"sample {self.id} has no ground truth"
        return self.truth[camera]

    def to_json(self) -> dict:
        d = {
            "id": self.id,
            "placement": list(self.placement),
            "offset": list(self.offset),
            "images": dict(self.images),
        }
        if self.truth is not None:
            d["truth"] = {c: t.to_json() for c, t in self.truth.items()}
        return d


@dataclass(frozen=True)
class Dataset:
    """A dataset directory's manifest."""

    root: Path
    task: str
    image_sizes: dict[str, tuple[int, int]]
    collection: dict
    samples: list[Sample]

    def image_ids(self, camera: str) -> list[str]:
        return [s.images[camera] for s in self.samples]

    def samples_by_image(self, camera: str) -> dict[str, Sample]:
        return {s.images[camera]: s for s in self.samples}

    def images(self) -> Iterator[tuple[str, str, Sample]]:
        """``(camera, image id, sample)`` for every image."""
        for s in self.samples:
            for camera in CAMERAS:
                yield camera, s.images[camera], s

    def path(self, image_id: str) -> Path:
        return self.root / image_id

    @property
    def has_truth(self) -> bool:
        return all(s.truth is not None for s in self.samples)

    def save(self) -> None:
        write_json_atomic(
            self.root / MANIFEST,
            {
                "schema": SCHEMA,
                "task": self.task,
                "image_sizes": {c: list(v) for c, v in self.image_sizes.items()},
                "collection": self.collection,
                "samples": [s.to_json() for s in self.samples],
            },
        )

    def part(self) -> Part:
        """The part the data were collected with: the dataset's ``part.json``, or for a
        dataset from before part files, the built-in part of its task."""
        path = self.root / PART_FILE
        if not path.is_file():
            return builtin_part(TaskKind(self.task))
        try:
            return load_part(path)
        except PartError as e:
            raise DatasetError(str(e)) from None

    def check_part(self, part: Part) -> None:
        """Refuse to mix these data with ``part`` if it is not the part they show."""
        mine = self.part()
        if mine.digest != part.digest:
            raise DatasetError(
                f"{self.root}: collected with part {mine.name} (sha256 {mine.digest[:12]}…), "
                f"not with {part.name} as it is now ({part.digest[:12]}…): collect it again"
            )

    @staticmethod
    def save_part(root: Path, part: Part) -> None:
        write_json_atomic(Path(root) / PART_FILE, part_json(part))

    @staticmethod
    def load(root: Path) -> Dataset:
        root = Path(root)
        d = read_json(root / MANIFEST, DatasetError, "dataset manifest (collect one first)")
        try:
            return _parse(root, d)
        except DatasetError as e:
            raise DatasetError(f"{root / MANIFEST}: {e}") from None


def _sample(d: object, path: str) -> Sample:
    d = expect_object(d, path, DatasetError)
    images = expect_object(d.get("images"), f"{path}.images", DatasetError)
    if set(images) != set(CAMERAS):
        raise DatasetError(f"{path}.images must name {' and '.join(CAMERAS)}")
    truth = d.get("truth")
    try:
        truth = None if truth is None else {c: ImageTruth.from_json(truth[c]) for c in CAMERAS}
    except (KeyError, TypeError, ValueError) as e:
        raise DatasetError(f"{path}.truth is malformed ({type(e).__name__}: {e})") from None
    if not isinstance(d.get("id"), str):
        raise DatasetError(f"{path}.id must be a string")
    return Sample(
        id=d["id"],
        placement=expect_numbers(d.get("placement"), 3, f"{path}.placement", DatasetError),
        offset=expect_numbers(d.get("offset"), 3, f"{path}.offset", DatasetError),
        images={c: str(images[c]) for c in CAMERAS},
        truth=truth,
    )


def _parse(root: Path, d: object) -> Dataset:
    d = expect_object(d, "top level", DatasetError)
    if d.get("schema") != SCHEMA:
        raise DatasetError(f"schema must be '{SCHEMA}', got {d.get('schema')!r}")
    sizes = expect_object(d.get("image_sizes"), "image_sizes", DatasetError)
    if set(sizes) != set(CAMERAS):
        raise DatasetError(f"image_sizes must name {' and '.join(CAMERAS)}")
    samples = d.get("samples")
    if not isinstance(samples, list) or not samples:
        raise DatasetError("samples must be a non-empty list")
    return Dataset(
        root=root,
        task=str(d.get("task")),
        image_sizes={
            c: expect_numbers(sizes[c], 2, f"image_sizes.{c}", DatasetError, int) for c in CAMERAS
        },
        collection=expect_object(d.get("collection", {}), "collection", DatasetError),
        samples=[_sample(s, f"samples[{i}]") for i, s in enumerate(samples)],
    )
