"""Forward and inverse kinematics of the arm on a MuJoCo model (site Jacobians, DLS IK)."""

from __future__ import annotations

import mujoco
import numpy as np

from workcell.controller import damped_pinv_solve
from workcell.errors import KinematicsError
from workcell.maths.spatial import Pose


def site_pose(data: mujoco.MjData, site_id: int) -> Pose:
    return Pose(data.site_xpos[site_id].copy(), data.site_xmat[site_id].reshape(3, 3).copy())


def site_jacobian(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    site_id: int,
    dofs: np.ndarray,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """The 6×n geometric Jacobian ``[linear; angular]`` of a site, in the world frame.

    ``out``: an optional (6, nv) scratch buffer, reused on the 120 Hz path.
    """
    full = np.empty((6, model.nv)) if out is None else out
    mujoco.mj_jacSite(model, data, full[:3], full[3:], site_id)
    return full[:, dofs]


def solve_ik(
    model: mujoco.MjModel,
    site_id: int,
    target: Pose,
    q0: np.ndarray,
    qpos_idx: np.ndarray,
    dofs: np.ndarray,
    tol: float = 1e-7,
    max_iters: int = 300,
) -> np.ndarray:
    """Damped least-squares IK for a site pose, from ``q0``, on a scratch MjData.

    Raises :class:`KinematicsError` if the pose is not reached within ``tol`` (m and rad).
    """
    data = mujoco.MjData(model)
    q = np.array(q0, dtype=float)
    lo, hi = model.jnt_range[model.dof_jntid[dofs]].T
    err = np.full(6, np.inf)  # the residual if no iteration runs (max_iters < 1)
    for _ in range(max_iters):
        data.qpos[qpos_idx] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        err = site_pose(data, site_id).error_to(target)
        if np.linalg.norm(err) < tol:
            return q
        J = site_jacobian(model, data, site_id, dofs)
        step = damped_pinv_solve(J, err, 1e-3)
        scale = min(1.0, 0.3 / max(1e-12, float(np.max(np.abs(step)))))
        q = np.clip(q + scale * step, lo, hi)
    raise KinematicsError(f"IK did not converge: residual {np.linalg.norm(err):.2e} for {target.p}")
