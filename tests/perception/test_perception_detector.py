"""Fast unit tests of the detector's maths: box IoU and NMS against brute force, target
encoding and decoding round trips, the input warp, the config and model-file refusals."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from perception.boxes import batched_nms, box_iou, nms
from perception.detector.data import input_affine, warp_boxes
from perception.detector.model import Detector
from perception.detector.network import STRIDE, CenterNetLite, DetectorConfig
from perception.detector.targets import decode, detection_loss, encode
from perception.errors import DetectorError
from perception.localisation import camera_to_pixel, global_crop, pixel_box
from perception.workflow.detector_metrics import box_error, summarise_box_errors
from workcell.cameras import CameraModel
from workcell.maths.spatial import Pose


def random_boxes(rng: np.random.Generator, n: int) -> torch.Tensor:
    lo = rng.uniform(0, 50, (n, 2))
    return torch.tensor(np.concatenate([lo, lo + rng.uniform(0.5, 30, (n, 2))], 1))


def iou_brute(a, b) -> float:
    iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = iw * ih
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000))
def test_box_iou_matches_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    a, b = random_boxes(rng, 5), random_boxes(rng, 7)
    got = box_iou(a, b).numpy()
    want = np.array([[iou_brute(x.tolist(), y.tolist()) for y in b] for x in a])
    np.testing.assert_allclose(got, want, atol=1e-9)
    np.testing.assert_allclose(np.diag(box_iou(a, a).numpy()), 1.0)


def test_box_iou_of_known_boxes() -> None:
    a = torch.tensor([[0.0, 0, 10, 10]])
    b = torch.tensor([[5.0, 0, 15, 10], [20, 20, 30, 30], [0, 0, 0, 0]])
    np.testing.assert_allclose(box_iou(a, b).numpy(), [[1 / 3, 0.0, 0.0]])


def nms_brute(boxes: torch.Tensor, scores: torch.Tensor, t: float) -> list[int]:
    """Keep a box iff no kept box with a higher score overlaps it by more than t."""
    kept: list[int] = []
    for i in sorted(range(len(scores)), key=lambda i: (-float(scores[i]), i)):
        if all(iou_brute(boxes[i].tolist(), boxes[k].tolist()) <= t for k in kept):
            kept.append(i)
    return kept


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from([0.3, 0.5, 0.7]))
def test_nms_matches_brute_force(seed: int, t: float) -> None:
    rng = np.random.default_rng(seed)
    boxes, scores = random_boxes(rng, 12), torch.tensor(rng.random(12))
    assert nms(boxes, scores, t).tolist() == nms_brute(boxes, scores, t)


def test_batched_nms_keeps_overlapping_boxes_of_other_classes() -> None:
    boxes = torch.tensor([[0.0, 0, 10, 10], [1, 1, 11, 11], [0, 0, 10, 10]])
    scores = torch.tensor([0.9, 0.8, 0.7])
    kept = batched_nms(boxes, scores, torch.tensor([0, 0, 1]), 0.5)
    assert kept.tolist() == [0, 2]
    assert batched_nms(boxes[:0], scores[:0], torch.tensor([], dtype=torch.long), 0.5).numel() == 0


def test_encoding_then_decoding_gives_the_boxes_back() -> None:
    boxes = np.array([[10.3, 20.7, 30.1, 33.9], [60.0, 8.5, 71.25, 19.0], [5, 50, 12, 60]])
    classes = np.array([0, 2, 1])
    t = encode(boxes, classes, 3, (24, 20), STRIDE)
    assert t["heat"].shape == (3, 20, 24) and t["mask"].sum() == 3
    assert t["heat"].max() == 1.0 and (t["heat"] == 1.0).sum() == 3
    # perfect outputs: logits that peak where the targets do
    logits = torch.logit(torch.from_numpy(t["heat"]).clamp(1e-4, 1 - 1e-4))[None]
    (dets,) = decode(
        logits, torch.from_numpy(t["size"])[None], torch.from_numpy(t["offset"])[None], STRIDE
    )
    got = sorted(((d.cls, *d.box) for d in dets[:3]), key=lambda r: r[1])
    want = sorted(((c, *b) for c, b in zip(classes, boxes, strict=True)), key=lambda r: r[1])
    np.testing.assert_allclose(np.array(got), np.array(want, dtype=float), atol=1e-4)


def test_the_centre_cell_and_its_eight_neighbours_each_learn_the_whole_box() -> None:
    box = np.array([[21.0, 13.0, 47.0, 31.0]])  # centre (34, 22) px: cell (8, 5) at stride 4
    t = encode(box, np.array([0]), 1, (16, 12), STRIDE)
    ys, xs = np.nonzero(t["weight"])
    window = [(y, x) for y in (4, 5, 6) for x in (7, 8, 9)]
    assert sorted(zip(ys.tolist(), xs.tolist(), strict=True)) == window
    np.testing.assert_allclose(t["weight"][4:7, 7:10], t["heat"][0, 4:7, 7:10])
    assert t["weight"][5, 8] == 1.0 and t["weight"][4:7, 7:10].sum() < 9.0
    for y, x in zip(ys, xs, strict=True):
        np.testing.assert_allclose((np.array([x, y]) + t["offset"][:, y, x]) * STRIDE, [34, 22])
        np.testing.assert_allclose(t["size"][:, y, x] * STRIDE, [26, 18])


def test_a_box_on_the_grid_s_edge_keeps_the_cells_of_its_window_that_are_on_the_grid() -> None:
    t = encode(np.array([[0.0, 0.0, 6.0, 6.0]]), np.array([0]), 1, (8, 8), STRIDE)
    ys, xs = np.nonzero(t["weight"])
    assert sorted(zip(ys.tolist(), xs.tolist(), strict=True)) == [(0, 0), (0, 1), (1, 0), (1, 1)]


def test_the_loss_reads_the_neighbours_regression_too() -> None:
    t = encode(np.array([[21.0, 13.0, 47.0, 31.0]]), np.array([0]), 1, (16, 12), STRIDE)
    targets = {k: torch.from_numpy(v)[None] for k, v in t.items()}
    heat = torch.logit(targets["heat"].clamp(1e-3, 1 - 1e-3))
    right = detection_loss((heat, targets["size"], targets["offset"]), targets)[1]
    size = targets["size"].clone()
    size[0, :, 4, 7] += 1.0  # one neighbour of the centre cell (5, 8) gets the size wrong
    wrong = detection_loss((heat, size, targets["offset"]), targets)[1]
    assert wrong["size"] - right["size"] == pytest.approx(2 * t["weight"][4, 7], rel=1e-5)


def test_two_boxes_of_a_class_two_cells_apart_decode_as_they_were_encoded() -> None:
    boxes = np.array([[12.0, 12.0, 32.0, 32.0], [20.0, 12.0, 40.0, 32.0]])  # 8 px apart
    t = encode(boxes, np.array([0, 0]), 1, (16, 16), STRIDE)
    logits = torch.logit(torch.from_numpy(t["heat"]).clamp(1e-4, 1 - 1e-4))[None]
    size, offset = (torch.from_numpy(t[k])[None] for k in ("size", "offset"))
    both = (torch.cat([logits, logits]), torch.cat([size, size]), torch.cat([offset, offset]))
    for dets in decode(*both, STRIDE, min_score=0.5):  # and the batch's second image alike
        got = sorted(d.box for d in dets)
        np.testing.assert_allclose(np.array(got), boxes, atol=1e-4)


def test_decoding_averages_the_boxes_of_a_peak_s_cells_by_their_heat() -> None:
    heat = torch.full((1, 1, 8, 8), -20.0)
    heat[0, 0, 3, 3], heat[0, 0, 3, 2], heat[0, 0, 3, 4] = 2.0, 0.0, -1.0
    size = torch.full((1, 2, 8, 8), 4.0)
    cells = torch.arange(8.0)
    offset = torch.stack([3.5 - cells.expand(8, 8), 3.5 - cells[:, None].expand(8, 8)])[None]
    offset[0, 0, 3, 2] += 0.75  # every cell points at (14, 14) px; the left one 3 px right
    (dets,) = decode(heat, size, offset, STRIDE, min_score=0.05)
    p = torch.sigmoid(torch.tensor([2.0, 0.0, -1.0]))
    shift = 3.0 * p[1] / p.sum()
    np.testing.assert_allclose(dets[0].box, [6 + shift, 6, 22 + shift, 22], atol=1e-5)
    assert dets[0].score == pytest.approx(float(p[0]))


def test_encoding_skips_boxes_whose_centre_is_off_the_grid() -> None:
    t = encode(np.array([[-20.0, 0, -10, 10], [0, 0, 0, 8]]), np.array([0, 0]), 1, (8, 8), STRIDE)
    assert t["mask"].sum() == 0 and t["heat"].max() == 0


def test_loss_is_lower_for_the_right_answer() -> None:
    t = encode(np.array([[8.0, 8, 24, 20]]), np.array([0]), 1, (16, 16), STRIDE)
    targets = {k: torch.from_numpy(v)[None] for k, v in t.items()}
    right = (torch.logit(targets["heat"].clamp(1e-3, 1 - 1e-3)), targets["size"], targets["offset"])
    wrong = (torch.zeros(1, 1, 16, 16), torch.zeros(1, 2, 16, 16), torch.zeros(1, 2, 16, 16))
    assert detection_loss(right, targets)[0] < 0.2 * detection_loss(wrong, targets)[0]


def test_input_affine_maps_the_crop_and_mirrors() -> None:
    cfg = DetectorConfig("attention", ("roi",), (0, 0, 256, 256), (128, 128))
    M = input_affine(cfg, shift=(4.0, -2.0))
    np.testing.assert_allclose(M @ [4.0, -2.0, 1.0], [0, 0])
    F = input_affine(cfg, flip=True)
    boxes, _ = warp_boxes(np.array([[0.0, 0, 64, 32]]), np.array([0]), F, cfg.input_size)
    np.testing.assert_allclose(boxes, [[96, 0, 128, 16]])
    clipped, cls = warp_boxes(np.array([[-60.0, 0, 10, 10]]), np.array([0]), M, cfg.input_size)
    assert len(clipped) == 0 and len(cls) == 0  # under MIN_VISIBLE of it is left


def test_config_refuses_bad_values_and_round_trips() -> None:
    for bad in (
        dict(view="side"),
        dict(classes=()),
        dict(input_size=(100, 96)),
        dict(crop=(10, 0, 5, 10)),
        dict(width=6),
    ):
        kw = dict(view="global", classes=("a",), crop=(0, 0, 64, 64), input_size=(64, 64)) | bad
        with pytest.raises(DetectorError):
            DetectorConfig(**kw)
    cfg = DetectorConfig.for_view("global", (96, 16, 544, 464))
    assert cfg.input_size == (448, 448) and cfg.scale == (1.0, 1.0)
    assert DetectorConfig.from_json(cfg.to_json()) == cfg
    with pytest.raises(DetectorError, match="malformed"):
        DetectorConfig.from_json({"view": "global"})


def test_network_output_shapes() -> None:
    cfg = DetectorConfig("global", ("a", "b", "c"), (0, 0, 96, 64), (96, 64), width=8)
    heat, size, offset = CenterNetLite(cfg)(torch.rand(2, 3, 64, 96))
    assert heat.shape == (2, 3, 16, 24) and size.shape == offset.shape == (2, 2, 16, 24)


def test_frozen_inference_net_computes_what_the_network_does() -> None:
    cfg = DetectorConfig("global", ("a", "b", "c"), (0, 0, 96, 64), (96, 64), width=8)
    det = Detector(cfg)
    for bn in (m for m in det.net.modules() if isinstance(m, torch.nn.BatchNorm2d)):
        bn.running_mean.uniform_(-0.5, 0.5)  # statistics that folding must carry over
        bn.running_var.uniform_(0.5, 2.0)
    x = torch.rand(3, 3, 64, 96)  # any batch size
    with torch.no_grad():
        for got, want in zip(det.inference_net(x), det.net(x), strict=True):
            assert torch.allclose(got, want, atol=1e-5)


def test_model_file_round_trips_and_refuses_missing_or_corrupt(tmp_path) -> None:
    cfg = DetectorConfig("attention", ("roi",), (0, 0, 64, 64), (64, 64), width=8)
    det = Detector(cfg, meta={"note": "test"})
    det.save(tmp_path / "m" / "model.pt")
    back = Detector.load(tmp_path / "m")
    assert back.cfg == cfg and back.meta == {"note": "test"}
    image = np.random.default_rng(0).integers(0, 255, (64, 64, 3), dtype=np.uint8)
    assert det.detect(image) == back.detect(image)
    with pytest.raises(DetectorError, match="no such detector model"):
        Detector.load(tmp_path / "absent")
    (tmp_path / "bad.pt").write_bytes(b"not a torch file")
    with pytest.raises(DetectorError, match="not a readable"):
        Detector.load(tmp_path / "bad.pt")
    torch.save({"schema": "other"}, tmp_path / "other.pt")
    with pytest.raises(DetectorError, match="schema"):
        Detector.load(tmp_path / "other.pt")


def test_global_crop_holds_the_workspace_on_a_32_px_grid() -> None:
    down = Pose(np.array([0.5, 0.0, 0.95]), np.diag([1.0, -1.0, -1.0]))
    cam = CameraModel("eye_to_hand", 640, 480, 40.0, down)
    s_uncon = ((0.325, 0.675), (-0.175, 0.175))
    u0, v0, u1, v1 = global_crop(camera_to_pixel(cam, 0.06), (640, 480), s_uncon)
    assert (u1 - u0) % 32 == 0 and (v1 - v0) % 32 == 0 and 0 <= u0 and u1 <= 640 and v1 <= 480
    corners = [[x, y, 0.04] for x, y in itertools.product((0.3, 0.7), (-0.2, 0.2))]
    uv = cam.project(np.array(corners))
    assert np.all(uv >= [u0, v0]) and np.all(uv <= [u1, v1])


def test_pixel_box_rounds_out_and_stays_in_the_image() -> None:
    assert pixel_box((10.2, 5.7, 20.1, 30.0), 64, 48) == (10, 5, 21, 30)
    assert pixel_box((-5.0, -5, 100, 100), 64, 48) == (0, 0, 64, 48)
    assert pixel_box((63.5, 47.5, 63.6, 47.6), 64, 48) == (62, 46, 64, 48)


def test_box_errors_of_a_shifted_a_wider_a_flatter_and_a_missed_box() -> None:
    truth = np.array([10.0, 10.0, 30.0, 20.0])  # 20 × 10 px
    exact = box_error(truth, truth.copy())
    assert exact == {"iou": 1.0, "centre_px": 0.0, "dw_px": 0.0, "dh_px": 0.0}
    diagonal = box_error(truth, truth + [3.0, 4.0, 3.0, 4.0])  # centre 5 px off, same size
    assert diagonal["centre_px"] == 5.0 and diagonal["dw_px"] == diagonal["dh_px"] == 0.0
    assert diagonal["iou"] == pytest.approx(17 * 6 / (2 * 200 - 17 * 6))
    wider = box_error(truth, truth + [-1.0, 0.0, 1.0, 0.0])
    assert wider["iou"] == pytest.approx(200 / 220) and wider["dw_px"] == 2.0
    assert wider["centre_px"] == 0.0 and wider["dh_px"] == 0.0
    flatter = box_error(truth, truth + [0.0, 1.0, -2.0, -1.0])  # 18 × 8 px, inside
    assert flatter["dw_px"] == -2.0 and flatter["dh_px"] == -2.0
    assert flatter["iou"] == pytest.approx(144 / 200) and flatter["centre_px"] == 1.0
    errors = [exact, diagonal, wider, flatter, box_error(truth, None)]
    f = summarise_box_errors(errors, [20.0, 20.0, 20.0, 20.0, 30.0])
    assert f["boxes"] == 5 and f["missed"] == 1 and f["size_px"] == 22.0
    ious = [1.0, 102 / 298, 200 / 220, 144 / 200, 0.0]
    assert f["iou_mean"] == pytest.approx(np.mean(ious))
    assert (f["iou_ge_0.5"], f["iou_ge_0.75"], f["iou_ge_0.85"], f["iou_ge_0.95"]) == (
        0.6,
        0.4,
        0.4,
        0.2,
    )
    assert f["centre_mean_px"] == 1.5 and f["centre_p95_px"] == pytest.approx(4.4)
    assert f["dw_mean_px"] == 0.0 and f["dw_abs_px"] == 1.0
    assert f["dh_mean_px"] == -0.5 and f["dh_abs_px"] == 0.5
