"""The manual label file: round trip, atomic writes, and errors that name the bad field."""

from __future__ import annotations

import copy
import json

import pytest

from perception.dataset.label_set import EyeInHandLabel, EyeToHandLabel, LabelSet
from perception.errors import LabelError


def example() -> LabelSet:
    return LabelSet(
        "human",
        {
            "eye_to_hand/000003.png": EyeToHandLabel(
                (640, 480),
                {"board_origin": (312.4, 140.2), "feature_1": (250.0, 150.0), "feature_2": None},
            ),
            "eye_in_hand/000003.png": EyeInHandLabel((256, 256), (96.5, 120.0, 150.0, 171.2)),
            "eye_in_hand/000004.png": EyeInHandLabel((256, 256), None),
        },
    )


def test_round_trip_keeps_points_occlusion_and_boxes(tmp_path) -> None:
    path = tmp_path / "labels" / "manual.json"
    example().save(path)
    assert LabelSet.load(path) == example()
    d = json.loads(path.read_text())
    assert d["schema"] == "cm4rasse.labels/1"
    assert d["images"]["eye_to_hand/000003.png"]["points"]["feature_2"] == {"occluded": True}
    assert set(LabelSet.load(path).of_camera("eye_in_hand")) == {
        "eye_in_hand/000003.png",
        "eye_in_hand/000004.png",
    }


def test_save_replaces_atomically_and_leaves_no_temporary(tmp_path, monkeypatch) -> None:
    path = tmp_path / "manual.json"
    path.write_text("old")

    def crash(fd: int) -> None:
        raise OSError("disk full")

    with monkeypatch.context() as m:
        m.setattr("os.fsync", crash)
        with pytest.raises(OSError):
            example().save(path)
    assert path.read_text() == "old"  # a failed write leaves the previous file whole
    example().save(path)
    assert LabelSet.load(path) == example()
    assert [p.name for p in tmp_path.iterdir()] == ["manual.json"]


ETH = "images['eye_to_hand/000003.png']"
EIH = "images['eye_in_hand/000003.png']"


def _set(path: list, value):
    def mutate(d: dict) -> None:
        node = d
        for key in path[:-1]:
            node = node[key]
        if value is KeyError:
            del node[path[-1]]
        else:
            node[path[-1]] = value

    return mutate


@pytest.mark.parametrize(
    "mutate, message",
    [
        (_set(["schema"], "cm4rasse.labels/0"), "schema must be"),
        (_set(["annotator"], "robot"), "annotator must be one of human, simulated"),
        (_set(["images"], []), "images must be a JSON object"),
        (
            _set(["images", "eye_to_hand/000003.png", "camera"], "wrist"),
            f"{ETH}.camera must be",
        ),
        (_set(["images", "eye_to_hand/000003.png", "size"], [640]), f"{ETH}.size must be 2"),
        (
            _set(["images", "eye_to_hand/000003.png", "points", "feature_1", "uv"], [1, "a"]),
            f"{ETH}.points.feature_1.uv must be 2 numbers",
        ),
        (
            _set(["images", "eye_to_hand/000003.png", "points", "feature_1", "uv"], [700, 10]),
            f"{ETH}.points.feature_1.uv = [700.0, 10.0] lies outside the 640×480 image",
        ),
        (
            _set(["images", "eye_to_hand/000003.png", "points", "feature_2"], {"occluded": 1}),
            f"{ETH}.points.feature_2 must hold 'uv', or be",
        ),
        (
            _set(["images", "eye_to_hand/000003.png", "points", "board_origin"], KeyError),
            f"{ETH}.points must name exactly board_origin, feature_1, feature_2",
        ),
        (
            _set(["images", "eye_in_hand/000003.png", "roi", "top_left"], [160, 10]),
            f"{EIH}.roi.top_left must lie above and left of bottom_right",
        ),
        (
            _set(["images", "eye_in_hand/000003.png", "roi", "bottom_right"], KeyError),
            f"{EIH}.roi must hold 'top_left' and 'bottom_right'",
        ),
    ],
)
def test_malformed_labels_are_refused_with_the_field_named(tmp_path, mutate, message) -> None:
    d = copy.deepcopy(example().to_json())
    mutate(d)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(d))
    with pytest.raises(LabelError, match="^" + str(path).replace(".", r"\.") + ": ") as e:
        LabelSet.load(path)
    assert message in str(e.value)


def test_unreadable_label_files(tmp_path) -> None:
    with pytest.raises(LabelError, match="no such label file"):
        LabelSet.load(tmp_path / "missing.json")
    (tmp_path / "broken.json").write_text("{")
    with pytest.raises(LabelError, match="not valid JSON"):
        LabelSet.load(tmp_path / "broken.json")
