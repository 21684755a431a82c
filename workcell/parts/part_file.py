"""The part-and-board file (``cm4rasse.part/1``): a task's geometry as data.

A part file says what moves, what it fits into and what the board looks like, in millimetres
(what a person reads off a drawing)::

    {"format": "cm4rasse.part/1", "name": "peg", "bore_on": "board",
     "profile": {"shape": "circle", "diameter_mm": 7.986},
     "fit": {"clearance_mm": 0.114, "chamfer_mm": 0.8, "tip_chamfer_mm": 0.4, "depth_mm": 20},
     "part": {"length_mm": 60, "mass_kg": 0.03},
     "board": {"plate_mm": [180, 130, 25], "plate_centre_mm": [0, 30],
               "handle_mm": [40, 12, 30], "grasp_height_mm": 20, "insertion_mm": [0, 50],
               "mass_kg": 2.0, "friction": 0.5,
               "features": [{"shape": "disc", "size_mm": 24, "colour": "#d92619",
                             "at_mm": [-70, 30]}, …]}}

``bore_on`` says which side holds the bore: ``board`` (a peg into a hole in the board; the part
is the profile extruded to ``part.length_mm``) or ``part`` (a part with a bore onto the board's
shaft; the part is a ``hub`` around the bore on a toothed ``disk``). The bore's inner envelope
is the profile plus the clearance (``FitGeometry.hole_diameter``), the inserted body's hull is
the profile. :func:`parse_part` turns a file into the scene's dataclasses
(:class:`~workcell.task_geometry.FitGeometry`, ``SlaveGeometry``, ``BoardGeometry``) and refuses
one that cannot be built with one line naming the field; :func:`builtin_part` reads the shipped
ones (``workcell/parts/*.json``). A file's :func:`part_hash` is what a dataset records, so that a
part changed after a collection is detected.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path
from typing import Any, cast

from workcell.errors import ConfigError
from workcell.task_geometry import (
    HOLE_FLOOR,
    PROFILES,
    BoardGeometry,
    Feature,
    FitGeometry,
    Profile,
    SlaveGeometry,
    TaskKind,
    hole_opening,
)

FORMAT = "cm4rasse.part/1"
#: The 2F-85's full stroke (m): a grasped part must be narrower.
GRIPPER_STROKE = 0.085


class PartError(ConfigError):
    """A part file that cannot be read or built; the message names the field."""


@dataclass(frozen=True)
class Part:
    """One part file, parsed: the scene's geometry of its task, and the file's hash."""

    name: str
    kind: TaskKind  # PEG: the bore is in the board; GEAR: the bore is in the part
    fit: FitGeometry
    slave: SlaveGeometry
    board: BoardGeometry
    digest: str  # :func:`part_hash` of :func:`part_json`: the geometry's, not the file's layout


def part_hash(d: dict[str, Any]) -> str:
    """The sha256 of ``d`` as canonical JSON (sorted keys, no spaces); of :func:`part_json`,
    the same geometry has the same hash however its file spells it (``60`` or ``60.0``)."""
    canonical = json.dumps(d, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()


def _json_list(v: object) -> list[object] | None:
    """``v`` if it is a list (a JSON array: its items are anything JSON holds), else None."""
    return cast(list[object], v) if isinstance(v, list) else None


class _Fields:
    """Reads one JSON object's fields, each error naming the field's dotted path."""

    def __init__(self, d: object, path: str) -> None:
        if not isinstance(d, dict):
            raise PartError(f"{path or 'the file'} must be a JSON object")
        self.d: dict[str, Any] = d
        self.path = path

    def name(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def sub(self, key: str) -> _Fields:
        return _Fields(self.d.get(key), self.name(key))

    def number(self, key: str, lo: float, hi: float, default: float | None = None) -> float:
        """A number in ``[lo, hi]`` (``default`` when absent and not None)."""
        v = self.d.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise PartError(f"{self.name(key)} must be a number, got {v!r}")
        if not lo <= v <= hi:
            raise PartError(f"{self.name(key)} must be in [{lo:g}, {hi:g}], got {v:g}")
        return float(v)

    def numbers(self, key: str, n: int, lo: float, hi: float) -> tuple[float, ...]:
        v = self.d.get(key)
        items = _json_list(v)
        if items is None or len(items) != n:
            raise PartError(f"{self.name(key)} must be a list of {n} numbers, got {v!r}")
        return tuple(
            _Fields({"v": x}, f"{self.name(key)}[{i}]").number("v", lo, hi)
            for i, x in enumerate(items)
        )

    def choice(self, key: str, options: tuple[str, ...]) -> str:
        v = self.d.get(key)
        if v not in options:
            raise PartError(f"{self.name(key)} must be one of {', '.join(options)}, got {v!r}")
        return v

    def integer(self, key: str, lo: int, hi: int, default: int) -> int:
        v = self.d.get(key, default)
        if isinstance(v, float) and v.is_integer():
            v = int(v)  # 24.0 is 24
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise PartError(f"{self.name(key)} must be an integer in [{lo}, {hi}], got {v!r}")
        return v


def _colour(v: object, field: str) -> tuple[float, float, float, float]:
    """``[r, g, b]`` in [0, 1], or ``#rrggbb`` (a colour picker's), as an opaque RGBA tuple."""
    items = _json_list(v)
    if items is not None and len(items) == 3:
        r, g, b = (
            _Fields({"c": c}, f"{field}[{i}]").number("c", 0.0, 1.0) for i, c in enumerate(items)
        )
        return (r, g, b, 1.0)
    try:
        if isinstance(v, str) and len(v) == 7 and v[0] == "#":
            r, g, b = (int(v[i : i + 2], 16) / 255 for i in (1, 3, 5))
            return (r, g, b, 1.0)
    except ValueError:
        pass
    raise PartError(f"{field} must be [r, g, b] in [0, 1] or #rrggbb, got {v!r}")


