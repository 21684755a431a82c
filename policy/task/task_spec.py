"""Task specification: the taught Object-Embodiment-Centric geometry of one insertion task.

A spec file (JSON, schema ``cm4rasse.task/2``) holds the key poses — home in the robot base frame
B (outside the workspace), grasp, bottleneck and goal in the task-board frame O — the
constrained part of the board pose (z, rx, ry), the unconstrained ranges ``S_uncon``, the
limits the planner and the skill graph use (``F_max``, ``E_th``, ``E_r``, ``F_z^max``), and the
part it was taught with: ``"part"`` names a built-in part (``peg``, ``gear``) or a part file
beside the spec (``NAME.part.json``, :mod:`workcell.parts`), and ``"part_sha256"`` is that
part's hash, so that a part changed after teaching is refused rather than silently used.
Loading validates every field and names the one that is wrong. A ``cm4rasse.task/1`` file (a
``fit`` block instead of a part) is read as its built-in part when the fit is that part's.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from workcell.errors import ConfigError
from workcell.maths.spatial import Pose
from workcell.parts import Part, PartError, builtin_part, load_part, part_json
from workcell.task_geometry import FitGeometry, TaskKind

SCHEMA = "cm4rasse.task/2"
OLD_SCHEMA = "cm4rasse.task/1"
#: A part file beside its spec: ``NAME.part.json``.
PART_SUFFIX = ".part.json"
KEY_POSES = ("home", "grasp", "bottleneck", "goal")


class SpecError(ConfigError):
    """A task spec file is malformed; the message names the field."""


@dataclass(frozen=True)
class Range:
    lo: float
    hi: float

    def __post_init__(self) -> None:
        if not self.lo <= self.hi:
            raise SpecError(f"range [{self.lo}, {self.hi}] has lo > hi")

    @property
    def centre(self) -> float:
        return (self.lo + self.hi) / 2.0

    def contains(self, v: float, margin: float = 0.0) -> bool:
        return self.lo - margin <= v <= self.hi + margin

    def sample(self, rng: np.random.Generator) -> float:
        return float(rng.uniform(self.lo, self.hi))


@dataclass(frozen=True)
class Unconstrained:
    """``S_uncon = [(x_min, x_max), (y_min, y_max), (rz_min, rz_max)]`` in the base frame."""

    x: Range
    y: Range
    rz: Range

    def contains(self, x: float, y: float, rz: float, margin: tuple[float, float] = (0, 0)) -> bool:
        """Whether ``(x, y, rz)`` lies in S_uncon grown by ``margin = (m, rad)``."""
        m, a = margin
        return self.x.contains(x, m) and self.y.contains(y, m) and self.rz.contains(rz, a)

    @property
    def bounds(self) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
        """``((x_min, x_max), (y_min, y_max), (rz_min, rz_max))``, as collection plans take it."""
        x, y, rz = self.x, self.y, self.rz
        return ((x.lo, x.hi), (y.lo, y.hi), (rz.lo, rz.hi))

    def sample(self, rng: np.random.Generator) -> tuple[float, float, float]:
        return self.x.sample(rng), self.y.sample(rng), self.rz.sample(rng)


@dataclass(frozen=True)
class TaskSpec:
    """One insertion task, as taught. Key poses: ``home`` in B, the others in O (xyz + rpy)."""

    name: str
    task: TaskKind
    key_poses: dict[str, Pose]
    z_con: float
    rx_con: float
    ry_con: float
    s_uncon: Unconstrained
    F_max: np.ndarray  # N (x, y, z), N·m (rx, ry, rz)
    E_th: tuple[float, float]  # (m, rad): reached-pose tolerance of c3 and c4
    E_r: np.ndarray  # error range of the base policy's goal (m, rad)
    fz_seat: float  # F_z^max of c4 (N)
    part: Part | None = None  # None: the built-in part of ``task``
    #: Where the spec names its part: a built-in's name, or a file name beside the spec.
    part_ref: str = ""

    def __post_init__(self) -> None:
        part = self.part or builtin_part(TaskKind(self.task))
        if part.kind is not TaskKind(self.task):
            raise SpecError(f"task {self.task} does not hold the bore where part {part.name} does")
        object.__setattr__(self, "part", part)
        object.__setattr__(self, "part_ref", self.part_ref or _ref(part))
        missing = [k for k in KEY_POSES if k not in self.key_poses]
        if missing:
            raise SpecError(f"key_poses lacks {', '.join(missing)}")
        for name, v in (("F_max", self.F_max), ("E_r", self.E_r)):
            a = np.asarray(v, dtype=float)
            if a.shape != (6,) or np.any(a <= 0) or not np.all(np.isfinite(a)):
                raise SpecError(f"{name} must be 6 positive numbers, got {v}")
            object.__setattr__(self, name, a)
        if self.fz_seat <= 0 or self.fz_seat >= self.F_max[2]:
            raise SpecError("fz_seat must be positive and below F_max[z]")
        if min(self.E_th) <= 0:
            raise SpecError("E_th must be positive")

    @property
    def resolved_part(self) -> Part:
        """``part`` as ``__post_init__`` resolved it: the given one or the built-in task's."""
        assert self.part is not None, "__post_init__ sets the part"
        return self.part

    @property
    def fit(self) -> FitGeometry:
        return self.resolved_part.fit

    def board_pose(self, x: float, y: float, rz: float) -> Pose:
        """Eq. 4: ``X_O = [x, y, z_con, rx_con, ry_con, rz]``."""
        return Pose.from_xyzrpy([x, y, self.z_con, self.rx_con, self.ry_con, rz])

    def in_base(self, name: str, X_O: Pose) -> Pose:
        """A key pose in the base frame, given the board pose (home is already in B)."""
        pose = self.key_poses[name]
        return pose if name == "home" else X_O @ pose

    # ------------------------------------------------------------------ file format
    def to_json(self) -> dict:
        return {
            "schema": SCHEMA,
            "name": self.name,
            "task": str(self.task),
            "key_poses": {
                k: {"frame": "base" if k == "home" else "board", "xyzrpy": _rounded(p.to_xyzrpy())}
                for k, p in self.key_poses.items()
            },
            "constrained": {"z": self.z_con, "rx": self.rx_con, "ry": self.ry_con},
            "s_uncon": {
                "x": [self.s_uncon.x.lo, self.s_uncon.x.hi],
                "y": [self.s_uncon.y.lo, self.s_uncon.y.hi],
                "rz": [self.s_uncon.rz.lo, self.s_uncon.rz.hi],
            },
            "F_max": self.F_max.tolist(),
            "E_th": {"position": self.E_th[0], "rotation": self.E_th[1]},
            "E_r": self.E_r.tolist(),
            "fz_seat": self.fz_seat,
            "part": self.part_ref,
            "part_sha256": self.resolved_part.digest,
        }

    def save(self, path: Path) -> None:
        """Write the spec to ``path``, and its part file beside it unless the part is built in."""
        path.parent.mkdir(parents=True, exist_ok=True)
        if self.part_ref.endswith(PART_SUFFIX):
            text = json.dumps(part_json(self.resolved_part), indent=2) + "\n"
            (path.parent / self.part_ref).write_text(text)
        path.write_text(json.dumps(self.to_json(), indent=2) + "\n")

    @staticmethod
    def from_json(d: dict, source: str = "spec", folder: Path | None = None) -> TaskSpec:
        """The spec of ``d``; a part file it names is read from ``folder`` (the spec's)."""
        try:
            return _parse(d, folder)
        except (SpecError, PartError) as e:
            raise SpecError(f"{source}: {e}") from None
        except (KeyError, TypeError, ValueError) as e:
            raise SpecError(f"{source}: malformed field ({type(e).__name__}: {e})") from None

    @staticmethod
    def load(path: Path) -> TaskSpec:
        try:
            d = json.loads(Path(path).read_text())
        except FileNotFoundError:
            raise SpecError(f"{path}: no such task spec") from None
        except json.JSONDecodeError as e:
            raise SpecError(f"{path}: not valid JSON ({e.msg} at line {e.lineno})") from None
        return TaskSpec.from_json(d, str(path), Path(path).parent)


