"""Triangle meshes of the model's visible geoms, grouped per body and colour (for viewers)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from workcell.maths.spatial import quat_to_matrix
from workcell.task_geometry import Box

VISIBLE_GROUPS = (0, 1, 2, 4)


RGBA = tuple[float, float, float, float]


@dataclass(frozen=True)
class BodyMesh:
    """All visible geoms of one body that share a colour, in the body frame."""

    body: int
    body_name: str
    rgba: RGBA
    vertices: np.ndarray  # (N, 3) float32
    faces: np.ndarray  # (M, 3) uint32


def box_triangles(half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * half
    f = [
        [0, 1, 3],
        [0, 3, 2],
        [4, 6, 7],
        [4, 7, 5],
        [0, 4, 5],
        [0, 5, 1],
        [2, 3, 7],
        [2, 7, 6],
        [0, 2, 6],
        [0, 6, 4],
        [1, 5, 7],
        [1, 7, 3],
    ]
    return v, np.array(f)


def merged_boxes(boxes: Sequence[Box]) -> tuple[np.ndarray, np.ndarray]:
    """One triangle soup for many boxes (``task_geometry.Box``): a single draw call to render."""
    verts: list[np.ndarray] = []
    faces: list[np.ndarray] = []
    for b in boxes:
        v, f = box_triangles(np.array(b.half))
        faces.append(f + sum(len(x) for x in verts))
        verts.append(v @ quat_to_matrix(np.array(b.quat)).T + np.array(b.pos))
    return np.vstack(verts), np.vstack(faces)


def _cylinder(radius: float, half_len: float, n: int = 24) -> tuple[np.ndarray, np.ndarray]:
    a = np.linspace(0, 2 * math.pi, n, endpoint=False)
    ring = np.stack([radius * np.cos(a), radius * np.sin(a)], 1)
    v = np.vstack(
        [
            np.c_[ring, np.full(n, -half_len)],
            np.c_[ring, np.full(n, half_len)],
            [[0, 0, -half_len], [0, 0, half_len]],
        ]
    )
    faces: list[list[int]] = []
    for i in range(n):
        j = (i + 1) % n
        faces += [[i, j, n + j], [i, n + j, n + i], [2 * n, j, i], [2 * n + 1, n + i, n + j]]
    return v, np.array(faces)


def _sphere(radius: float) -> tuple[np.ndarray, np.ndarray]:
    v, f = _cylinder(radius, radius * 0.7, 12)
    return v, f


def _capsule(radius: float, half_len: float) -> tuple[np.ndarray, np.ndarray]:
    """The segment's cylinder, lengthened at each end as :func:`_sphere` draws a cap."""
    return _cylinder(radius, half_len + radius * 0.7)


def geom_triangles(model: mujoco.MjModel, g: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Vertices (geom frame) and faces of one geom, or None for types a viewer can skip."""
    t, size = model.geom_type[g], model.geom_size[g]
    if t == mujoco.mjtGeom.mjGEOM_MESH:
        m = model.geom_dataid[g]
        va, vn = model.mesh_vertadr[m], model.mesh_vertnum[m]
        fa, fn = model.mesh_faceadr[m], model.mesh_facenum[m]
        return model.mesh_vert[va : va + vn].astype(float), model.mesh_face[fa : fa + fn].astype(
            np.int64
        )
    if t == mujoco.mjtGeom.mjGEOM_BOX:
        return box_triangles(size)
    if t == mujoco.mjtGeom.mjGEOM_CYLINDER:
        return _cylinder(size[0], size[1])
    if t == mujoco.mjtGeom.mjGEOM_CAPSULE:
        return _capsule(size[0], size[1])
    if t in (mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_ELLIPSOID):
        return _sphere(size[0])
    return None


def _rgba(model: mujoco.MjModel, g: int) -> tuple[float, float, float, float]:
    mat = model.geom_matid[g]
    rgba = model.geom_rgba[g]
    if mat >= 0 and np.allclose(rgba, [0.5, 0.5, 0.5, 1.0]):
        rgba = model.mat_rgba[mat]
    r, g_, b, a = (round(float(c), 3) for c in rgba)
    return r, g_, b, a


def body_meshes(model: mujoco.MjModel) -> list[BodyMesh]:
    """Merge every visible geom into one mesh per (body, colour), expressed in the body frame."""
    groups: dict[tuple[int, RGBA], tuple[list[np.ndarray], list[np.ndarray], int]] = {}
    for g in range(model.ngeom):
        if model.geom_group[g] not in VISIBLE_GROUPS or model.geom_rgba[g][3] == 0:
            continue
        tri = geom_triangles(model, g)
        if tri is None:
            continue
        v, f = tri
        v = v @ quat_to_matrix(model.geom_quat[g]).T + model.geom_pos[g]
        key = (int(model.geom_bodyid[g]), _rgba(model, g))
        verts, faces, count = groups.setdefault(key, ([], [], 0))
        verts.append(v)
        faces.append(f + count)
        groups[key] = (verts, faces, count + len(v))
    return [
        BodyMesh(
            body,
            model.body(body).name,
            rgba,
            np.vstack(v).astype(np.float32),
            np.vstack(f).astype(np.uint32),
        )
        for (body, rgba), (v, f, _) in groups.items()
    ]
