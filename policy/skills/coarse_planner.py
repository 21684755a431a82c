"""Coarse operation planning (eq. 6, 7): minimum-jerk trajectories and compliance parameters.

    π_H^cf ~ (τ_cf(t), K_cf)                                                          (eq. 6)
    W = E_r + |X_E^m − X_E^g|,   K_cr = F_max · diag(W)⁻¹,   π_H^cr ~ (τ_cr(t), K_cr)     (eq. 7)

The contact-free trajectory goes home → above the bottleneck → bottleneck (the via point keeps
the held object clear of the board's handle and features); the contact-rich one goes slowly from
the bottleneck past the goal by the depth that makes the spring K_cr press with the seating
force once the object bottoms out. Everything here is pure math on poses and arrays.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from workcell.errors import ConfigError
from workcell.maths.spatial import Pose, rotvec_to_matrix

Vec6 = tuple[float, float, float, float, float, float]


def min_jerk(s: float) -> float:
    """Minimum-jerk time scaling ``10 s³ − 15 s⁴ + 6 s⁵`` on ``s ∈ [0, 1]`` (clamped)."""
    s = min(1.0, max(0.0, s))
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


def interpolate(a: Pose, b: Pose, s: float, e: np.ndarray | None = None) -> Pose:
    """Straight line in position, geodesic in orientation, at fraction ``s``; ``e`` is
    ``a.error_to(b)`` if the caller has it."""
    e = a.error_to(b) if e is None else e
    return Pose(a.p + s * e[:3], rotvec_to_matrix(s * e[3:]) @ a.R)


@dataclass(frozen=True)
class Segment:
    """One minimum-jerk motion from ``start`` to ``goal`` over ``duration`` seconds."""

    start: Pose
    goal: Pose
    duration: float

    @cached_property
    def error(self) -> np.ndarray:
        """``start.error_to(goal)``, once per segment rather than once per 120 Hz tick."""
        return self.start.error_to(self.goal)

    def at(self, t: float) -> Pose:
        return interpolate(self.start, self.goal, min_jerk(t / self.duration), self.error)


@dataclass(frozen=True)
class Trajectory:
    """Segments played one after the other; holds the last pose afterwards."""

    segments: tuple[Segment, ...]

    @property
    def duration(self) -> float:
        return sum(s.duration for s in self.segments)

    @property
    def end(self) -> Pose:
        return self.segments[-1].goal

    def at(self, t: float) -> Pose:
        for seg in self.segments:
            if t <= seg.duration:
                return seg.at(t)
            t -= seg.duration
        return self.end


def min_jerk_duration(a: Pose, b: Pose, peak_speed: float, min_duration: float) -> float:
    """Duration whose peak speed is ``peak_speed``: a minimum-jerk profile peaks at 1.875 d/T."""
    distance = float(np.linalg.norm(b.p - a.p))
    return max(min_duration, 1.875 * distance / peak_speed)


def exploration_space(E_r: np.ndarray, X_m: Pose, X_g: Pose) -> np.ndarray:
    """Eq. 7: ``W = E_r + |X_E^m − X_E^g|`` per axis (m for x, y, z; rad for rx, ry, rz)."""
    return np.asarray(E_r, dtype=float) + np.abs(X_g.error_to(X_m))


def contact_rich_stiffness(F_max: np.ndarray, W: np.ndarray) -> np.ndarray:
    """Eq. 7: ``K_cr = F_max · diag(W)⁻¹``: a safe wrench moves the tool at most across W."""
    w = np.asarray(W, dtype=float)
    if np.any(w <= 0):
        raise ConfigError("every axis of the exploration space W must be positive")
    return np.asarray(F_max, dtype=float) / w


@dataclass(frozen=True)
class PlannerConfig:
    """Speeds and gains of the coarse operation that eq. 6-7 leave open."""

    cf_peak_speed: float = 0.3  # m/s, contact-free
    approach_height: float = 0.05  # m above the bottleneck, along the board normal
    K_cf: Vec6 = (3000.0, 3000.0, 3000.0, 80.0, 80.0, 80.0)
    cr_speed: float = 0.006  # m/s, contact-rich
    B_cr: Vec6 = (1000.0, 1000.0, 1000.0, 5.0, 5.0, 5.0)
    seat_margin: float = 1.5  # the spring presses with this × F_z^max when seated

    def __post_init__(self) -> None:
        if self.cf_peak_speed <= 0 or self.cr_speed <= 0:
            raise ConfigError("trajectory speeds must be positive")
        if self.seat_margin <= 1.0:
            raise ConfigError("seat_margin must exceed 1, or the seating force is never reached")


@dataclass(frozen=True)
class CoarsePlan:
    """The base policy π_H: both trajectories with their compliance (eq. 6, 7)."""

    X_m: Pose
    X_g: Pose
    tau_cf: Trajectory
    K_cf: np.ndarray
    tau_cr: Trajectory
    K_cr: np.ndarray
    B_cr: np.ndarray
    W: np.ndarray = field(repr=False)


def plan_coarse_operation(
    X_start: Pose,
    X_m: Pose,
    X_g: Pose,
    E_r: np.ndarray,
    F_max: np.ndarray,
    fz_seat: float,
    cfg: PlannerConfig,
) -> CoarsePlan:
    """Node n2: plan home → bottleneck (fast, stiff) and bottleneck → goal (slow, compliant)."""
    approach_axis = X_m.R[:, 2]  # the tool's approach direction (TCP z)
    via = Pose(X_m.p - cfg.approach_height * approach_axis, X_m.R)
    tau_cf = Trajectory(
        (
            Segment(X_start, via, min_jerk_duration(X_start, via, cfg.cf_peak_speed, 1.0)),
            Segment(via, X_m, min_jerk_duration(via, X_m, cfg.cf_peak_speed / 3, 0.6)),
        )
    )
    W = exploration_space(E_r, X_m, X_g)
    K_cr = contact_rich_stiffness(F_max, W)
    tau_cr = contact_rich_trajectory(X_m, X_g, float(K_cr[2]), fz_seat, cfg)
    return CoarsePlan(X_m, X_g, tau_cf, np.array(cfg.K_cf), tau_cr, K_cr, np.array(cfg.B_cr), W)


def contact_rich_trajectory(
    X_m: Pose, X_g: Pose, K_z: float, fz_seat: float, cfg: PlannerConfig
) -> Trajectory:
    """Eq. 7's slow τ_cr from the bottleneck past the goal, along the approach axis, by the
    depth at which a spring of stiffness ``K_z`` (N/m, along the insertion) presses with
    ``seat_margin × F_z^max`` once the object is seated: ``K_cr``'s for the base policy,
    ``K_cf``'s for baseline 1's stiff open loop."""
    overshoot = cfg.seat_margin * fz_seat / K_z
    end = Pose(X_g.p + overshoot * X_m.R[:, 2], X_g.R)
    depth = float(np.linalg.norm(end.p - X_m.p))
    return Trajectory((Segment(X_m, end, 1.875 * depth / cfg.cr_speed),))
