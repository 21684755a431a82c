"""Evaluating a detector: Table II's precision, recall, mAP@.5 and mAP@.5:.95 by the standard
COCO evaluator (pycocotools) on a COCO json, the board localisation error of eq. 3–4 against
the simulator's ground truth, the inference time per image, and per-class box errors (IoU,
centre, width and height: why boxes miss the strict IoUs of mAP@.5:.95).

mAP@.5:.95 and mAP@.5 are ``COCOeval``'s first two statistics (all areas, 100 detections).
Precision and recall are at the operating point that localisation uses: detections with a
confidence of at least ``MIN_SCORE``, matched by ``COCOeval`` at IoU 0.5 — as YOLO reports
them next to mAP.
"""

from __future__ import annotations

import contextlib
import io
import time
from pathlib import Path

import numpy as np
import torch
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from perception.boxes import box_iou
from perception.calibration.fits import EyeToHandCalibration, wrap_angle
from perception.dataset.directory import Dataset
from perception.detector.data import load_image
from perception.detector.model import Detector, best_per_class
from perception.detector.targets import Detection
from perception.errors import DetectorError
from perception.localisation import MIN_SCORE, pose_from_detections
from workcell.scene import EYE_TO_HAND


def _quiet(f, *args):
    """pycocotools prints its progress; keep it out of the command's output."""
    with contextlib.redirect_stdout(io.StringIO()):
        return f(*args)


def detect_all(detector: Detector, paths: list[Path]) -> tuple[list[list[Detection]], float]:
    """Detections of every image (confidence ≥ 0.01, for the mAP) and the mean inference time
    (ms per image: preprocessing, network and decoding, one image at a time, after one untimed
    call that builds the frozen network)."""
    out, seconds = [], 0.0
    if paths:
        detector.detect(load_image(paths[0]))
    for path in paths:
        image = load_image(path)
        t0 = time.perf_counter()
        out.append(detector.detect(image))
        seconds += time.perf_counter() - t0
    return out, 1e3 * seconds / max(1, len(paths))


def _precision_recall(E: COCOeval, min_score: float) -> tuple[float, float]:
    """Precision and recall at IoU 0.5 over detections with confidence ≥ ``min_score``."""
    tp = fp = n_gt = 0
    all_areas = E.params.areaRng[0]
    for e in E.evalImgs:
        if e is None or e["aRng"] != all_areas:
            continue
        scores = np.asarray(e["dtScores"])
        keep = (scores >= min_score) & ~np.asarray(e["dtIgnore"][0], bool)
        matched = np.asarray(e["dtMatches"][0]) > 0
        tp += int(np.sum(keep & matched))
        fp += int(np.sum(keep & ~matched))
        n_gt += int(np.sum(np.asarray(e["gtIgnore"]) == 0))
    precision = tp / (tp + fp) if tp + fp else 0.0
    return precision, (tp / n_gt if n_gt else float("nan"))


def coco_metrics(
    detector: Detector, coco_json: Path, root: Path, min_score: float = MIN_SCORE
) -> dict:
    """Table II's figures for one detector on the images of ``coco_json`` (``file_name``
    relative to ``root``), and the detections per ``file_name``."""
    gt = _quiet(COCO, str(coco_json))
    names = [c["name"] for c in gt.loadCats(gt.getCatIds())]
    if tuple(names) != detector.cfg.classes:
        raise DetectorError(
            f"{coco_json}: classes {names} are not the detector's " f"{list(detector.cfg.classes)}"
        )
    images = gt.loadImgs(gt.getImgIds())
    detections, ms = detect_all(detector, [root / i["file_name"] for i in images])
    results = [
        {
            "image_id": image["id"],
            "category_id": d.cls + 1,
            "bbox": [d.box[0], d.box[1], d.box[2] - d.box[0], d.box[3] - d.box[1]],
            "score": d.score,
        }
        for image, dets in zip(images, detections, strict=True)
        for d in dets
    ]
    figures = {"images": len(images), "inference_ms": ms}
    if not results:
        return figures | {"precision": 0.0, "recall": 0.0, "mAP50": 0.0, "mAP50_95": 0.0}
    E = COCOeval(gt, _quiet(gt.loadRes, results), "bbox")
    _quiet(E.evaluate)
    _quiet(E.accumulate)
    _quiet(E.summarize)
    precision, recall = _precision_recall(E, min_score)
    figures |= {"precision": precision, "recall": recall}
    figures |= {"mAP50": float(E.stats[1]), "mAP50_95": float(E.stats[0])}
    by_file = {i["file_name"]: dets for i, dets in zip(images, detections, strict=True)}
    return figures | {"detections": by_file}


