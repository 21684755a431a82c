"""Camera models (intrinsics, extrinsics, projection) and offscreen rendering.

The camera model is the ground truth that perception is tested against and that the simulated
annotator clicks through. Conventions: OpenCV pinhole (x right, y down, z forward), pixel
``(u, v)`` with the origin at the top-left corner of the top-left pixel; MuJoCo cameras look along
their −z with +y up, hence ``R_cv = R_mj · diag(1, −1, −1)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from workcell.maths.spatial import Pose

_MJ_TO_CV = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class CameraModel:
    """A pinhole camera: resolution, vertical field of view, pose in the world (OpenCV axes)."""

    name: str
    width: int
    height: int
    fovy_deg: float
    world_from_camera: Pose

    @property
    def focal(self) -> float:
        """Focal length in pixels (square pixels), from MuJoCo's vertical field of view."""
        return 0.5 * self.height / math.tan(math.radians(self.fovy_deg) / 2.0)

    @property
    def K(self) -> np.ndarray:
        """The 3×3 intrinsic matrix."""
        f = self.focal
        return np.array([[f, 0.0, self.width / 2.0], [0.0, f, self.height / 2.0], [0.0, 0.0, 1.0]])

    def to_camera(self, points_world: np.ndarray) -> np.ndarray:
        return self.world_from_camera.inverse().apply(np.atleast_2d(points_world))

    def project(self, points_world: np.ndarray) -> np.ndarray:
        """Pixel coordinates ``(N, 2)`` of world points; NaN for points behind the camera."""
        pc = self.to_camera(points_world)
        uv = (pc @ self.K.T)[:, :2] / pc[:, 2:3]
        uv[pc[:, 2] <= 1e-9] = np.nan
        return uv

    def in_view(self, points_world: np.ndarray, margin: float = 0.0) -> np.ndarray:
        uv = self.project(points_world)
        return (
            (uv[:, 0] >= margin)
            & (uv[:, 0] <= self.width - margin)
            & (uv[:, 1] >= margin)
            & (uv[:, 1] <= self.height - margin)
        )


def camera_model(
    model: mujoco.MjModel, data: mujoco.MjData, name: str, width: int, height: int
) -> CameraModel:
    """The camera's model at the current state (eye-in-hand cameras move with the arm)."""
    cam = model.camera(name)
    R_mj = data.cam_xmat[cam.id].reshape(3, 3)
    pose = Pose(data.cam_xpos[cam.id].copy(), R_mj @ _MJ_TO_CV)
    return CameraModel(name, width, height, float(cam.fovy[0]), pose)


class CameraRenderer:
    """Offscreen RGB rendering of one camera at a fixed resolution, shadows and reflections off."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int) -> None:
        self._renderer = mujoco.Renderer(model, height=height, width=width)
        flags = self._renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = False
        self._options = mujoco.MjvOption()
        self._options.sitegroup[:] = 0

    def render(self, data: mujoco.MjData, camera: str, geom_groups: tuple[int, ...]) -> np.ndarray:
        """Render ``camera`` showing only ``geom_groups`` (visual groups, never collision hulls)."""
        self._options.geomgroup[:] = [int(i in geom_groups) for i in range(6)]
        self._renderer.update_scene(data, camera=camera, scene_option=self._options)
        return self._renderer.render()

    def close(self) -> None:
        self._renderer.close()
