"""The Cartesian compliance controller of eq. 1 (parallel position/force, admittance form).

    q̇ = J⁻¹ · M⁻¹ / (s + M⁻¹B) · [K (X_d − X) − (F_d − F)]                         (eq. 1)

The bracket is a Cartesian "virtual force" ``u``; the transfer function ``M⁻¹/(s + M⁻¹B)`` is a
first-order admittance that turns it into the commanded tool twist ``v`` (``M v̇ + B v = u``),
and ``J⁻¹`` (damped least squares) turns the twist into joint velocities, like a real UR's
``speedj``. In static contact ``v = 0`` and therefore ``F = F_d + K (X − X_d)``: the tool behaves
as a spring of stiffness K around ``X_d``, pre-loaded by ``F_d``.

Sign convention: ``F`` is the wrench the environment exerts on the tool (base frame, about the
TCP), the reading of a zeroed wrist sensor. ``F_d`` is the contact wrench the controller should
produce: pressing down on a table makes ``F_z > 0``, so a positive ``F_d,z`` pushes down.

Everything here is a pure function of arrays; the :class:`~workcell.workcell.Workcell` feeds it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from workcell.errors import ConfigError
from workcell.maths.spatial import Pose

Vec6 = tuple[float, float, float, float, float, float]


def _vec6(v: ArrayLike, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.shape != (6,):
        raise ConfigError(f"{name} must have 6 components (x, y, z, rx, ry, rz), got {a.shape}")
    return a


@dataclass(frozen=True)
class ControllerConfig:
    """Admittance parameters of eq. 1 and the joint-space limits.

    ``mass``: admittance inertia M (kg for x, y, z; kg·m² for rx, ry, rz).
    ``damping_ratio``: B is chosen per stiffness as ``2 ζ √(K M)``. The continuous loop needs
    ζ ≥ 1 for no overshoot; the joint servos' lag and the zero-order hold add phase, so the
    default is 1.6 (overshoot < 5 % up to K = 6000 N/m, tests/test_physics.py) …
    ``min_damping``: … but never below this, which keeps the 120 Hz loop stable against stiff
    contact (the loop gain ``k_contact · dt / B`` must stay small) and sets the force-control
    gain along axes with ``K = 0``.
    """

    rate_hz: float = 120.0
    mass: Vec6 = (5.0, 5.0, 5.0, 0.15, 0.15, 0.15)
    damping_ratio: float = 1.6
    min_damping: Vec6 = (250.0, 250.0, 250.0, 5.0, 5.0, 5.0)
    dls_damping: float = 0.01
    max_joint_speed: float = np.pi

    def __post_init__(self) -> None:
        if not 10.0 <= self.rate_hz <= 2000.0:
            raise ConfigError("controller rate must be in [10, 2000] Hz")
        if np.any(_vec6(self.mass, "mass") <= 0) or np.any(
            _vec6(self.min_damping, "min_damping") <= 0
        ):
            raise ConfigError("admittance mass and minimum damping must be positive")
        if self.damping_ratio < 0.5:
            raise ConfigError("damping_ratio below 0.5 oscillates; use ≥ 0.5")

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class Setpoint:
    """What the controller tracks: desired pose ``X_d``, desired wrench ``F_d``, stiffness K and,
    optionally, the admittance damping B (otherwise :func:`admittance_damping` picks it).

    Contact-rich motion wants a large B: against a contact chain of stiffness ``k`` the 120 Hz
    force loop is well damped only for ``B ≳ 4 k dt`` (see :func:`contact_damping`).
    """

    X_d: Pose
    F_d: np.ndarray = field(default_factory=lambda: np.zeros(6))
    K: np.ndarray = field(default_factory=lambda: np.array([2000.0] * 3 + [60.0] * 3))
    B: np.ndarray | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "F_d", _vec6(self.F_d, "F_d"))
        object.__setattr__(self, "K", _vec6(self.K, "K"))
        if (self.K < 0).any():  # the method: np.any's dispatch costs more on 6 numbers
            raise ConfigError("stiffness K must be non-negative")
        if self.B is not None:
            object.__setattr__(self, "B", _vec6(self.B, "B"))
            if (self.B <= 0).any():
                raise ConfigError("damping B must be positive")


#: A setpoint, or a function of the controller's time that gives one at every tick.
SetpointSource = Setpoint | Callable[[float], Setpoint]


def admittance_damping(sp: Setpoint, cfg: ControllerConfig) -> np.ndarray:
    """The setpoint's B if given, else ``B = max(2 ζ √(K M), B_min)`` per axis (diagonal)."""
    if sp.B is not None:
        return sp.B
    return np.maximum(
        2.0 * cfg.damping_ratio * np.sqrt(sp.K * np.asarray(cfg.mass)), cfg.min_damping
    )


def admittance_input(X: Pose, F: np.ndarray, sp: Setpoint) -> np.ndarray:
    """The bracket of eq. 1: ``u = K (X_d − X) − (F_d − F)``."""
    return sp.K * X.error_to(sp.X_d) - (sp.F_d - F)


def admittance_update(
    v: np.ndarray, u: np.ndarray, B: np.ndarray, cfg: ControllerConfig
) -> np.ndarray:
    """Exact zero-order-hold step of ``M v̇ + B v = u`` over one controller period."""
    a = np.exp(-cfg.dt * B / np.asarray(cfg.mass))
    return a * v + (1.0 - a) * u / B


def damped_pinv_solve(J: np.ndarray, v: np.ndarray, damping: float) -> np.ndarray:
    """Damped least squares ``q̇ = Jᵀ (J Jᵀ + λ² I)⁻¹ v``: a ``J⁻¹`` bounded at singularities."""
    JJt = J @ J.T
    JJt.flat[:: len(JJt) + 1] += damping**2  # the diagonal (half the cost of diag_indices)
    return J.T @ np.linalg.solve(JJt, v)


def limit_joint_speed(qdot: np.ndarray, max_speed: float) -> np.ndarray:
    """Scale the whole vector (keeping the tool's direction of motion) into the speed limit."""
    peak = float(np.max(np.abs(qdot)))
    return qdot if peak <= max_speed else qdot * (max_speed / peak)


class ComplianceController:
    """Eq. 1 with its one piece of state, the commanded tool twist."""

    def __init__(self, cfg: ControllerConfig | None = None) -> None:
        self.cfg = cfg or ControllerConfig()
        self.twist = np.zeros(6)

    def reset(self) -> None:
        self.twist = np.zeros(6)

    def step(self, X: Pose, J: np.ndarray, F: np.ndarray, sp: Setpoint) -> np.ndarray:
        """One 120 Hz tick: tool pose, 6×n Jacobian ``[lin; ang]``, wrench → joint velocities."""
        u = admittance_input(X, F, sp)
        self.twist = admittance_update(self.twist, u, admittance_damping(sp, self.cfg), self.cfg)
        qdot = damped_pinv_solve(J, self.twist, self.cfg.dls_damping)
        return limit_joint_speed(qdot, self.cfg.max_joint_speed)
