"""Calibration and auto-labelling on images rendered by the real cell: a staged dataset, the
simulated annotator's 8 labels, the fit (eq. 10–12), boxes against the rendered objects, and
the YOLO / COCO export."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest
from PIL import Image

from perception.calibration.calibration_file import (
    Calibration,
    calibrate,
    calibration_std,
    choose_images,
)
from perception.calibration.fits import wrap_angle
from perception.dataset.collection_plan import (
    plan_collection,
    write_staged_dataset,
)
from perception.dataset.directory import Dataset
from perception.labelling.annotator import SimulatedAnnotator
from perception.labelling.autolabel import GLOBAL_CLASSES, autolabel
from perception.labelling.export import export_all
from policy.task.task_spec import load_builtin
from workcell.scene import CAMERA_GEOM_GROUPS, EYE_IN_HAND, EYE_TO_HAND, BoardMode, SceneConfig
from workcell.task_geometry import TaskKind
from workcell.workcell import Workcell, WorkcellConfig

pytestmark = pytest.mark.slow
SPEC = load_builtin(TaskKind.PEG)
S = SPEC.s_uncon
S_UNCON = ((S.x.lo, S.x.hi), (S.y.lo, S.y.hi), (S.rz.lo, S.rz.hi))


@pytest.fixture(scope="module")
def cell():
    with Workcell(WorkcellConfig(scene=SceneConfig(board_mode=BoardMode.FREE))) as w:
        yield w


@pytest.fixture(scope="module")
def staged(cell, tmp_path_factory):
    """10 placements × 2 offsets, the simulated annotator's labels of 8 + 8 chosen images."""
    root = tmp_path_factory.mktemp("dataset")
    plan = plan_collection(S_UNCON, 10, 2, seed=0)
    write_staged_dataset(root, cell, plan, SPEC.key_poses["bottleneck"])
    dataset = Dataset.load(root)
    chosen = choose_images(dataset, 8)
    labels = SimulatedAnnotator(seed=0).label(dataset, chosen[EYE_TO_HAND] + chosen[EYE_IN_HAND])
    return dataset, labels


def colour(img: np.ndarray, uv) -> np.ndarray:
    u, v = (int(c) for c in uv)
    return img[v - 1 : v + 2, u - 1 : u + 2].reshape(-1, 3).mean(axis=0)


def test_simulated_clicks_land_on_the_rendered_targets(staged) -> None:
    dataset, labels = staged
    for image_id, label in labels.of_camera(EYE_TO_HAND).items():
        img = np.asarray(Image.open(dataset.path(image_id)))
        pts = label.points
        red, blue = colour(img, pts["feature_1"]), colour(img, pts["feature_2"])
        handle = colour(img, pts["board_origin"])
        assert red[0] > red[1] + 80 and red[0] > red[2] + 80, image_id
        assert blue[2] > blue[0] + 80, image_id
        assert handle.max() < 130, image_id  # the dark handle's top face (the plate: ~190)


def test_calibration_from_eight_simulated_labels_is_within_a_few_pixels(staged, tmp_path) -> None:
    dataset, labels = staged
    cal = calibrate(dataset, labels)
    std = calibration_std(cal, dataset, labels)
    assert 0.5 < std["manual"]["cTr_px"] < 4.0  # the clicks' own scatter stays in the residual
    assert std["all"]["cTr_px"] < 2.0 and std["all"]["features_px"] < 2.5
    assert std["all"]["J_px"] < 3.0 and std["all"]["rTc_mm"] < 2.5
    # eq. 3-4 from the true pixels of every image: position and rz of the board
    for s in dataset.samples:
        px = s.truth[EYE_TO_HAND].pixels()
        x, y, rz = cal.eye_to_hand.localise(px["board_origin"], px["feature_1"], px["feature_2"])[0]
        board = s.truth[EYE_TO_HAND].board
        assert np.hypot(x - board[0], y - board[1]) < 0.004
        assert abs(np.degrees(wrap_angle(rz - board[5]))) < 1.0
    cal.save(tmp_path / "calibration.json")
    assert Calibration.load(tmp_path / "calibration.json").to_json() == cal.to_json()


def rendered_boxes(cell: Workcell, camera: str) -> dict[int, np.ndarray]:
    """Geom id → bounding box of its visible pixels (segmentation rendering)."""
    cam = cell.camera(camera)
    r = mujoco.Renderer(cell.model, cam.height, cam.width)
    r.enable_segmentation_rendering()
    opt = mujoco.MjvOption()
    opt.geomgroup[:] = [int(i in CAMERA_GEOM_GROUPS[camera]) for i in range(6)]
    r.update_scene(cell.data, camera=camera, scene_option=opt)
    seg = r.render()[:, :, 0]
    r.close()
    boxes = {}
    for g in np.unique(seg[seg >= 0]):
        v, u = np.nonzero(seg == g)
        boxes[int(g)] = np.array([u.min(), v.min(), u.max() + 1, v.max() + 1], dtype=float)
    return boxes


