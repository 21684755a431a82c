"""Task geometry of the two insertion tasks, built from collision primitives.

MuJoCo collides a mesh as its convex hull, so a round hole cannot be one mesh. A bore is built
here as a ring of boxes: ``n`` boxes whose inner faces lie at distance ``r`` from the axis form a
regular n-gon with inscribed radius ``r`` (the intersection of their half-spaces). A centred
cylinder of radius ``ρ`` is ``r − ρ`` from each flat and ``r/cos(π/n) − ρ`` from each corner, but
it touches the two flats beside a corner before it gets there: its axis moves within a regular
n-gon of apothem ``r − ρ``, so its diametral free play is ``2(r − ρ)`` across the flats and
``2(r − ρ)/cos(π/n)`` across the corners (``FitGeometry.largest_play``, :class:`AxisPolygon`;
measured in the scene by ``workcell.probes.probe_play``). Boxes are made wide enough to
overlap, so there is no gap behind the inner face either.
A chamfer is a second ring of boxes tilted by 45°.

Everything here is pure geometry (dataclasses and lists of primitives); ``scene.py`` turns the
primitives into MjSpec geoms.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from workcell.errors import ConfigError
from workcell.maths.spatial import quat_to_matrix


class TaskKind(StrEnum):
    """The two built-in insertion tasks."""

    PEG = "peg"
    GEAR = "gear"


@dataclass(frozen=True)
class Box:
    """A box primitive: centre, orientation (MuJoCo quaternion w, x, y, z) and half extents."""

    pos: tuple[float, float, float]
    quat: tuple[float, float, float, float]
    half: tuple[float, float, float]


PROFILES = ("circle", "rectangle", "d")


@dataclass(frozen=True)
class Profile:
    """The inserted side's cross-section about its axis, in its own frame (x, y): a ``circle``
    of the fit's ``peg_diameter``; a ``rectangle``, ``peg_diameter`` along x by ``height`` along
    y; or a ``d``, a circle of ``peg_diameter`` cut by a flat at ``x = flat``. The bore is the
    profile grown by half the fit's clearance on every side."""

    shape: str = "circle"
    height: float = 0.0
    flat: float = 0.0


