"""Embodied data collection (eq. 9): the holder, the motions' plans, and a tiny collection in
which the robot really picks and places the board, then label and calibrate on what it took."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import validate_mcap

from perception.dataset.directory import Dataset
from policy.experiments.embodied_collection import CollectionConfig, CollectionError, collect
from policy.skills.pick_place import MotionConfig, transit
from policy.task.task_spec import load_builtin
from recordings import iter_messages
from server.cli import main
from workcell.errors import ConfigError
from workcell.maths.spatial import Pose, quat_to_matrix
from workcell.scene import EYE_IN_HAND, EYE_TO_HAND, SceneConfig, build_model
from workcell.task_geometry import HolderGeometry, TaskKind
from workcell.workcell import Workcell, WorkcellConfig


@pytest.mark.parametrize("task", list(TaskKind), ids=str)
def test_the_holder_is_optional_and_out_of_the_eye_to_hand_view(task) -> None:
    default = build_model(SceneConfig(task=task))
    assert not any(default.geom(i).name.startswith("holder") for i in range(default.ngeom))
    h = HolderGeometry()
    with Workcell(WorkcellConfig(scene=SceneConfig(task=task, holder=h))) as cell:
        names = {cell.model.geom(i).name for i in range(cell.model.ngeom)}
        assert "holder" in names and ("holder_post" in names) == (task is TaskKind.GEAR)
        (x, y), top = h.xy, h.height + h.depth
        corners = np.array(
            [
                [x + dx, y + dy, z]
                for dx in (-h.half, h.half)
                for dy in (-h.half, h.half)
                for z in (0.0, top)
            ]
        )
        assert not cell.camera(EYE_TO_HAND).in_view(corners).any()


def test_transit_lifts_crosses_and_descends() -> None:
    cfg = MotionConfig()
    a = Pose(np.array([0.3, -0.3, 0.2]), np.eye(3))
    b = Pose(np.array([0.5, 0.1, 0.1]), np.eye(3))
    tau = transit(a, b, lift=0.05, approach=0.08, cfg=cfg, speed=0.25)
    ends = [s.goal.p for s in tau.segments]
    np.testing.assert_allclose(ends, [a.p + [0, 0, 0.05], b.p + [0, 0, 0.08], b.p])
    assert len(transit(a, b, 0.0, 0.0, cfg, 0.25).segments) == 1
    with pytest.raises(ConfigError):
        MotionConfig(hover=0.0)
    with pytest.raises(ConfigError):
        CollectionConfig(points=0, poses=2)


def _in_hand(entry) -> Pose:
    """The object's pose in the TCP frame from one ``/tf`` message."""
    frames = {f["child_frame_id"]: f for f in entry.message["transforms"]}

    def pose(name: str) -> Pose:
        t, q = frames[name]["translation"], frames[name]["rotation"]
        return Pose(
            np.array([t["x"], t["y"], t["z"]]),
            quat_to_matrix(np.array([q["w"], q["x"], q["y"], q["z"]])),
        )

    return pose("tcp").inverse() @ pose("object")


def _assert_placed_as_commanded(dataset: Dataset, start) -> None:
    """Every sample's true board pose within 2 mm and 0.5° of the commanded placement, and
    the board really went somewhere else than where it started."""
    true = np.array([s.truth[EYE_TO_HAND].board for s in dataset.samples])
    commanded = np.array([s.placement for s in dataset.samples])
    assert np.linalg.norm(true[:, :2] - commanded[:, :2], axis=1).max() < 0.002
    assert np.degrees(np.abs(true[:, 5] - commanded[:, 2])).max() < 0.5
    assert np.linalg.norm(true[:, :2] - np.array(start[:2]), axis=1).max() > 0.03


#: How far the re-gripped object may sit from where it sat in the hand: the holder's radial
#: play (its sleeve or post leaves ``clearance / 2`` around the object) plus 1 mm of pick error.
#: The gear measured 1.68 mm, of which its 1 mm play on the post is most; a bound of 1.5 mm
#: had flipped on 1e-16 changes and on the gear's collision boxes.
BACK_IN_HAND = HolderGeometry().clearance / 2 + 0.001


def _assert_object_back_in_hand(mcap) -> None:
    """At the end the object sits in the hand as at the start: within ``BACK_IN_HAND``, its
    axis within 1° (it may have turned about its axis: the holder lets it)."""
    tf = list(iter_messages(mcap, {"/tf"}))
    first, last = _in_hand(tf[0]), _in_hand(tf[-1])
    tilt = np.degrees(np.arccos(np.clip(first.R[:, 2] @ last.R[:, 2], -1.0, 1.0)))
    offset = np.linalg.norm(first.p - last.p)
    assert offset < BACK_IN_HAND and tilt < 1.0, (first.p - last.p, tilt)


