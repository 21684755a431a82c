"""The review of auto-labels: its file, and what it does to the boxes that are exported."""

from __future__ import annotations

import json

import numpy as np
import pytest

from perception.calibration.calibration_file import calibrate, choose_images
from perception.dataset.directory import Dataset
from perception.dataset.label_set import EyeInHandLabel, EyeToHandLabel
from perception.errors import DatasetError, LabelError
from perception.labelling.annotator import SimulatedAnnotator
from perception.labelling.autolabel import autolabel
from perception.labelling.review import Review, apply_review

ETH, EIH = "eye_to_hand/000004.png", "eye_in_hand/000007.png"


def test_round_trip_and_errors_that_name_the_field(tmp_path) -> None:
    path = tmp_path / "review.json"
    assert Review.load(path) == Review()
    review = Review(
        frozenset({EIH}),
        {
            ETH: EyeToHandLabel(
                (640, 480), dict.fromkeys(("board_origin", "feature_1", "feature_2"), (10.0, 20.0))
            )
        },
    )
    review.save(path)
    assert Review.load(path) == review
    d = json.loads(path.read_text())
    d["corrected"][ETH]["points"]["feature_1"] = {"uv": [900, 20]}
    path.write_text(json.dumps(d))
    with pytest.raises(LabelError, match=r"feature_1.uv = \[900.0, 20.0\] lies outside"):
        Review.load(path)
    path.write_text(json.dumps({"schema": "cm4rasse.review/1", "rejected": [3], "corrected": {}}))
    with pytest.raises(LabelError, match="rejected must be a list of image ids"):
        Review.load(path)


@pytest.mark.slow
def test_rejected_images_leave_and_corrected_ones_take_their_label(tmp_path, staged_dataset):
    dataset = Dataset.load(staged_dataset(tmp_path))
    ids = [i for ids in choose_images(dataset, 4).values() for i in ids]
    cal = calibrate(dataset, SimulatedAnnotator(0.5).label(dataset, ids))
    boxes = autolabel(dataset, cal)
    points = {"board_origin": (300.0, 200.0), "feature_1": (250.0, 210.0), "feature_2": None}
    corrected = {ETH: EyeToHandLabel((640, 480), points), EIH: EyeInHandLabel((256, 256), None)}
    out = apply_review(
        boxes, dataset, cal, Review(frozenset({"eye_to_hand/000001.png"}), corrected)
    )
    assert "eye_to_hand/000001.png" not in out["eye_to_hand"] and len(out["eye_to_hand"]) == 11
    board, feature_1 = out["eye_to_hand"][ETH]
    assert (board.cls, feature_1.cls) == (0, 1)
    assert np.allclose([(board.u0 + board.u1) / 2, (board.v0 + board.v1) / 2], [300, 200])
    auto = boxes["eye_to_hand"][ETH][0]  # same size as the auto-label: same footprint and map
    assert np.isclose(board.u1 - board.u0, auto.u1 - auto.u0)
    assert out["eye_in_hand"][EIH] == [] and boxes["eye_in_hand"][EIH]
    with pytest.raises(DatasetError, match="names images not in the dataset"):
        apply_review(boxes, dataset, cal, Review(frozenset({"eye_to_hand/nope.png"})))