@dataclass(frozen=True)
class FitGeometry:
    """The clearance fit shared by both tasks (Factory-class: 8.1 mm hole, 7.986 mm peg)."""

    hole_diameter: float = 0.0081
    peg_diameter: float = 0.007986
    chamfer: float = 0.0008
    tip_chamfer: float = 0.0004
    depth: float = 0.020
    facets: int = 24
    profile: Profile = field(default_factory=Profile)

    def __post_init__(self) -> None:
        shape, r = self.profile.shape, self.peg_radius
        if shape not in PROFILES:
            raise ConfigError(f"profile must be one of {', '.join(PROFILES)}, got {shape!r}")
        if shape == "rectangle" and not 0.0 < self.profile.height:
            raise ConfigError("a rectangular profile needs a positive height")
        if shape == "d" and not 0.2 * r <= self.profile.flat < r - self.tip_chamfer:
            raise ConfigError("a D profile's flat must lie between 0.2 r and r minus the chamfer")
        if self.peg_diameter >= self.hole_diameter:
            raise ConfigError("peg_diameter must be smaller than hole_diameter")
        if not 0.0 < self.chamfer <= 0.001 or not 0.0 < self.tip_chamfer <= 0.001:
            raise ConfigError("chamfers must be in (0, 1] mm")
        if self.depth < 0.015:
            raise ConfigError("insertion depth must be at least 15 mm")
        if self.facets < 12:
            raise ConfigError("a bore needs at least 12 facets to be round enough")

    @property
    def gap(self) -> float:
        """Declared diametral clearance: hole diameter (across the bore's flats) minus peg
        diameter."""
        return self.hole_diameter - self.peg_diameter

    @property
    def lead_in(self) -> float:
        """Largest lateral misalignment the chamfers can still guide in: both 45° chamfers (on
        the hole or bore, and on the tip of the peg or shaft) plus the radial clearance."""
        return self.chamfer + self.tip_chamfer + (self.hole_radius - self.peg_radius)

    @property
    def hole_radius(self) -> float:
        return self.hole_diameter / 2.0

    @property
    def peg_radius(self) -> float:
        return self.peg_diameter / 2.0

    @property
    def largest_play(self) -> float:
        """Largest diametral free play of the part in its bore at its own orientation: for the
        round part, across two opposite corners of the n-gon its axis moves in, ``gap / cos(π/n)``
        (module docstring); otherwise the exact maximum over directions (:class:`AxisPolygon`),
        e.g. ``√2 gap`` across a rectangle's corners."""
        if self.profile.shape == "circle":
            return self.gap / math.cos(math.pi / self.facets)
        return self.axis_polygon().largest_play()

    @property
    def grasped_width(self) -> float:
        """The part's width across the fingers (its y extent)."""
        shape = self.profile.shape
        return self.profile.height if shape == "rectangle" else self.peg_diameter

    @property
    def hole_extent(self) -> float:
        """The bore's largest half extent along x or y (its radius, if round)."""
        if self.profile.shape == "rectangle":
            return max(self.hole_radius, (self.profile.height + self.gap) / 2.0)
        return self.hole_radius

    @property
    def circumscribed_radius(self) -> float:
        """The radius of the smallest circle about the axis that holds the part's profile."""
        if self.profile.shape == "rectangle":
            return math.hypot(self.peg_diameter, self.profile.height) / 2.0
        return self.peg_radius

    def hole_flats(self) -> list[tuple[float, float]]:
        """The bore as flats ``(angle, distance)``: the half-planes ``n(angle)·p ≤ distance``
        whose intersection is the free space, the profile grown by half the clearance. A round
        bore is the regular ``facets``-gon of inscribed radius ``hole_radius``; a D's adds its
        flat; a rectangle's has four."""
        half_gap = self.gap / 2.0
        if self.profile.shape == "rectangle":
            w, h = self.hole_radius, self.profile.height / 2.0 + half_gap
            return [(0.0, w), (math.pi / 2, h), (math.pi, w), (1.5 * math.pi, h)]
        ring = regular_flats(self.hole_radius, self.facets)
        return ring + ([(0.0, self.profile.flat + half_gap)] if self.profile.shape == "d" else [])

    def support(self, n: np.ndarray) -> float:
        """The part's support along the unit vector ``n`` (its profile's farthest extent)."""
        if self.profile.shape == "circle":
            return self.peg_radius
        return float(np.max(self.outline() @ np.asarray(n)[:2]))

    def outline(self, inset: float = 0.0, k: int = 96) -> np.ndarray:
        """The part's profile as a convex polygon (m × 2), shrunk by ``inset`` on every side
        (its chamfered tip); a circle's ``k`` points lie on it (96: within 3 µm of the circle
        for a 10 mm D)."""
        r, shape = self.peg_radius - inset, self.profile.shape
        if shape == "rectangle":
            hx, hy = r, self.profile.height / 2.0 - inset
            return np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
        a = 2.0 * math.pi * np.arange(k) / k
        circle = np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
        if shape == "circle":
            return circle
        f = self.profile.flat - inset
        y = math.sqrt(r * r - f * f)
        return np.concatenate([circle[circle[:, 0] < f], [[f, y], [f, -y]]])

    def axis_polygon(self) -> AxisPolygon:
        """Where the part's axis can be in the bore (translation, at the bore's orientation)."""
        normals = np.array([[math.cos(a), math.sin(a)] for a, _ in self.hole_flats()])
        offsets = np.array(
            [d - self.support(n) for (_, d), n in zip(self.hole_flats(), normals, strict=True)]
        )
        return AxisPolygon(normals, offsets)


def _quat_z(angle: float) -> np.ndarray:
    return np.array([math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2)])


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def _xyz(v: Iterable[float]) -> tuple[float, float, float]:
    """A position's three numbers as Python floats."""
    x, y, z = (float(c) for c in v)
    return x, y, z


def _wxyz(q: Iterable[float]) -> tuple[float, float, float, float]:
    """A quaternion's four numbers as Python floats."""
    w, x, y, z = (float(c) for c in q)
    return w, x, y, z