def _feature(f: _Fields) -> Feature:
    return Feature(
        shape=f.choice("shape", ("disc", "square")),
        half=_m(f.number("size_mm", 5.0, 60.0) / 2),
        xy=_mm2(f.numbers("at_mm", 2, -500.0, 500.0)),
        rgba=_colour(f.d.get("colour"), f.name("colour")),
    )


def _m(mm: float) -> float:
    """Millimetres in metres, rounded to the nanometre: ``7.986`` mm is exactly ``0.007986``."""
    return round(mm / 1000.0, 12)


def _mm2(values: tuple[float, ...], scale: float = 1.0) -> tuple[float, float]:
    """Two millimetre values (``numbers(key, 2, …)``'s) in metres, times ``scale``."""
    x, y = values
    return _m(x * scale), _m(y * scale)


def _mm3(values: tuple[float, ...], scale: float = 1.0) -> tuple[float, float, float]:
    """Three millimetre values (``numbers(key, 3, …)``'s) in metres, times ``scale``."""
    x, y, z = values
    return _m(x * scale), _m(y * scale), _m(z * scale)


def _profile(profile: _Fields) -> tuple[float, Profile]:
    """The profile's x size (mm) and its shape: a circle's or a D's diameter, or a rectangle's
    width, with a rectangle's height or a D's flat (its distance from the axis)."""
    shape = profile.choice("shape", PROFILES)
    if shape == "rectangle":
        width = profile.number("width_mm", 2.0, 60.0)
        return width, Profile(shape, height=_m(profile.number("height_mm", 2.0, 60.0)))
    diameter = profile.number("diameter_mm", 2.0, 60.0)
    if shape == "circle":
        return diameter, Profile()
    flat = profile.number("flat_mm", 0.1 * diameter, 0.45 * diameter)
    return diameter, Profile(shape, flat=_m(flat))


def _fit(d: _Fields) -> FitGeometry:
    profile, fit = d.sub("profile"), d.sub("fit")
    diameter_mm, shape = _profile(profile)
    clearance_mm = fit.number("clearance_mm", -10.0, 2.0)
    diameter = _m(diameter_mm)
    if clearance_mm <= 0.0:
        raise PartError("fit.clearance_mm must be positive: the part would not fit its bore")
    tip = _m(fit.number("tip_chamfer_mm", 0.05, 1.0))
    if tip >= diameter / 4:
        raise PartError("fit.tip_chamfer_mm must be under a quarter of the profile's diameter")
    if shape.shape == "rectangle" and tip >= shape.height / 4:
        raise PartError("fit.tip_chamfer_mm must be under a quarter of the profile's height")
    return FitGeometry(
        profile=shape,
        hole_diameter=_m(diameter_mm + clearance_mm),
        peg_diameter=diameter,
        chamfer=_m(fit.number("chamfer_mm", 0.05, 1.0)),
        tip_chamfer=tip,
        depth=_m(fit.number("depth_mm", 15.0, 40.0)),
        facets=fit.integer("facets", 12, 96, 24),
    )


