"""Calibration maths (eq. 10–12), localisation (eq. 3–4) and the choice of images to label, on
synthetic data: exact without noise, bounded with noise, clear refusals when degenerate."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from perception.calibration.fits import (
    farthest_point_order,
    fit_affine,
    fit_eye_in_hand,
    fit_eye_to_hand,
    refine_eye_in_hand,
    refine_eye_to_hand,
    rms,
    wrap_angle,
)
from perception.detector.targets import Detection
from perception.errors import CalibrationError
from perception.localisation import TARGET_OF, pose_from_detections
from workcell.cameras import CameraModel
from workcell.maths.spatial import Pose, rpy_to_matrix

#: A camera like the cell's eye-to-hand one: 0.95 m over the workspace centre, looking down.
DOWN = Pose(np.array([0.5, 0.0, 0.95]), np.diag([1.0, -1.0, -1.0]))
CAMERA = CameraModel("eye_to_hand", 640, 480, 40.0, DOWN)
ORIGIN_Z, FEATURE_Z = 0.045, 0.031
FEATURES = {"feature_1": (-0.07, 0.03), "feature_2": (0.07, 0.03)}
TARGETS = ("board_origin", "feature_1", "feature_2")


def placements(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack(
        [rng.uniform(0.325, 0.675, n), rng.uniform(-0.175, 0.175, n), rng.uniform(-0.5, 0.5, n)]
    )


def true_pixels(p: np.ndarray) -> dict[str, np.ndarray]:
    """Pixels of the board origin and features through the pinhole camera."""
    out = {"board_origin": CAMERA.project(np.column_stack([p[:, :2], np.full(len(p), ORIGIN_Z)]))}
    for name, (fx, fy) in FEATURES.items():
        pts = [
            Pose(np.array([x, y, 0.0]), rpy_to_matrix(0, 0, rz)).apply(np.array([fx, fy, 0.0]))
            for x, y, rz in p
        ]
        out[name] = CAMERA.project(np.array(pts) + [0.0, 0.0, FEATURE_Z])
    return out


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31),
    d=st.integers(1, 4),
    m=st.integers(1, 4),
    extra=st.integers(0, 20),
)
def test_fit_recovers_any_affine_map_exactly(seed, d, m, extra) -> None:
    rng = np.random.default_rng(seed)
    M = rng.normal(0, 100, (m, d + 1))
    x = rng.uniform(-1, 1, (d + 1 + extra, d)) * rng.uniform(0.001, 1000)
    fit = fit_affine(x, x @ M[:, :-1].T + M[:, -1], "test")
    np.testing.assert_allclose(fit.matrix, M, rtol=1e-9, atol=1e-9 * np.abs(M).max())


def test_eye_to_hand_calibration_is_exact_without_noise() -> None:
    p = placements(8)
    cal = fit_eye_to_hand(p, true_pixels(p))
    test = placements(200, seed=1)
    truth = true_pixels(test)
    for name, uv in cal.pixels(test).items():
        assert rms(uv - truth[name]) < 1e-9, name
    # eq. 3-4: localisation from the true pixels returns the placement
    est = cal.localise(truth["board_origin"], truth["feature_1"], truth["feature_2"])
    np.testing.assert_allclose(est[:, :2], test[:, :2], atol=1e-9)
    np.testing.assert_allclose(wrap_angle(est[:, 2] - test[:, 2]), 0.0, atol=1e-9)
    assert cal.baseline == pytest.approx(0.0, abs=1e-12)
    # cTr and rTc (eq. 10, 11) are inverse maps
    uv = cal.cTr(test[:, :2])
    np.testing.assert_allclose(cal.rTc(uv), test[:, :2], atol=1e-9)


def test_noisy_clicks_average_out_over_the_workspace() -> None:
    rng = np.random.default_rng(3)
    p = placements(19, seed=2)
    clicks = {n: uv + rng.normal(0, 2.0, uv.shape) for n, uv in true_pixels(p).items()}
    cal = fit_eye_to_hand(p, clicks)
    test = placements(500, seed=4)
    truth = true_pixels(test)
    errors = {n: rms(cal.pixels(test)[n] - truth[n]) for n in truth}
    assert max(errors.values()) < 2.0  # below the 2 px of one click
    assert rms(cal.cTr(p[:, :2]) - clicks["board_origin"]) > 1.0  # residual on the manual set
    est = cal.localise(truth["board_origin"], truth["feature_1"], truth["feature_2"])
    assert rms(est[:, :2] - test[:, :2]) < 0.002  # m
    assert np.abs(np.degrees(wrap_angle(est[:, 2] - test[:, 2]))).max() < 2.0


def test_joint_localisation_is_exact_from_any_two_targets() -> None:
    p = placements(8)
    cal = fit_eye_to_hand(p, true_pixels(p))
    test = placements(50, seed=5)
    truth = true_pixels(test)
    for names in (TARGETS, *itertools.combinations(TARGETS, 2)):
        for i, (x, y, rz) in enumerate(test):
            est, residual = cal.localise_joint({n: truth[n][i] for n in names})
            np.testing.assert_allclose(est[:2], [x, y], atol=1e-9)
            assert abs(wrap_angle(est[2] - rz)) < 1e-9 and residual < 1e-6, names
    assert cal.localise_joint({"feature_1": truth["feature_1"][0]}) is None  # one: not enough


def test_joint_localisation_beats_eq_3_4_on_noisy_boxes() -> None:
    """The same 1 px box-centre noise: all three pixels at once estimate (x, y) from the
    features too (and rz from the origin, which adds little), so both errors drop below eq.
    3-4's."""
    p = placements(19, seed=2)
    cal = fit_eye_to_hand(p, true_pixels(p))
    test = placements(500, seed=6)
    rng = np.random.default_rng(7)
    noisy = {n: uv + rng.normal(0, 1.0, uv.shape) for n, uv in true_pixels(test).items()}
    eq34 = cal.localise(noisy["board_origin"], noisy["feature_1"], noisy["feature_2"])
    joint = np.array(
        [cal.localise_joint({n: noisy[n][i] for n in TARGETS})[0] for i in range(len(test))]
    )
    xy = [rms(e[:, :2] - test[:, :2]) for e in (joint, eq34)]
    rz = [rms(wrap_angle(e[:, 2] - test[:, 2])) for e in (joint, eq34)]
    assert xy[0] < 0.8 * xy[1] and rz[0] < rz[1]  # 0.83 vs 1.30 mm, 0.84 vs 0.87°