def regular_flats(distance: float, facets: int) -> list[tuple[float, float]]:
    """The flats ``(angle, distance)`` of a regular ``facets``-gon of inscribed radius
    ``distance``, the first facing +x."""
    return [(2.0 * math.pi * k / facets, distance) for k in range(facets)]


def ring_boxes(
    r_inner: float, r_outer: float, z_low: float, z_high: float, facets: int
) -> list[Box]:
    """Boxes whose inner faces form a regular ``facets``-gon of inscribed radius ``r_inner``.

    The ring spans radii ``[r_inner, r_outer]`` and heights ``[z_low, z_high]`` in the frame of
    the structure (axis = z). Each box is as wide as the n-gon's side at ``r_outer``, so the
    boxes overlap and leave no gap at any radius.
    """
    flats = regular_flats(r_inner, facets)
    return flat_boxes(flats, r_outer, z_low, z_high, r_outer * math.tan(math.pi / facets))


def flat_boxes(
    flats: list[tuple[float, float]],
    r_outer: float,
    z_low: float,
    z_high: float,
    half_tangential: float,
) -> list[Box]:
    """One box per flat ``(angle, distance)``: its inner face on the line ``n(angle)·p =
    distance``, reaching out to ``r_outer`` and ``half_tangential`` either side along the flat.
    Each box lies beyond its own flat, so none enters the free space (their intersection)."""
    if not z_low < z_high or any(not 0.0 < d < r_outer for _, d in flats):
        raise ConfigError("a ring needs 0 < r_inner < r_outer and z_low < z_high")
    half_height = (z_high - z_low) / 2.0
    boxes: list[Box] = []
    for a, d in flats:
        half_radial = (r_outer - d) / 2.0
        r_mid = d + half_radial
        pos = (r_mid * math.cos(a), r_mid * math.sin(a), z_low + half_height)
        boxes.append(Box(_xyz(pos), _wxyz(_quat_z(a)), (half_radial, half_tangential, half_height)))
    return boxes


def chamfer_boxes(
    r_inner: float, chamfer: float, z_edge: float, facets: int, opens_up: bool
) -> list[Box]:
    """A 45° chamfer ring: the cone from radius ``r_inner`` at ``z_edge`` to ``r_inner + chamfer``.

    ``opens_up`` puts the wide end above ``z_edge`` (a hole entrance on a top face); otherwise
    the wide end is below (the entrance of a bore at the bottom of a gear). The boxes lie outside
    the cone, never inside ``r_inner`` and never beyond the face they chamfer.
    """
    flats = regular_flats(r_inner, facets)
    half_tangential = (r_inner + 2.0 * chamfer) * math.tan(math.pi / facets)
    return flat_chamfer_boxes(flats, chamfer, z_edge, opens_up, half_tangential)


def flat_chamfer_boxes(
    flats: list[tuple[float, float]],
    chamfer: float,
    z_edge: float,
    opens_up: bool,
    half_tangential: float,
) -> list[Box]:
    """A 45° chamfer on each flat ``(angle, distance)``: the face from the flat's line at
    ``z_edge`` to ``chamfer`` beyond it, ``half_tangential`` long either side; each box lies
    beyond its own tilted face (:func:`chamfer_boxes`)."""
    if chamfer <= 0.0:
        raise ConfigError("chamfer must be positive")
    face_half = chamfer * math.sqrt(2.0) / 2.0
    thick_half = chamfer / 2.0
    s = 1.0 if opens_up else -1.0
    # In the (r, z) plane the face runs from (d, z_edge) to (d + c, z_edge + s c); the
    # material is on the side of the outward normal (1, -s)/√2.
    normal = np.array([1.0, -s]) / math.sqrt(2.0)
    tilt = s * math.pi / 4.0  # about the tangential (local y) axis: local x → normal
    q_tilt = np.array([math.cos(tilt / 2), 0.0, math.sin(tilt / 2), 0.0])
    boxes: list[Box] = []
    for a, d in flats:
        face_mid = np.array([d + chamfer / 2.0, z_edge + s * chamfer / 2.0])
        centre_rz = face_mid + normal * thick_half
        pos = (centre_rz[0] * math.cos(a), centre_rz[0] * math.sin(a), centre_rz[1])
        quat = _quat_mul(_quat_z(a), q_tilt)
        boxes.append(Box(_xyz(pos), _wxyz(quat), (thick_half, half_tangential, face_half)))
    return boxes