def localisation_errors(
    detections: dict[str, list[Detection]],
    classes: tuple[str, ...],
    cal: EyeToHandCalibration,
    dataset: Dataset,
    fit: str = "joint",
    min_score: float = MIN_SCORE,
) -> dict:
    """The board pose from the global detections of eye-to-hand images (``fit``: see
    :func:`~perception.localisation.pose_from_detections`) against the true one: position
    error (mm) and rz error (deg), mean / 95th percentile / max; boards not found."""
    by_image = dataset.samples_by_image(EYE_TO_HAND)
    if not dataset.has_truth:
        raise DetectorError(f"{dataset.root}: no ground truth to measure localisation against")
    mm, deg, missed = [], [], 0
    for image_id, dets in detections.items():
        xyrz = pose_from_detections(best_per_class(dets, classes, min_score), cal, fit)
        if xyrz is None:
            missed += 1
            continue
        board = by_image[image_id].true(EYE_TO_HAND).board
        mm.append(1e3 * float(np.hypot(*(xyrz[:2] - board[:2]))))
        deg.append(abs(float(np.degrees(wrap_angle(xyrz[2] - board[5])))))
    return {"boards": len(detections), "not_found": missed} | _stats("mm", mm) | _stats("deg", deg)


def _stats(unit: str, values: list[float]) -> dict:
    if not values:
        return {f"{k}_{unit}": None for k in ("mean", "p95", "max")}
    v = np.asarray(values)
    return {
        f"mean_{unit}": float(v.mean()),
        f"p95_{unit}": float(np.percentile(v, 95)),
        f"max_{unit}": float(v.max()),
    }


#: IoU levels whose shares of boxes ``summarise_box_errors`` reports.
IOU_STEPS = (0.5, 0.75, 0.85, 0.95)


def box_error(truth: np.ndarray, found: np.ndarray | None) -> dict:
    """IoU, centre error and signed width / height error (px) of one box ``(u0, v0, u1, v1)``
    against its label; a missed box has IoU 0 and no pixel errors."""
    if found is None:
        return {"iou": 0.0}
    pair = torch.tensor(np.stack([found, truth]), dtype=torch.float64)
    iou = float(box_iou(pair[:1], pair[1:])[0, 0])
    centre = np.hypot(*((found[:2] + found[2:]) - (truth[:2] + truth[2:])) / 2)
    dw, dh = (found[2:] - found[:2]) - (truth[2:] - truth[:2])
    return {"iou": iou, "centre_px": float(centre), "dw_px": float(dw), "dh_px": float(dh)}


def summarise_box_errors(errors: list[dict], sizes: list[float]) -> dict:
    """Per-class figures from the errors of its boxes and their sizes (the longer side, px)."""
    iou = np.array([e["iou"] for e in errors])
    found = [e for e in errors if "centre_px" in e]
    out = {
        "boxes": len(errors),
        "missed": len(errors) - len(found),
        "iou_mean": float(iou.mean()),
        "size_px": float(np.mean(sizes)),
    }
    out |= {f"iou_ge_{t}": float((iou >= t).mean()) for t in IOU_STEPS}
    if found:
        c = np.array([e["centre_px"] for e in found])
        dw, dh = (np.array([e[k] for e in found]) for k in ("dw_px", "dh_px"))
        out |= {
            "centre_mean_px": float(c.mean()),
            "centre_p95_px": float(np.percentile(c, 95)),
            "dw_mean_px": float(dw.mean()),
            "dw_abs_px": float(np.abs(dw).mean()),
            "dh_mean_px": float(dh.mean()),
            "dh_abs_px": float(np.abs(dh).mean()),
        }
    return out