@pytest.mark.slow
def test_embodied_collection_places_the_board_and_calibrates(tmp_path, capsys) -> None:
    """3 placements × 2 offsets of the peg task through the CLI: the board lies where it was
    put, the peg is back in the hand, the offsets are the plan's, the recording validates, and
    ``label --simulated`` and ``calibrate`` run on the dataset."""
    home = ["--home", str(tmp_path)]
    main(
        [
            *home,
            "dataset",
            "collect",
            "--task",
            "peg",
            "--points",
            "3",
            "--poses",
            "2",
            "--dataset",
            "e",
            "--json",
        ]
    )
    result = json.loads(capsys.readouterr().out)
    dataset = Dataset.load(tmp_path / "datasets" / "e")
    assert result["samples"] == len(dataset.samples) == 6
    assert dataset.collection["method"] == "embodied" and dataset.collection["variation"]
    _assert_placed_as_commanded(dataset, CollectionConfig(1, 1).start)
    assert result["placement_error"]["max_mm"] < 2.0
    offsets = np.array([s.offset for s in dataset.samples])
    assert np.abs(offsets[:, :2]).max() <= 0.0065 and len(np.unique(offsets[:, 0])) == 6
    counts = validate_mcap(result["recording"])
    assert counts["/camera/eye_to_hand"] == counts["/camera/eye_in_hand"] == 6
    assert counts["/skill"] > 100 and counts["/tf/board_estimate"] == 3
    _assert_object_back_in_hand(result["recording"])
    main([*home, "dataset", "label", "--dataset", "e", "--k", "6", "--json"])
    main([*home, "dataset", "calibrate", "--dataset", "e", "--json"])
    std = json.loads(capsys.readouterr().out.splitlines()[-1])["std"]
    assert std["all"]["rTc_mm"] < 3.0 and std["all"]["J_px"] < 10.0, std


def test_a_failed_placement_keeps_the_samples_taken_before_it(tmp_path, monkeypatch) -> None:
    """The second of two placements times out: the error says so, and the first placement's
    samples are a dataset that loads, whose record says why the collection stopped."""
    from policy.experiments import embodied_collection as collection

    real = collection._run_placement

    def second_fails(ctx, plan, i):
        if i == 1:
            raise CollectionError("placement 1: timeout in offset0: reached not reached")
        real(ctx, plan, i)

    monkeypatch.setattr(collection, "_run_placement", second_fails)
    cfg = CollectionConfig(points=2, poses=2, seed=1, variation=None)
    with pytest.raises(CollectionError, match="the 2 samples taken before it are written"):
        collect(tmp_path / "d", load_builtin(TaskKind.PEG), cfg)
    dataset = Dataset.load(tmp_path / "d")
    assert len(dataset.samples) == 2 and len({s.placement for s in dataset.samples}) == 1
    assert all(set(s.images) == {EYE_TO_HAND, EYE_IN_HAND} for s in dataset.samples)
    assert dataset.collection["outcome"].startswith("placement 1: timeout")

    def first_fails(ctx, plan, i):
        raise CollectionError(f"placement {i}: aborted in park_over")

    monkeypatch.setattr(collection, "_run_placement", first_fails)
    with pytest.raises(CollectionError, match="placement 0: aborted in park_over$"):
        collect(tmp_path / "e", load_builtin(TaskKind.PEG), cfg)
    assert not (tmp_path / "e" / "dataset.json").exists()  # nothing taken: nothing written


@pytest.mark.slow
def test_gear_goes_over_the_post_and_back_into_the_hand(tmp_path) -> None:
    """One gear placement without scene variation: the gear parks on the post, the board is
    placed, the gear is re-gripped as deep as it sat (the closing fingers' rise undone)."""
    mcap = tmp_path / "c.mcap"
    cfg = CollectionConfig(points=1, poses=1, seed=1)
    dataset = collect(tmp_path / "d", load_builtin(TaskKind.GEAR), cfg, mcap)
    _assert_placed_as_commanded(dataset, cfg.start)
    _assert_object_back_in_hand(mcap)
    assert set(dataset.samples[0].images) == {EYE_TO_HAND, EYE_IN_HAND}