@dataclass(frozen=True)
class Bore:
    """A bore's boxes in two parts: ``walls``, the straight ring beyond the chamfer, and
    ``mouth``, the entrance: the chamfer and the ring around it."""

    walls: list[Box]
    mouth: list[Box]

    @property
    def boxes(self) -> list[Box]:
        return self.walls + self.mouth

    def shifted(self, xy: tuple[float, float]) -> Bore:
        """The same bore moved by ``xy`` in the plane."""
        return Bore(_shifted(self.walls, xy), _shifted(self.mouth, xy))


def _shifted(boxes: list[Box], xy: tuple[float, float]) -> list[Box]:
    return [Box((b.pos[0] + xy[0], b.pos[1] + xy[1], b.pos[2]), b.quat, b.half) for b in boxes]


def bore(
    fit: FitGeometry,
    r_outer: float,
    z_entry: float,
    length: float,
    entry_up: bool,
    chamfer: float | None = None,
) -> Bore:
    """A chamfered round bore of ``length`` whose entrance face is at height ``z_entry``.

    ``entry_up``: the bore goes down from a top face (a hole in a board); otherwise it goes up
    from a bottom face (the bore of a gear). ``chamfer``: the lead-in, if not the fit's.
    """
    r, c, n = fit.hole_radius, fit.chamfer if chamfer is None else chamfer, fit.facets
    s = 1.0 if entry_up else -1.0
    z_chamfer_end = z_entry - s * c
    z_far = z_entry - s * length
    lo_wall, hi_wall = sorted((z_chamfer_end, z_far))
    lo_top, hi_top = sorted((z_entry, z_chamfer_end))
    if fit.profile.shape != "circle":
        flats = fit.hole_flats()
        wide = [(a, d + c) for a, d in flats]
        return Bore(
            walls=flat_boxes(flats, r_outer, lo_wall, hi_wall, r_outer),
            mouth=flat_boxes(wide, r_outer, lo_top, hi_top, r_outer)
            + flat_chamfer_boxes(flats, c, z_chamfer_end, entry_up, r_outer),
        )
    return Bore(
        walls=ring_boxes(r, r_outer, lo_wall, hi_wall, n),
        mouth=ring_boxes(r + c, r_outer, lo_top, hi_top, n)
        + chamfer_boxes(r, c, z_chamfer_end, n, opens_up=entry_up),
    )