def _slave(kind: TaskKind, d: _Fields, fit: FitGeometry) -> SlaveGeometry:
    part = d.sub("part")
    mass = part.number("mass_kg", 0.005, 1.0)
    if kind is TaskKind.PEG:
        length = _m(part.number("length_mm", 20.0, 150.0))
        if length < fit.depth + 0.015:
            raise PartError("part.length_mm must leave ≥ 15 mm above the fit's depth to grasp")
        grasp = _m(part.number("grasp_mm", (fit.depth + 0.01) * 1e3, (length - 0.005) * 1e3))
        return SlaveGeometry(kind=kind, fit=fit, peg_length=length, mass=mass, grasp=grasp)
    hub, disk = part.sub("hub"), part.sub("disk")
    slave = SlaveGeometry(
        kind=kind,
        fit=fit,
        gear_hub_radius=_m(hub.number("radius_mm", 3.0, 45.0)),
        gear_hub_height=_m(hub.number("height_mm", 5.0, 60.0)),
        gear_disk_radius=_m(disk.number("radius_mm", 5.0, 60.0)),
        gear_disk_height=_m(disk.number("height_mm", 2.0, 30.0)),
        gear_teeth=disk.integer("teeth", 0, 120, 20),
        mass=mass,
    )
    lowest = (slave.gear_disk_height + 0.005) * 1e3
    slave = replace(slave, grasp=_m(part.number("grasp_mm", lowest, slave.length * 1e3)))
    if slave.gear_hub_radius < fit.hole_radius + fit.chamfer + 0.001:
        raise PartError("part.hub.radius_mm must leave a wall ≥ 1 mm around the bore and chamfer")
    if slave.gear_disk_radius <= slave.gear_hub_radius:
        raise PartError("part.disk.radius_mm must be larger than part.hub.radius_mm")
    if slave.length < fit.depth:
        raise PartError("part.hub.height_mm + part.disk.height_mm must reach the fit's depth")
    return slave


def _board(d: _Fields) -> BoardGeometry:
    b = d.sub("board")
    features = b.d.get("features")
    items = _json_list(features)
    if items is None or len(items) != 2:
        raise PartError("board.features must list two features (eq. 4 needs two)")
    first, second = (_feature(_Fields(f, f"board.features[{i}]")) for i, f in enumerate(items))
    return BoardGeometry(
        plate_half=_mm3(b.numbers("plate_mm", 3, 20.0, 400.0), 0.5),
        plate_centre_xy=_mm2(b.numbers("plate_centre_mm", 2, -200.0, 200.0)),
        handle_half=_mm3(b.numbers("handle_mm", 3, 5.0, 100.0), 0.5),
        grasp_height=_m(b.number("grasp_height_mm", 5.0, 100.0)),
        insertion_xy=_mm2(b.numbers("insertion_mm", 2, -200.0, 200.0)),
        features=(first, second),
        mass=b.number("mass_kg", 0.1, 20.0),
        friction=b.number("friction", 0.1, 1.5),
    )


def _inside(xy: Sequence[float], r: float, centre: Sequence[float], half: Sequence[float]) -> bool:
    """Whether the disc of radius ``r`` at ``xy`` lies within the rectangle ``centre ± half``."""
    return all(abs(p - c) + r <= h for p, c, h in zip(xy, centre, half, strict=False))


def _apart(xy: Sequence[float], r: float, half: Sequence[float]) -> bool:
    """Whether the disc of radius ``r`` at ``xy`` stays clear of the handle (``0 ± half``)."""
    dx, dy = (max(abs(p) - h, 0.0) for p, h in zip(xy, half, strict=False))
    return math.hypot(dx, dy) > r


def check_layout(
    kind: TaskKind, fit: FitGeometry, slave: SlaveGeometry, board: BoardGeometry
) -> None:
    """Refuse a part and board that cannot be built or grasped, naming the field: the grasped
    width within the gripper's stroke, the insertion structure (and, seated, the part's
    outline) on the plate and clear of the handle, the features on the plate, and a plate
    thick enough for a blind hole of the fit's depth."""
    if kind is TaskKind.GEAR and fit.profile.shape != "circle":
        raise PartError("profile.shape: a part with a bore (bore_on part) is round so far")
    outline = (
        fit.circumscribed_radius + fit.chamfer if kind is TaskKind.PEG else slave.gear_disk_radius
    )
    grasped = fit.grasped_width if kind is TaskKind.PEG else 2 * slave.gear_hub_radius
    if grasped > GRIPPER_STROKE - 0.005:
        raise PartError(
            f"profile: a part {grasped * 1e3:g} mm wide does not fit the gripper's "
            f"{GRIPPER_STROKE * 1e3:g} mm stroke with 5 mm to spare"
        )
    structure = hole_opening(fit) if kind is TaskKind.PEG else outline
    if not _inside(board.insertion_xy, structure, board.plate_centre_xy, board.plate_half):
        raise PartError("board.insertion_mm: the insertion structure does not fit on the plate")
    if not _apart(board.insertion_xy, max(outline, structure) + 0.002, board.handle_half):
        raise PartError("board.insertion_mm: the bore or the seated part would cut the handle")
    for i, f in enumerate(board.features):
        if not _inside(f.xy, f.half * math.sqrt(2), board.plate_centre_xy, board.plate_half):
            raise PartError(f"board.features[{i}].at_mm: the feature is not on the plate")
    if kind is TaskKind.PEG and board.plate_top - HOLE_FLOOR < fit.depth:
        raise PartError("board.plate_mm: the plate is thinner than the fit's depth plus its floor")