def _rounded(v: np.ndarray) -> list[float]:
    return [round(float(x), 9) for x in v]


def _pose(d: dict, name: str) -> Pose:
    if name not in d:
        raise SpecError(f"key_poses lacks {name}")
    entry = d[name]
    want = "base" if name == "home" else "board"
    if entry.get("frame") != want:
        raise SpecError(f"key_poses.{name}.frame must be '{want}'")
    v = entry.get("xyzrpy")
    if not isinstance(v, list) or len(v) != 6 or not all(isinstance(x, int | float) for x in v):
        raise SpecError(f"key_poses.{name}.xyzrpy must be 6 numbers")
    if not all(math.isfinite(x) for x in v):
        raise SpecError(f"key_poses.{name}.xyzrpy must be finite")
    return Pose.from_xyzrpy(v)


def _ref(part: Part) -> str:
    """How a spec names ``part``: a built-in one by its name, another by its file's."""
    builtin = part.name in {str(t) for t in TaskKind} and part == builtin_part(TaskKind(part.name))
    return part.name if builtin else part.name + PART_SUFFIX


def _part(d: dict, task: TaskKind, folder: Path | None) -> tuple[Part, str]:
    """The part a spec names, and how it names it; a /1 spec's fit must be its built-in's."""
    if d["schema"] == OLD_SCHEMA:
        part = builtin_part(task)
        if FitGeometry(**d["fit"]) != part.fit:
            raise SpecError(
                f"a {OLD_SCHEMA} fit other than the built-in {task}'s builds nothing:"
                ' write the part as a part file and name it in "part"'
            )
        return part, part.name
    ref = d["part"]
    if not isinstance(ref, str) or "/" in ref or "\\" in ref:
        raise SpecError(
            f"part must be a built-in part's name or a file name beside the spec, got {ref!r}"
        )
    if ref.endswith(PART_SUFFIX):
        if folder is None:
            raise SpecError(f"part {ref!r} is a file, but this spec was not read from a folder")
        part = load_part(folder / ref)
    elif ref in {str(t) for t in TaskKind}:
        part = builtin_part(TaskKind(ref))
    else:
        raise SpecError(f"part must be peg, gear or a file NAME{PART_SUFFIX}, got {ref!r}")
    if d.get("part_sha256") != part.digest:
        raise SpecError(
            f"part {ref} changed since this task was taught (its sha256 is "
            f"{part.digest[:12]}…, the spec's {str(d.get('part_sha256'))[:12]}…): teach it again"
        )
    return part, ref