def test_a_box_that_disagrees_with_the_other_two_is_dropped() -> None:
    p = placements(8)
    cal = fit_eye_to_hand(p, true_pixels(p))
    x, y, rz = placements(1, seed=9)[0]
    truth = {n: uv[0] for n, uv in true_pixels(np.array([[x, y, rz]])).items()}
    box = lambda uv: Detection(0, 0.9, (uv[0] - 5, uv[1] - 5, uv[0] + 5, uv[1] + 5))  # noqa: E731
    best = {cls: box(truth[target]) for cls, target in TARGET_OF.items()}
    best["feature_2"] = box(truth["feature_2"] + [40.0, -25.0])  # a distractor taken for it
    est = pose_from_detections(best, cal)
    np.testing.assert_allclose(est, [x, y, rz], atol=1e-9)
    assert pose_from_detections(best, cal, "eq34")[2] != pytest.approx(rz, abs=0.05)
    del best["board"]
    assert pose_from_detections(best, cal, "eq34") is None  # eq. 3-4 needs all three
    assert pose_from_detections(best, cal) is None  # two that disagree: not a pose


def test_refinement_on_many_detections_beats_eight_clicks_and_drops_wrong_ones() -> None:
    rng = np.random.default_rng(7)
    clicked = placements(8, seed=8)
    clicks = {n: uv + rng.normal(0, 2.0, uv.shape) for n, uv in true_pixels(clicked).items()}
    manual = fit_eye_to_hand(clicked, clicks)
    p = placements(120, seed=9)  # every image of a dataset, boxes 1 px off, 6 gross misses
    found = {n: uv + rng.normal(0, 1.0, uv.shape) for n, uv in true_pixels(p).items()}
    found["feature_1"][:3] = found["feature_2"][:3]  # the wrong one of the two features
    found["board_origin"][3:6] += 40.0  # a distractor taken for the board
    found["feature_2"][10] = np.nan  # not found
    refined, rejected = refine_eye_to_hand(p, found)
    assert rejected == {"board_origin": 3, "feature_1": 3, "feature_2": 0}
    test = placements(500, seed=10)
    truth = true_pixels(test)

    def error_mm(cal) -> float:
        est = cal.localise(truth["board_origin"], truth["feature_1"], truth["feature_2"])
        return 1e3 * rms(est[:, :2] - test[:, :2])

    assert error_mm(refined) < 0.5 < error_mm(manual)  # m: N = 120 averages; k = 8 does not
    offsets = rng.uniform(-0.006, 0.006, (60, 3))
    J = np.array([[900.0, 0, 0, 100], [0, 900, 40, 90], [900, 0, 0, 160], [0, 900, 40, 150]])
    boxes = offsets @ J[:, :3].T + J[:, 3] + rng.normal(0, 1.0, (60, 4))
    boxes[:2] += 30.0  # two wrong ROI boxes
    boxes[5] = np.nan
    fit, dropped = refine_eye_in_hand(offsets, boxes)
    assert dropped == 2 and np.abs(fit.matrix[:, 3] - J[:, 3]).max() < 1.0