def parse_part(d: object) -> Part:
    """The part of the JSON object ``d``; :class:`PartError` naming the first bad field."""
    f = _Fields(d, "")
    if f.d.get("format") != FORMAT:
        raise PartError(f"format must be {FORMAT!r}, got {f.d.get('format')!r}")
    name = f.d.get("name")
    if not isinstance(name, str) or not name.replace("_", "").replace("-", "").isalnum():
        raise PartError(f"name must be letters, digits, - and _, got {name!r}")
    kind = {"board": TaskKind.PEG, "part": TaskKind.GEAR}[f.choice("bore_on", ("board", "part"))]
    try:
        fit = _fit(f)
        slave, board = _slave(kind, f, fit), _board(f)
    except PartError:
        raise
    except ConfigError as e:  # a bound the geometry itself checks (e.g. a D's flat)
        raise PartError(str(e)) from None
    check_layout(kind, fit, slave, board)
    part = Part(name, kind, fit, slave, board, digest="")
    return replace(part, digest=part_hash(part_json(part)))


def load_part(path: Path) -> Part:
    """The part file at ``path``; :class:`PartError` (with the path) for any fault."""
    try:
        d = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise PartError(f"{path}: no such part file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise PartError(f"{path}: not valid JSON ({e})") from None
    try:
        return parse_part(d)
    except PartError as e:
        raise PartError(f"{path}: {e}") from None


def builtin_part_path(name: str) -> Path:
    return Path(str(resources.files("workcell.parts") / f"{name}.json"))


#: The shipped part files: the paper's two tasks, and two that need the part's orientation.
BUILTIN_PARTS = ("peg", "gear", "key", "dshaft")


@functools.cache
def builtin_part(name: str) -> Part:
    """The shipped part file ``name`` (a built-in task's, e.g. ``TaskKind.PEG``)."""
    if str(name) not in BUILTIN_PARTS:
        raise PartError(f"no built-in part {name!r}: one of {', '.join(BUILTIN_PARTS)}")
    return load_part(builtin_part_path(str(name)))


def part_json(part: Part) -> dict[str, Any]:
    """The file of ``part`` (what :func:`parse_part` reads back to the same geometry)."""
    fit, slave, board = part.fit, part.slave, part.board
    mm: Callable[[float], float] = lambda v: round(v * 1000.0, 6)  # noqa: E731 - one conversion, used throughout
    body: dict[str, Any]
    if part.kind is TaskKind.PEG:
        body = {"length_mm": mm(slave.peg_length), "grasp_mm": mm(slave.grasp_depth)}
        body["mass_kg"] = slave.mass
    else:
        body = {
            "hub": {"radius_mm": mm(slave.gear_hub_radius), "height_mm": mm(slave.gear_hub_height)},
            "disk": {
                "radius_mm": mm(slave.gear_disk_radius),
                "height_mm": mm(slave.gear_disk_height),
                "teeth": slave.gear_teeth,
            },
            "grasp_mm": mm(slave.grasp_depth),
            "mass_kg": slave.mass,
        }
    return {
        "format": FORMAT,
        "name": part.name,
        "bore_on": "board" if part.kind is TaskKind.PEG else "part",
        "profile": _profile_json(fit, mm),
        "fit": {
            "clearance_mm": mm(fit.gap),
            "chamfer_mm": mm(fit.chamfer),
            "tip_chamfer_mm": mm(fit.tip_chamfer),
            "depth_mm": mm(fit.depth),
            "facets": fit.facets,
        },
        "part": body,
        "board": {
            "plate_mm": [mm(2 * h) for h in board.plate_half],
            "plate_centre_mm": [mm(x) for x in board.plate_centre_xy],
            "handle_mm": [mm(2 * h) for h in board.handle_half],
            "grasp_height_mm": mm(board.grasp_height),
            "insertion_mm": [mm(x) for x in board.insertion_xy],
            "mass_kg": board.mass,
            "friction": board.friction,
            "features": [
                {
                    "shape": f.shape,
                    "size_mm": mm(2 * f.half),
                    "colour": list(f.rgba[:3]),
                    "at_mm": [mm(x) for x in f.xy],
                }
                for f in board.features
            ],
        },
    }


def _profile_json(fit: FitGeometry, mm: Callable[[float], float]) -> dict[str, Any]:
    shape = fit.profile.shape
    if shape == "rectangle":
        return {
            "shape": shape,
            "width_mm": mm(fit.peg_diameter),
            "height_mm": mm(fit.profile.height),
        }
    d = {"shape": shape, "diameter_mm": mm(fit.peg_diameter)}
    return d if shape == "circle" else {**d, "flat_mm": mm(fit.profile.flat)}