def _parse(d: dict, folder: Path | None = None) -> TaskSpec:
    if not isinstance(d, dict):
        raise SpecError("top level must be a JSON object")
    if d.get("schema") not in (SCHEMA, OLD_SCHEMA):
        raise SpecError(f"schema must be '{SCHEMA}', got {d.get('schema')!r}")
    task = d["task"]
    if task not in {str(t) for t in TaskKind}:
        raise SpecError(f"task must be one of {', '.join(map(str, TaskKind))}, got {task!r}")
    part, ref = _part(d, TaskKind(task), folder)
    s = d["s_uncon"]
    return TaskSpec(
        name=str(d["name"]),
        task=TaskKind(task),
        key_poses={k: _pose(d["key_poses"], k) for k in KEY_POSES},
        z_con=float(d["constrained"]["z"]),
        rx_con=float(d["constrained"]["rx"]),
        ry_con=float(d["constrained"]["ry"]),
        s_uncon=Unconstrained(Range(*s["x"]), Range(*s["y"]), Range(*s["rz"])),
        F_max=np.asarray(d["F_max"], dtype=float),
        E_th=(float(d["E_th"]["position"]), float(d["E_th"]["rotation"])),
        E_r=np.asarray(d["E_r"], dtype=float),
        fz_seat=float(d["fz_seat"]),
        part=part,
        part_ref=ref,
    )


def builtin_spec_path(task: TaskKind) -> Path:
    return Path(str(resources.files("policy.task") / "tasks" / f"{TaskKind(task)}.json"))


def load_builtin(task: TaskKind) -> TaskSpec:
    """The shipped spec of a built-in task (written by ``cm4rasse teach --builtin``)."""
    return TaskSpec.load(builtin_spec_path(task))


def find_task(tasks_dir: Path, name: str) -> tuple[TaskKind, Path | None]:
    """A task by name: a built-in one (``peg``, ``gear``: its shipped spec, ``None``) or one
    taught in ``tasks_dir`` (``HOME/tasks``, ``cm4rasse teach --part``): its kind and spec."""
    if name in {str(t) for t in TaskKind}:
        return TaskKind(name), None
    path = Path(tasks_dir) / f"{name}.json"
    if not name.replace("_", "").replace("-", "").isalnum() or not path.is_file():
        raise SpecError(
            f"no task {name!r}: peg, gear, or one taught in {tasks_dir} "
            "(cm4rasse teach --part FILE)"
        )
    return TaskSpec.load(path).task, path


def load_task(tasks_dir: Path | None, name: str) -> TaskSpec:
    """The spec of task ``name``: a built-in's, or the one taught in ``tasks_dir`` (None:
    built-ins only)."""
    if tasks_dir is None:
        return load_builtin(TaskKind(name))
    _, path = find_task(tasks_dir, name)
    return TaskSpec.load(path) if path else load_builtin(TaskKind(name))


def taught_tasks(tasks_dir: Path) -> list[dict]:
    """Every task a run can name: the built-ins, then those taught in ``tasks_dir`` (a spec
    that does not load is listed with its error)."""
    out = [{"name": str(t), "kind": str(t), "part": str(t), "builtin": True} for t in TaskKind]
    for path in sorted(Path(tasks_dir).glob("*.json")):
        if path.name.endswith(PART_SUFFIX) or path.stem in {str(t) for t in TaskKind}:
            continue
        try:
            spec = TaskSpec.load(path)
            out.append(
                {
                    "name": path.stem,
                    "kind": str(spec.task),
                    "part": spec.resolved_part.name,
                    "builtin": False,
                }
            )
        except SpecError as e:
            out.append({"name": path.stem, "error": str(e), "builtin": False})
    return out