@dataclass(frozen=True)
class AxisPolygon:
    """Where the axis of a round part can be in a bore: ``normals @ c ≤ offsets``.

    A bore's upright wall boxes overlap, so the free space around its axis is the intersection
    of their inner faces' half-planes ``n_i·x ≤ h_i``; a round part of radius ``ρ`` fits with
    its axis at ``c`` iff ``n_i·c ≤ h_i − ρ`` for every wall (its configuration space), and these
    are the polygon's half-planes. ``normals`` (k × 2) point outward; ``offsets`` (k).
    """

    normals: np.ndarray
    offsets: np.ndarray

    @staticmethod
    def of(walls: list[Box], support: float | Callable[[np.ndarray], float]) -> AxisPolygon:
        """The polygon of a part in the ring ``walls`` (each wall's local x is its outward
        radial axis, as :func:`flat_boxes` builds them; ``h_i = n_i·pos − half_x``);
        ``support``: the part's radius, or its extent along a wall's normal
        (:meth:`FitGeometry.support`)."""
        extent: Callable[[np.ndarray], float] = (
            support if callable(support) else (lambda _n: support)
        )
        axes = np.array([quat_to_matrix(np.array(b.quat))[:, 0] for b in walls])
        if np.abs(axes[:, 2]).max() > 1e-9:
            raise ConfigError("a bore's wall boxes must be upright")
        normals = axes[:, :2] / np.linalg.norm(axes[:, :2], axis=1, keepdims=True)
        faces = np.array([n @ b.pos[:2] - b.half[0] for n, b in zip(normals, walls, strict=True)])
        return AxisPolygon(normals, faces - np.array([extent(n) for n in normals]))

    def travel(self, angle: float) -> float:
        """Free travel (m) of the centred axis along ``angle`` (rad) to its first wall:
        ``min over n_i·u > 0 of offset_i / (n_i·u)``."""
        reach = self.normals @ np.array([math.cos(angle), math.sin(angle)])
        ahead = reach > 1e-12
        return float(np.min(self.offsets[ahead] / reach[ahead]))

    def play(self, angle: float) -> float:
        """Diametral free play along ``angle``: ``travel(θ) + travel(θ + π)``."""
        return self.travel(angle) + self.travel(angle + math.pi)

    def vertices(self) -> np.ndarray:
        """The polygon's corners: where two walls' lines cross within every other wall (a wall
        that never bounds the polygon, as the ring's flats behind a D's flat, makes none)."""
        n, h = self.normals, self.offsets
        corners: list[np.ndarray] = []
        for i in range(len(n)):
            for j in range(i):
                pair = np.stack([n[i], n[j]])
                if abs(np.linalg.det(pair)) < 1e-9:
                    continue  # parallel walls
                v = np.linalg.solve(pair, [h[i], h[j]])
                if np.all(n @ v <= h + 1e-12):
                    corners.append(v)
        return np.array(corners)

    def largest_play(self) -> float:
        """The largest :meth:`play` over all directions, exactly. Each wall's travel is
        ``offset / cos(θ − φ_i)``, convex in θ, so the play is convex between the polygon's
        vertex directions (of either sign) and is largest at a vertex."""
        return max(self.play(math.atan2(v[1], v[0])) for v in self.vertices())


def frustum_vertices(
    r_top: float, r_bottom: float, z_top: float, z_bottom: float, n: int = 32
) -> np.ndarray:
    """Vertices of a truncated cone (a convex mesh: MuJoCo's hull collision is exact for it)."""
    a = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    top = np.stack([r_top * np.cos(a), r_top * np.sin(a), np.full(n, z_top)], axis=1)
    bottom = np.stack([r_bottom * np.cos(a), r_bottom * np.sin(a), np.full(n, z_bottom)], axis=1)
    return np.concatenate([top, bottom])


#: A blind hole's floor (m) under the bore, and the least half side (m) of the square opening
#: in the plate that the bore's ring of boxes fills.
HOLE_FLOOR, HOLE_OPENING = 0.005, 0.012


def hole_opening(fit: FitGeometry) -> float:
    """Half side of the plate's square opening for ``fit``'s hole: ``HOLE_OPENING``, or wider
    for a hole whose chamfer would come within 4 mm of it."""
    return max(HOLE_OPENING, fit.hole_extent + fit.chamfer + 0.004)


@dataclass(frozen=True)
class Feature:
    """A visual feature on the board's top face (eq. 4 finds rz from two): a ``disc`` of
    radius ``half`` or a ``square`` of half side ``half``, 6 mm tall, centred at ``xy`` in O."""

    shape: str
    half: float
    xy: tuple[float, float]
    rgba: tuple[float, float, float, float]

    def __post_init__(self) -> None:
        if self.shape not in ("disc", "square") or not 0.0 < self.half <= 0.05:
            raise ConfigError("a feature is a disc or a square of half size in (0, 50] mm")


#: The two features of the built-in boards: a red disc and a blue square, 70 mm either side.
DEFAULT_FEATURES = (
    Feature("disc", 0.012, (-0.07, 0.03), (0.85, 0.15, 0.12, 1.0)),
    Feature("square", 0.011, (0.07, 0.03), (0.12, 0.3, 0.85, 1.0)),
)


