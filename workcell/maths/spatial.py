"""Rigid-body pose algebra used everywhere in the workcell.

A pose is the paper's ``X = [x, y, z, rx, ry, rz]``; internally it is kept as a position and a
rotation matrix so that composition is exact. Orientation errors are rotation vectors (axis ·
angle) expressed in the frame the two poses share, which is what the compliance controller of
eq. 1 multiplies by the rotational stiffness.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np


def skew(v: np.ndarray) -> np.ndarray:
    """The cross-product matrix ``[v]×`` with ``[v]× w = v × w``."""
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a × b`` for 3-vectors (``np.cross`` costs ten times more on the 120 Hz path)."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def rotvec_to_matrix(w: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: rotation by ``|w|`` about ``w / |w|``."""
    w = np.asarray(w, dtype=float)
    theta = float(np.linalg.norm(w))
    if theta < 1e-12:
        return np.eye(3) + skew(w)
    k = skew(w / theta)
    return np.eye(3) + np.sin(theta) * k + (1.0 - np.cos(theta)) * (k @ k)


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`rotvec_to_matrix` (angle in [0, π]), stable near 0 and π.

    Goes through MuJoCo's quaternion routines: four times faster than numpy on 3 × 3 arrays,
    and this runs on the 120 Hz path (eq. 1's orientation error).
    """
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=float).ravel())
    w = np.empty(3)
    mujoco.mju_quat2Vel(w, q, 1.0)
    return w


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)`` (MuJoCo's order) to a rotation matrix."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrix to a unit quaternion ``(w, x, y, z)`` with ``w ≥ 0`` (MuJoCo's routine)."""
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=float).ravel())
    return q if q[0] >= 0 else -q


def rpy_to_matrix(rx: float, ry: float, rz: float) -> np.ndarray:
    """Fixed-axis roll-pitch-yaw: ``Rz(rz) · Ry(ry) · Rx(rx)``."""
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def matrix_to_rpy(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`rpy_to_matrix` (``ry`` in ``[-π/2, π/2]``)."""
    ry = float(np.arcsin(np.clip(-R[2, 0], -1.0, 1.0)))
    if abs(np.cos(ry)) < 1e-9:
        return np.array([0.0, ry, float(np.arctan2(-R[0, 1], R[1, 1]))])
    return np.array([float(np.arctan2(R[2, 1], R[2, 2])), ry, float(np.arctan2(R[1, 0], R[0, 0]))])


@dataclass(frozen=True)
class Pose:
    """A rigid transform ``T = (p, R)`` mapping child-frame points to the parent frame."""

    p: np.ndarray
    R: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "p", np.asarray(self.p, dtype=float).reshape(3))
        object.__setattr__(self, "R", np.asarray(self.R, dtype=float).reshape(3, 3))

    @staticmethod
    def identity() -> Pose:
        return Pose(np.zeros(3), np.eye(3))

    @staticmethod
    def from_xyzrpy(x: np.ndarray | list[float]) -> Pose:
        """From the paper's 6-vector ``[x, y, z, rx, ry, rz]`` (metres, radians)."""
        x = np.asarray(x, dtype=float)
        return Pose(x[:3], rpy_to_matrix(*x[3:6]))

    def to_xyzrpy(self) -> np.ndarray:
        return np.concatenate([self.p, matrix_to_rpy(self.R)])

    @property
    def quat(self) -> np.ndarray:
        return matrix_to_quat(self.R)

    def __matmul__(self, other: Pose) -> Pose:
        return Pose(self.p + self.R @ other.p, self.R @ other.R)

    def inverse(self) -> Pose:
        return Pose(-self.R.T @ self.p, self.R.T)

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Map points ``(..., 3)`` from the child frame to the parent frame."""
        return np.asarray(points) @ self.R.T + self.p

    def error_to(self, target: Pose) -> np.ndarray:
        """Twist-like error ``target − self``: ``[Δp, rotvec(R_t R_selfᵀ)]`` in the parent frame."""
        return np.concatenate([target.p - self.p, matrix_to_rotvec(target.R @ self.R.T)])

    def toward(self, target: Pose, max_dp: float, max_dr: float) -> Pose:
        """At most ``max_dp`` (m) and ``max_dr`` (rad) of the way from here to ``target``,
        along the straight line and the shortest rotation (a rate-limited jog)."""
        e = self.error_to(target)
        dp, dr = np.linalg.norm(e[:3]), np.linalg.norm(e[3:])
        s_p = 1.0 if dp <= max_dp else max_dp / dp
        s_r = 1.0 if dr <= max_dr else max_dr / dr
        return Pose(self.p + s_p * e[:3], rotvec_to_matrix(s_r * e[3:]) @ self.R)

    def matrix(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.R
        T[:3, 3] = self.p
        return T

    def distance(self, other: Pose) -> tuple[float, float]:
        """Translation (m) and rotation (rad) distance between two poses."""
        e = self.error_to(other)
        return float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))
