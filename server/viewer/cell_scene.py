"""The workcell drawn in a viser scene: meshes from the MuJoCo model sent once, poses streamed.

Shared by the live view and the replay view: both keep a ``Workcell`` whose MjData holds the
state to show and call :meth:`CellScene.publish` after changing it.
"""

from __future__ import annotations

import mujoco
import numpy as np
import viser

from workcell.meshes import body_meshes
from workcell.scene import EYE_IN_HAND, EYE_TO_HAND
from workcell.workcell import Workcell


class CellScene:
    def __init__(self, server: viser.ViserServer, cell: Workcell) -> None:
        self.server, self.cell = server, cell
        scene, m = server.scene, cell.model
        scene.set_up_direction("+z")
        server.initial_camera.position = (1.25, -0.95, 0.75)
        server.initial_camera.look_at = (0.4, 0.0, 0.1)
        self._frames = {}
        for i, bm in enumerate(body_meshes(m)):
            r, g, b = (int(255 * c) for c in bm.rgba[:3])
            if bm.body not in self._frames:
                self._frames[bm.body] = scene.add_frame(f"/cell/{bm.body_name}", show_axes=False)
            scene.add_mesh_simple(
                f"/cell/{bm.body_name}/mesh_{i}",
                bm.vertices,
                bm.faces,
                color=(r, g, b),
                opacity=None if bm.rgba[3] >= 1 else bm.rgba[3],
                flat_shading=True,
            )
        cams = cell.cfg.scene
        self._cams = {
            name: scene.add_camera_frustum(
                f"/cameras/{name}",
                fov=np.radians(m.camera(name).fovy[0]),
                aspect=cfg.width / cfg.height,
                scale=0.05 if name == EYE_IN_HAND else 0.15,
                color=(240, 180, 40),
            )
            for name, cfg in ((EYE_TO_HAND, cams.eye_to_hand), (EYE_IN_HAND, cams.eye_in_hand))
        }

    def show(self, qpos) -> None:
        """Pose the cell at the joint state ``qpos`` (kinematics only, no physics) and publish."""
        m, d = self.cell.model, self.cell.data
        d.qpos[:] = qpos
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_camlight(m, d)  # camera poses are not part of mj_kinematics
        self.publish()

    def publish(self) -> None:
        """Send the current body and camera poses in one atomic update."""
        d = self.cell.data
        with self.server.atomic():
            for body, frame in self._frames.items():
                frame.position = d.xpos[body]
                frame.wxyz = d.xquat[body]
            for name, handle in self._cams.items():
                cam = self.cell.camera(name)
                handle.position = cam.world_from_camera.p
                handle.wxyz = cam.world_from_camera.quat
