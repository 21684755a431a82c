"""The labelling, calibration and auto-labelling steps on a dataset directory, as the CLI and
the dashboard run them. Each reads its inputs from the directory, refuses clearly when they
are missing or malformed, writes its output atomically, and returns its figures."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from perception.calibration.calibration_file import (
    CALIBRATION,
    Calibration,
    calibrate,
    calibration_std,
    choose_images,
    eye_in_hand_observations,
    eye_to_hand_observations,
)
from perception.calibration.fits import refine_eye_in_hand, refine_eye_to_hand
from perception.dataset.directory import MANUAL_LABELS, Dataset
from perception.dataset.label_set import LabelSet
from perception.labelling.annotator import SimulatedAnnotator
from perception.labelling.autolabel import CENTRE_POINT, autolabel
from perception.labelling.export import export_all
from perception.labelling.review import REVIEW, Review, apply_review
from workcell.scene import EYE_IN_HAND, EYE_TO_HAND


def label_simulated(root: Path, k: int, sigma_px: float = 2.0, seed: int = 0) -> dict:
    """The simulated annotator labels the k + k images a person would be asked for."""
    dataset = Dataset.load(root)
    chosen = choose_images(dataset, k)
    ids = [i for camera_ids in chosen.values() for i in camera_ids]
    labels = SimulatedAnnotator(sigma_px, seed).label(dataset, ids)
    labels.save(dataset.root / MANUAL_LABELS)
    return {"written": str(dataset.root / MANUAL_LABELS), "images": chosen}


def calibrate_dataset(root: Path) -> dict:
    """Fit eq. 10–12 from ``labels/manual.json``; write ``calibration.json``; Table I's STDs."""
    dataset = Dataset.load(root)
    labels = LabelSet.load(dataset.root / MANUAL_LABELS)
    cal = calibrate(dataset, labels)
    cal.save(dataset.root / CALIBRATION)
    std = calibration_std(cal, dataset, labels)
    return {"written": str(dataset.root / CALIBRATION), "annotator": labels.annotator, "std": std}


#: A refit is kept only if its RMS residual on a person's clicks is at most this many times
#: the clicks' noise, as their own fit estimates it. An unbiased refit scores about 1 (at k = 8
#: a perfect one is refused 1–2 % of the time); one from a detector that misplaces its boxes
#: by more than about the clicks' noise is refused.
AGREEMENT = 1.5
#: Unknowns of each map for one output coordinate pair or box: ``cTr`` 2 × 3, a feature map
#: 5 (``perception.calibration.fits``), ``J`` 4 × 4.
UNKNOWNS = {"cTr_px": 6, "features_px": 5, "J_px": 16}
#: Fewest labelled coordinates beyond a map's unknowns that estimate the clicks' noise; with
#: fewer (k = 4 for ``J``) a refit cannot be judged, and is refused.
MIN_DOF = 6