def test_occluded_points_are_left_out_of_their_fit() -> None:
    p = placements(12, seed=5)
    pixels = true_pixels(p)
    pixels["feature_2"][[0, 3, 7]] = np.nan
    pixels["board_origin"][[1, 2]] = np.nan
    cal = fit_eye_to_hand(p, pixels)
    test = placements(50, seed=6)
    assert rms(cal.pixels(test)["feature_2"] - true_pixels(test)["feature_2"]) < 1e-9


def test_eye_in_hand_jacobian_is_recovered_exactly() -> None:
    rng = np.random.default_rng(7)
    J = np.column_stack([rng.normal(0, 3000, (4, 3)), [100.0, 110.0, 150.0, 160.0]])
    offsets = rng.uniform(-0.006, 0.006, (8, 3))
    fit = fit_eye_in_hand(offsets, offsets @ J[:, :3].T + J[:, 3])
    assert fit.matrix.shape == (4, 4)
    np.testing.assert_allclose(fit.matrix, J, rtol=1e-9, atol=1e-9)


def test_too_few_collinear_or_one_sided_labels_are_refused() -> None:
    p = placements(2)
    with pytest.raises(CalibrationError, match=r"cTr \(eq. 10\): 2 labels cannot fix 3"):
        fit_eye_to_hand(p, true_pixels(p))
    line = np.column_stack([np.linspace(0.35, 0.65, 8), np.linspace(-0.1, 0.1, 8), np.zeros(8)])
    with pytest.raises(CalibrationError, match=r"cTr \(eq. 10\): the labelled inputs are degen"):
        fit_eye_to_hand(line, true_pixels(line))
    fixed_rz = placements(8) * [1, 1, 0]
    with pytest.raises(CalibrationError, match=r"feature_1 \(eq. 10 with rz\).*degenerate"):
        fit_eye_to_hand(fixed_rz, true_pixels(fixed_rz))
    p = placements(10)
    pixels = true_pixels(p)
    pixels["feature_1"][:5] = np.nan
    pixels["feature_2"][5:] = np.nan
    with pytest.raises(CalibrationError, match="no labelled image shows both features"):
        fit_eye_to_hand(p, pixels)
    with pytest.raises(CalibrationError, match=r"J \(eq. 12\).*degenerate"):
        fit_eye_in_hand(np.tile([0.001, 0.0, 0.002], (6, 1)), np.ones((6, 4)))


def test_images_to_label_are_spread_over_the_workspace() -> None:
    p = np.repeat(placements(24, seed=8), 4, axis=0)  # 4 samples at each placement
    chosen = farthest_point_order(p, 24)
    assert len({tuple(p[i]) for i in chosen}) == 24  # every placement once before any repeat
    assert len(set(farthest_point_order(p, 30))) == 30

    # spread: the chosen 8 cover the workspace far better than the worst random draw
    def covering_radius(idx):
        d = np.linalg.norm(p[:, None, :2] - p[None, idx, :2], axis=2)
        return d.min(axis=1).max()

    rng = np.random.default_rng(9)
    random = [covering_radius(rng.choice(len(p), 8, replace=False)) for _ in range(50)]
    assert covering_radius(farthest_point_order(p, 8)) < np.median(random)
    with pytest.raises(CalibrationError, match="cannot choose 200 of 96"):
        farthest_point_order(p, 200)