@dataclass(frozen=True)
class BoardGeometry:
    """The task board, in the board frame O (origin at the handle's grasp point, x along the board).

    The plate lies on the table; the handle is a bar grasped across its thickness (y); two
    distinct ``features`` give rz by eq. 4; the insertion structure (hole or shaft) sits at
    ``insertion_xy``.
    """

    plate_half: tuple[float, float, float] = (0.09, 0.065, 0.0125)
    plate_centre_xy: tuple[float, float] = (0.0, 0.03)
    handle_half: tuple[float, float, float] = (0.02, 0.006, 0.015)
    grasp_height: float = 0.02  # grasp point above the plate top (handle is 30 mm tall)
    features: tuple[Feature, Feature] = DEFAULT_FEATURES
    insertion_xy: tuple[float, float] = (0.0, 0.05)
    mass: float = 2.0
    friction: float = 0.5

    @property
    def plate_top(self) -> float:
        """Height of the plate's top face above the table."""
        return 2.0 * self.plate_half[2]

    @property
    def z_con(self) -> float:
        """Constrained height of the board frame origin above the table (eq. 4's ``z_con``)."""
        return self.plate_top + self.grasp_height

    @property
    def sliding_force(self) -> float:
        """Lateral force (N) at which the free board starts to slide: Coulomb ``μ m g``."""
        return self.friction * self.mass * 9.81


@dataclass(frozen=True)
class SlaveGeometry:
    """The grasped object: a peg (cylinder) or a gear (hub + toothed disk around a bore)."""

    kind: TaskKind
    fit: FitGeometry = field(default_factory=FitGeometry)
    peg_length: float = 0.06
    gear_hub_radius: float = 0.010
    gear_hub_height: float = 0.018
    gear_disk_radius: float = 0.024
    gear_disk_height: float = 0.008
    gear_teeth: int = 20
    mass: float = 0.03
    #: Where the fingers hold it: the leading face's distance (m) beyond the TCP (None: 46 mm
    #: for the peg, 14 mm below its top; 22 mm for the gear, 4 mm below the hub's top).
    grasp: float | None = None

    @property
    def grasp_depth(self) -> float:
        if self.grasp is not None:
            return self.grasp
        return 0.046 if self.kind is TaskKind.PEG else 0.022

    @property
    def length(self) -> float:
        if self.kind is TaskKind.PEG:
            return self.peg_length
        return self.gear_hub_height + self.gear_disk_height


@dataclass(frozen=True)
class HolderGeometry:
    """A parking holder for the slave object on the table, near home and outside the workspace
    (and out of the eye-to-hand camera's view): a square pedestal of half side ``half`` whose
    top is at ``height``, carrying a sleeve ``clearance`` wider than the peg and ``depth`` deep,
    or a post ``clearance`` narrower than the gear's bore and ``depth`` long; ``lead`` is the
    sleeve's 45° funnel and the post's tip chamfer, which take an object held a few millimetres
    off to one side. A parked object's frame (its leading face centre) rests at
    ``(x, y, height)``, axis up."""

    xy: tuple[float, float] = (0.30, -0.42)
    height: float = 0.04
    half: float = 0.03
    clearance: float = 0.002
    depth: float = 0.02
    lead: float = 0.0025

    def __post_init__(self) -> None:
        if not 0.0002 <= self.clearance <= 0.003 or not 0.0 < self.lead <= 0.003:
            raise ConfigError("holder: clearance in [0.2, 3] mm, lead in (0, 3] mm")
        if not 0.01 <= self.depth <= 0.025 or not 0.01 <= self.height <= 0.2:
            raise ConfigError("holder: depth in [10, 25] mm, height in [10, 200] mm")

    def sleeve(self, fit: FitGeometry) -> FitGeometry:
        """The peg's sleeve as a (loose) round fit around the part's profile: built as the
        board's hole is (:func:`bore`)."""
        diameter = 2.0 * fit.circumscribed_radius
        return FitGeometry(
            hole_diameter=diameter + self.clearance,
            peg_diameter=diameter,
            tip_chamfer=fit.tip_chamfer,
        )

    def post_radius(self, fit: FitGeometry) -> float:
        return fit.hole_radius - self.clearance / 2.0
