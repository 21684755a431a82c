"""What the simulator knows about an image: the true targets and the camera that took it.

Collected images carry an :class:`ImageTruth`; the simulated annotator clicks through it, and
tests and benchmarks measure labels and calibrations against it. Nothing that a real cell runs
reads it. Targets: in an eye-to-hand image the board origin O as a person sees it from above —
the centre of the handle's top face, straight above O (which lies inside the handle) — and the
top centres of the two feature structures (eq. 4);
in an eye-in-hand image the four corners of a square around the fit's entry (eq. 5's ROI): the
one definition of the attention box, shared by the labels, the attention detector and the
residual policy's oracle attention (``policy.residual.observation.OracleAttention``), so that the
crop a policy was trained on is the crop the detector gives it.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from perception.dataset.label_set import POINTS
from workcell.cameras import CameraModel
from workcell.maths.spatial import Pose, quat_to_matrix
from workcell.scene import CAMERA_GEOM_GROUPS, EYE_IN_HAND, EYE_TO_HAND
from workcell.workcell import Workcell

#: Half side (m) of the ROI square around the fit's entry: wide enough that the object in the
#: hand stays inside it for goal errors up to the curriculum's 20 mm.
ROI_HALF = 0.025
ROI_CORNERS = ("roi_0", "roi_1", "roi_2", "roi_3")


@dataclass(frozen=True)
class ImageTruth:
    """The camera model and the true target points (world frame) of one image."""

    camera: CameraModel
    points: dict[str, np.ndarray]
    hidden: frozenset[str]  # points with something else in the line of sight
    board: np.ndarray  # true board pose [x, y, z, rx, ry, rz]

    def pixels(self) -> dict[str, np.ndarray]:
        """True pixel position of every target point (NaN behind the camera)."""
        uv = self.camera.project(np.array([self.points[n] for n in self.points]))
        return dict(zip(self.points, uv, strict=True))

    def roi_box(self) -> np.ndarray:
        """Eye-in-hand: the ROI box ``(u0, v0, u1, v1)`` of the projected square, unclipped."""
        uv = np.array([self.pixels()[n] for n in ROI_CORNERS])
        return np.concatenate([uv.min(axis=0), uv.max(axis=0)])

    def to_json(self) -> dict:
        cam = self.camera
        return {
            "camera": {
                "name": cam.name,
                "size": [cam.width, cam.height],
                "fovy": cam.fovy_deg,
                "p": cam.world_from_camera.p.tolist(),
                "quat": cam.world_from_camera.quat.tolist(),
            },
            "points": {n: p.tolist() for n, p in self.points.items()},
            "hidden": sorted(self.hidden),
            "board": self.board.tolist(),
        }

    @staticmethod
    def from_json(d: dict) -> ImageTruth:
        c = d["camera"]
        pose = Pose(np.array(c["p"]), quat_to_matrix(np.array(c["quat"])))
        width, height = c["size"]
        camera = CameraModel(c["name"], width, height, c["fovy"], pose)
        points = {n: np.array(p, dtype=float) for n, p in d["points"].items()}
        return ImageTruth(camera, points, frozenset(d["hidden"]), np.array(d["board"]))


def _hidden(cell: Workcell, camera: CameraModel, point: np.ndarray) -> bool:
    """Whether a geom other than the board's lies on the camera's line of sight to ``point``."""
    groups = np.array([int(i in CAMERA_GEOM_GROUPS[camera.name]) for i in range(6)], np.uint8)
    eye = camera.world_from_camera.p
    geom = np.array([-1], dtype=np.int32)
    board = cell.model.body("board").id
    s = mujoco.mj_ray(cell.model, cell.data, eye, point - eye, groups, True, board, geom)
    return bool(0.0 <= s < 1.0 - 1e-6)


def _feature_top(cell: Workcell, name: str) -> np.ndarray:
    g = cell.model.geom(name).id
    half_height = cell.model.geom_size[g][1 if name == "feature_1" else 2]
    axis = cell.data.geom_xmat[g].reshape(3, 3)[:, 2]
    return cell.data.geom_xpos[g] + half_height * axis


def eye_to_hand_truth(cell: Workcell) -> ImageTruth:
    """The true targets of the eye-to-hand image at the cell's current state."""
    camera = cell.camera(EYE_TO_HAND)
    geo = cell.cfg.scene.resolved_board
    above_origin = geo.plate_top + 2.0 * geo.handle_half[2] - geo.z_con
    points = {"board_origin": cell.board_pose().apply(np.array([0.0, 0.0, above_origin]))}
    points |= {n: _feature_top(cell, n) for n in POINTS[1:]}
    hidden = frozenset(n for n, p in points.items() if _hidden(cell, camera, p))
    return ImageTruth(camera, points, hidden, cell.board_pose().to_xyzrpy())


def eye_in_hand_truth(cell: Workcell, half: float = ROI_HALF) -> ImageTruth:
    """The true ROI square corners of the eye-in-hand image at the cell's current state."""
    entry, _ = cell.fit_frames()
    square = entry.apply(np.array([[x, y, 0.0] for x in (-half, half) for y in (-half, half)]))
    points: dict[str, np.ndarray] = dict(zip(ROI_CORNERS, square, strict=True))
    return ImageTruth(cell.camera(EYE_IN_HAND), points, frozenset(), cell.board_pose().to_xyzrpy())