def top_face_box(cell: Workcell, geom: int) -> np.ndarray:
    """The box around a geom's top face (box or cylinder) through the eye-to-hand camera."""
    m, d = cell.model, cell.data
    size, R, c = m.geom_size[geom], d.geom_xmat[geom].reshape(3, 3), d.geom_xpos[geom]
    if m.geom_type[geom] == mujoco.mjtGeom.mjGEOM_CYLINDER:
        a = np.linspace(0, 2 * np.pi, 64)
        local = np.column_stack([size[0] * np.cos(a), size[0] * np.sin(a), np.full(64, size[1])])
    else:
        local = np.array(
            [[sx * size[0], sy * size[1], size[2]] for sx in (-1, 1) for sy in (-1, 1)]
        )
    uv = cell.camera(EYE_TO_HAND).project(c + local @ R.T)
    return np.concatenate([uv.min(axis=0), uv.max(axis=0)])


def iou(a: np.ndarray, b: np.ndarray) -> float:
    inter = np.prod(np.maximum(np.minimum(a[2:], b[2:]) - np.maximum(a[:2], b[:2]), 0))
    return float(inter / (np.prod(a[2:] - a[:2]) + np.prod(b[2:] - b[:2]) - inter))


def target_geoms(cell: Workcell) -> dict[str, int]:
    m, board = cell.model, cell.model.body("board").id
    half = np.array(cell.cfg.scene.board.handle_half)
    handle = next(
        g for g in range(m.ngeom) if m.geom_bodyid[g] == board and np.allclose(m.geom_size[g], half)
    )
    return {"board": handle} | {n: m.geom(n).id for n in ("feature_1", "feature_2")}


def box_ious(cell: Workcell, dataset: Dataset, labels) -> dict[str, list[float]]:
    """IoU of every auto-label with its target's true box: the top face through the camera
    (global), the projected ROI square (attention); and, for the flat features, with the box
    of their rendered pixels."""
    boxes = autolabel(dataset, calibrate(dataset, labels))
    geoms = target_geoms(cell)
    out = {n: [] for n in (*GLOBAL_CLASSES, "rendered_features", "roi")}
    for s in dataset.samples[::2]:  # one sample per placement
        cell.reset(s.placement)
        seen = rendered_boxes(cell, EYE_TO_HAND)
        got = {GLOBAL_CLASSES[b.cls]: b for b in boxes[EYE_TO_HAND][s.images[EYE_TO_HAND]]}
        assert set(got) == set(GLOBAL_CLASSES), s.id
        for name, b in got.items():
            box = np.array([b.u0, b.v0, b.u1, b.v1])
            out[name].append(iou(box, top_face_box(cell, geoms[name])))
            if name != "board":
                out["rendered_features"].append(iou(box, seen[geoms[name]]))
        (roi,) = boxes[EYE_IN_HAND][s.images[EYE_IN_HAND]]
        truth = s.truth[EYE_IN_HAND].roi_box()
        out["roi"].append(iou(np.array([roi.u0, roi.v0, roi.u1, roi.v1]), truth))
    return out


def test_autolabels_land_on_the_true_boxes(cell, staged) -> None:
    dataset, noisy = staged
    exact = SimulatedAnnotator(sigma_px=0.0).label(dataset, list(noisy.images))
    for name, values in box_ious(cell, dataset, exact).items():
        assert min(values) >= (0.8 if name == "rendered_features" else 0.95), name
    for name, values in box_ious(cell, dataset, noisy).items():  # 8 clicks of 2 px
        assert np.mean(values) >= 0.7, name


def test_export_round_trips_in_yolo_and_coco(staged) -> None:
    dataset, labels = staged
    boxes = autolabel(dataset, calibrate(dataset, labels))
    counts = export_all(dataset, boxes, val_fraction=0.2, seed=0)
    assert counts == {"train": 16, "val": 4}  # 2 of 10 placements, 2 samples each
    for detector, camera, n_classes in (("global", EYE_TO_HAND, 3), ("attention", EYE_IN_HAND, 1)):
        root = dataset.root / "export" / detector
        w, h = dataset.image_sizes[camera]
        assert "names:\n  0: " in (root / "yolo" / "data.yaml").read_text()
        val_ids = set()
        for part in ("train", "val"):
            coco = json.loads((root / "coco" / f"{part}.json").read_text())
            assert len(coco["categories"]) == n_classes
            by_image = {i["id"]: i["file_name"] for i in coco["images"]}
            val_ids |= set(by_image.values()) if part == "val" else set()
            for a in coco["annotations"]:
                x, y, bw, bh = a["bbox"]
                assert 0 <= x and 0 <= y and x + bw <= w and y + bh <= h and bw > 0 and bh > 0
            for image in coco["images"]:
                name = image["file_name"].split("/")[-1]
                lines = (root / "yolo" / "labels" / part / name).with_suffix(".txt").read_text()
                got = np.array([[float(c) for c in line.split()] for line in lines.splitlines()])
                want = boxes[camera][image["file_name"]]
                assert len(got) == len(want)
                for row, b in zip(got, want, strict=True):
                    assert row[0] == b.cls and np.all((row[1:] >= 0) & (row[1:] <= 1))
                    np.testing.assert_allclose(row[1] * w, (b.u0 + b.u1) / 2, atol=1e-3)
                    np.testing.assert_allclose(row[3] * w, b.u1 - b.u0, atol=1e-3)
                assert (root / "yolo" / "images" / part / name).stat().st_size > 0
        val_placements = {dataset.samples_by_image(camera)[i].placement for i in val_ids}
        assert len(val_placements) == 2
