"""Rendered images agree with the camera models: what the model projects is what is seen."""

from __future__ import annotations

import numpy as np
import pytest

from workcell.scene import EYE_IN_HAND, EYE_TO_HAND, BoardMode, SceneConfig
from workcell.snapshot import nominal_bottleneck
from workcell.task_geometry import TaskKind
from workcell.workcell import Workcell, WorkcellConfig

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module", params=[TaskKind.PEG, TaskKind.GEAR], ids=str)
def cell(request) -> Workcell:
    cfg = WorkcellConfig(scene=SceneConfig(task=request.param, board_mode=BoardMode.FREE))
    with Workcell(cfg) as w:
        w.reset((0.46, 0.05, 0.4))
        yield w


def pixel(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Mean colour of the 3×3 pixels around a projected point."""
    u, v = (int(round(c - 0.5)) for c in uv)
    assert 1 <= u < img.shape[1] - 1 and 1 <= v < img.shape[0] - 1, f"{uv} outside the image"
    return img[v - 1 : v + 2, u - 1 : u + 2].reshape(-1, 3).mean(axis=0)


def geom_centre_top(w: Workcell, name: str) -> np.ndarray:
    g = w.model.geom(name).id
    return w.data.geom_xpos[g] + np.array(
        [0.0, 0.0, w.model.geom_size[g][2 if name == "feature_2" else 1]]
    )


def plate_point(w: Workcell) -> np.ndarray:
    """A point on the plate's top face, clear of the handle, features and fit."""
    return w.board_pose().apply(np.array([0.045, 0.08, -w.cfg.scene.board.grasp_height]))


def is_red(c):
    return c[0] > c[1] + 80 and c[0] > c[2] + 80


def is_blue(c):
    return c[2] > c[0] + 80 and c[2] > c[1] + 40


def test_intrinsics_follow_mujoco_fovy(cell: Workcell) -> None:
    cam = cell.camera(EYE_TO_HAND)
    assert (cam.width, cam.height) == (640, 480)
    centre = cam.world_from_camera.apply(np.array([0.0, 0.0, 0.5]))
    np.testing.assert_allclose(cam.project(centre)[0], [320.0, 240.0], atol=1e-9)
    assert cam.K[0, 0] == pytest.approx(240.0 / np.tan(np.radians(20.0)))


def test_eye_to_hand_sees_the_whole_real_region_and_board(cell: Workcell) -> None:
    cam = cell.camera(EYE_TO_HAND)
    ws = cell.cfg.scene.workspace
    h = ws.real_size / 2
    corners = np.array(
        [[ws.centre[0] + sx * h, ws.centre[1] + sy * h, 0.0] for sx in (-1, 1) for sy in (-1, 1)]
    )
    assert cam.in_view(corners, margin=5).all()
    img = cell.render(EYE_TO_HAND)
    assert is_red(pixel(img, cam.project(geom_centre_top(cell, "feature_1"))[0]))
    assert is_blue(pixel(img, cam.project(geom_centre_top(cell, "feature_2"))[0]))
    entry, seat = cell.fit_frames()
    plate = pixel(img, cam.project(plate_point(cell))[0]).mean()
    centre = pixel(img, cam.project(entry.p)[0]).mean()
    if cell.cfg.scene.task is TaskKind.PEG:
        assert centre < 0.5 * plate  # looking into the hole
    else:
        ring = seat.apply(np.array([0.0075, 0.0, 0.0003]))  # dark collar around the shaft foot
        assert pixel(img, cam.project(ring)[0]).mean() < 0.5 * min(plate, centre)


def test_eye_in_hand_sees_the_fit_from_the_bottleneck(cell: Workcell) -> None:
    cell.teleport_tcp(nominal_bottleneck(cell))
    cam = cell.camera(EYE_IN_HAND)
    img = cell.render(EYE_IN_HAND)
    assert img.shape == (cam.height, cam.width, 3)
    entry, seat = cell.fit_frames()
    assert cam.in_view(entry.p[None], margin=10).all()
    assert is_blue(pixel(img, cam.project(geom_centre_top(cell, "feature_2"))[0]))
    # The far side of the fit (away from the camera) is not hidden by the held object.
    away = entry.p[:2] - cam.world_from_camera.p[:2]
    away = np.append(away / np.linalg.norm(away), 0.0)
    if cell.cfg.scene.task is TaskKind.PEG:
        assert pixel(img, cam.project(entry.p + 0.0055 * away)[0]).max() < 80  # dark hole mouth
    else:
        rim = seat.p + 0.03 * away  # plate beyond the gear's rim
        assert pixel(img, cam.project(rim)[0]).mean() > 90