def refine_calibration(
    root: Path,
    global_model: Path,
    attention_model: Path | None = None,
    min_score: float = 0.3,
    out: Path | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict:
    """Refit ``calibration.json`` on a detector's boxes over every image of the dataset.

    Two uses, the same step: *self-calibration* before auto-labelling, with the pre-trained
    detectors (they learnt exact boxes on the rendered set, so their errors are independent of
    the clicks'), and *refinement* after fine-tuning, with the fine-tuned ones (consistent with
    what localisation reads). The global detector finds the board and its features in every
    eye-to-hand image; their box centres against the commanded placements refit ``cTr``,
    ``rTc`` and the feature maps (``perception.calibration.fits.refine_eye_to_hand``); the
    attention detector's ROI boxes against the offsets refit ``J``. The k manual labels stay
    the only human input and the judge (:func:`agreement`): a refit that disagrees with them,
    or that they are too few to judge, is not used, and the map it would have replaced stays.
    ``refined_with`` records each refit, where each map now comes from (``maps``: a model, or
    ``clicks``) and the calibration's earlier record (``previous``). Writes ``out`` (default:
    the dataset's ``calibration.json``, replaced). Returns Table I's STDs of the result and
    ``refined_with``. ``progress(done, total)`` after each image a detector has looked at.
    """
    from perception.detector.model import Detector  # torch only for this step

    dataset = Dataset.load(root)
    labels = LabelSet.load(dataset.root / MANUAL_LABELS)
    cal = Calibration.load(dataset.root / CALIBRATION)
    samples = dataset.samples
    passes = 1 if attention_model is None else 2
    tick = _counter(passes * len(samples), progress)
    found = _best_boxes(Detector.load(global_model), dataset, EYE_TO_HAND, min_score, tick)
    pixels = {
        point: np.array([_centre(f.get(cls)) for f in found]) for cls, point in CENTRE_POINT.items()
    }
    placements = np.array([s.placement for s in samples])
    eye_to_hand, rejected = refine_eye_to_hand(placements, pixels)
    J, refined = cal.J, {"global": str(global_model), "images": len(samples), "rejected": rejected}
    if attention_model is not None:
        rois = _best_boxes(Detector.load(attention_model), dataset, EYE_IN_HAND, min_score, tick)
        boxes = np.array([f["roi"].box if "roi" in f else [np.nan] * 4 for f in rois])
        J, refined["rejected"]["roi"] = refine_eye_in_hand([s.offset for s in samples], boxes)
        refined["attention"] = str(attention_model)
    verdict = agreement(Calibration(eye_to_hand, J, cal.labelled), dataset, labels)
    if attention_model is None:
        del verdict["J"]  # nothing refitted
    kept = {m: m in verdict and verdict[m]["kept"] for m in ("eye_to_hand", "J")}
    before = (cal.refined_with or {}).get("maps", {})
    maps = {m: before.get(m, "clicks") for m in kept}
    maps |= {
        m: str(model)
        for m, model in (("eye_to_hand", global_model), ("J", attention_model))
        if kept[m]
    }
    refined |= {"agreement": verdict, "maps": maps, "previous": cal.refined_with}
    new = Calibration(
        eye_to_hand if kept["eye_to_hand"] else cal.eye_to_hand,
        J if kept["J"] else cal.J,
        cal.labelled,
        refined,
    )
    out = Path(out) if out else dataset.root / CALIBRATION
    new.save(out)
    std = calibration_std(new, dataset, labels)
    return {"written": str(out), "refined_with": refined, "std": std}


def agreement(refit: Calibration, dataset: Dataset, labels: LabelSet) -> dict:
    """How a refit's maps agree with the person's clicks: for the eye-to-hand maps (``cTr``
    and the features, each judged) and for ``J``, the refit's RMS residual on the clicks, the
    clicks' noise ``σ̂`` — their own fit's RMS residual ``r`` over ``n`` labelled coordinates
    and ``p`` unknowns, ``σ̂ = r √(n / (n − p))`` — of the map that agrees least, and whether
    the refit is kept: every map within ``AGREEMENT`` σ̂, and ``n − p ≥ MIN_DOF`` for each."""
    mine = calibration_std(refit, dataset, labels)["manual"]
    clicks = calibration_std(calibrate(dataset, labels), dataset, labels)["manual"]
    _, pixels = eye_to_hand_observations(dataset, labels)
    seen = {n: int(np.isfinite(uv).all(axis=1).sum()) for n, uv in pixels.items()}
    counts = {  # (labelled coordinates, unknowns) of each map
        "cTr_px": (2 * seen["board_origin"], UNKNOWNS["cTr_px"]),
        "features_px": (
            2 * sum(v for n, v in seen.items() if n != "board_origin"),
            UNKNOWNS["features_px"] * (len(seen) - 1),
        ),
        "J_px": (4 * len(eye_in_hand_observations(dataset, labels)[0]), UNKNOWNS["J_px"]),
    }

    def judged(keys: tuple[str, ...]) -> dict:
        if any(n - p < MIN_DOF for n, p in (counts[k] for k in keys)):
            return {
                "refit_px": None,
                "clicks_noise_px": None,
                "kept": False,
                "why": f"too few clicks to judge a refit (fewer than {MIN_DOF} beyond "
                "the map's unknowns)",
            }
        noise = {k: clicks[k] * np.sqrt(counts[k][0] / (counts[k][0] - counts[k][1])) for k in keys}
        worst = max(keys, key=lambda k: mine[k] / noise[k])
        return {
            "refit_px": round(mine[worst], 3),
            "clicks_noise_px": round(float(noise[worst]), 3),
            "kept": all(mine[k] <= AGREEMENT * noise[k] for k in keys),
        }

    return {"eye_to_hand": judged(("cTr_px", "features_px")), "J": judged(("J_px",))}


def _counter(total: int, progress: Callable[[int, int], None] | None) -> Callable[[], None]:
    """A callable that counts one more of ``total`` and tells ``progress``."""
    done = 0

    def tick() -> None:
        nonlocal done
        done += 1
        if progress is not None:
            progress(done, total)

    return tick


def _best_boxes(
    detector, dataset: Dataset, camera: str, min_score: float, tick: Callable[[], None]
) -> list[dict]:
    """The best detection per class on each sample's ``camera`` image, in sample order."""
    from perception.detector.data import load_image

    found = []
    for s in dataset.samples:
        image = load_image(dataset.root / s.images[camera])
        found.append(detector.best_per_class(image, min_score))
        tick()
    return found


def _centre(detection) -> list[float]:
    return [np.nan, np.nan] if detection is None else list(detection.centre)


def autolabel_dataset(root: Path, val_fraction: float = 0.2, seed: int = 0) -> dict:
    """Label every image from ``calibration.json``, apply the review (``labels/review.json``:
    rejected images left out, corrected ones relabelled) and export YOLO and COCO datasets."""
    dataset = Dataset.load(root)
    cal = Calibration.load(dataset.root / CALIBRATION)
    review = Review.load(dataset.root / REVIEW)
    boxes = apply_review(autolabel(dataset, cal), dataset, cal, review)
    counts = export_all(dataset, boxes, val_fraction, seed)
    reviewed = {"rejected": len(review.rejected), "corrected": len(review.corrected)}
    return {"written": str(dataset.root / "export"), "images": counts, "review": reviewed}
