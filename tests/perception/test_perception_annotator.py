"""The simulated annotator on a synthetic dataset (no simulator): click noise of the stated
size, seeded per image, occlusion outside the image and behind obstacles, ROI clipping."""

from __future__ import annotations

import numpy as np
import pytest

from perception.dataset.directory import Dataset, Sample
from perception.dataset.ground_truth import ROI_CORNERS, ImageTruth
from perception.errors import DatasetError
from perception.labelling.annotator import SimulatedAnnotator
from workcell.cameras import CameraModel
from workcell.maths.spatial import Pose

DOWN = np.diag([1.0, -1.0, -1.0])
ETH = CameraModel("eye_to_hand", 640, 480, 40.0, Pose(np.array([0.5, 0.0, 0.95]), DOWN))
EIH = CameraModel("eye_in_hand", 256, 256, 58.0, Pose(np.array([0.5, 0.0, 0.2]), DOWN))


def sample(i: int, board_xy=(0.5, 0.0), hidden=frozenset(), roi_at=(0.5, 0.0)) -> Sample:
    x, y = board_xy
    points = {
        "board_origin": np.array([x, y, 0.045]),
        "feature_1": np.array([x - 0.07, y + 0.03, 0.031]),
        "feature_2": np.array([x + 0.07, y + 0.03, 0.031]),
    }
    board = np.array([x, y, 0.045, 0.0, 0.0, 0.0])
    u, v = roi_at
    h = 0.012
    square = [np.array([u + sx * h, v + sy * h, 0.03]) for sx in (-1, 1) for sy in (-1, 1)]
    truth = {
        "eye_to_hand": ImageTruth(ETH, points, frozenset(hidden), board),
        "eye_in_hand": ImageTruth(
            EIH, dict(zip(ROI_CORNERS, square, strict=True)), frozenset(), board
        ),
    }
    images = {c: f"{c}/{i:06d}.png" for c in truth}
    return Sample(f"{i:06d}", (x, y, 0.0), (0.0, 0.0, 0.0), images, truth)


def dataset(samples: list[Sample], tmp_path) -> Dataset:
    sizes = {"eye_to_hand": (640, 480), "eye_in_hand": (256, 256)}
    return Dataset(tmp_path, "peg", sizes, {"method": "synthetic"}, samples)


def test_clicks_scatter_by_sigma_around_the_projection(tmp_path) -> None:
    ds = dataset([sample(i) for i in range(400)], tmp_path)
    labels = SimulatedAnnotator(sigma_px=2.0, seed=1).label(ds, ds.image_ids("eye_to_hand"))
    assert labels.annotator == "simulated"
    truth = ds.samples[0].truth["eye_to_hand"].pixels()
    for name in truth:
        clicks = np.array([lab.points[name] for lab in labels.images.values()])
        err = clicks - truth[name]
        assert np.abs(err.mean(axis=0)).max() < 0.4  # unbiased
        assert err.std(axis=0) == pytest.approx([2.0, 2.0], rel=0.15)


def test_noise_is_seeded_per_image_not_per_request(tmp_path) -> None:
    ds = dataset([sample(i) for i in range(10)], tmp_path)
    ids = ds.image_ids("eye_to_hand")
    all_at_once = SimulatedAnnotator(seed=3).label(ds, ids)
    one = SimulatedAnnotator(seed=3).label(ds, [ids[4]])
    assert one.images[ids[4]] == all_at_once.images[ids[4]]
    other_seed = SimulatedAnnotator(seed=4).label(ds, [ids[4]])
    assert other_seed.images[ids[4]] != one.images[ids[4]]


def test_hidden_or_outside_points_are_marked_occluded(tmp_path) -> None:
    ds = dataset(
        [sample(0, hidden={"feature_1"}), sample(1, board_xy=(0.9, 0.0)), sample(2)], tmp_path
    )
    labels = SimulatedAnnotator().label(ds, ds.image_ids("eye_to_hand"))
    pts = [labels.images[i].points for i in ds.image_ids("eye_to_hand")]
    assert pts[0]["feature_1"] is None and pts[0]["feature_2"] is not None
    assert pts[1]["feature_2"] is None and pts[1]["board_origin"] is not None  # off the right edge
    assert all(p is not None for p in pts[2].values())


def test_roi_is_clipped_to_the_image_and_occluded_when_out_of_view(tmp_path) -> None:
    samples = [sample(0), sample(1, roi_at=(0.6, 0.0)), sample(2, roi_at=(0.9, 0.0))]
    ds = dataset(samples, tmp_path)
    labels = SimulatedAnnotator(sigma_px=0.0).label(ds, ds.image_ids("eye_in_hand"))
    centred, edge, gone = (labels.images[i].roi for i in ds.image_ids("eye_in_hand"))
    np.testing.assert_allclose(centred, ds.samples[0].truth["eye_in_hand"].roi_box(), atol=1e-9)
    assert edge[2] == 256 and edge[0] < 256
    assert gone is None


def test_refuses_datasets_without_truth_and_unknown_images(tmp_path) -> None:
    ds = dataset([sample(0)], tmp_path)
    with pytest.raises(DatasetError, match="no image 'eye_to_hand/999.png'"):
        SimulatedAnnotator().label(ds, ["eye_to_hand/999.png"])
    real = dataset([Sample("0", (0.5, 0, 0), (0, 0, 0), sample(0).images, None)], tmp_path)
    with pytest.raises(DatasetError, match="no ground truth"):
        SimulatedAnnotator().label(real, real.image_ids("eye_to_hand"))
