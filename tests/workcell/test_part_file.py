"""Tasks as data (issue 24): the part-and-board file ``cm4rasse.part/1`` reads back to the
geometry it wrote, refuses a part that cannot be built with one line naming the field, and a
part that is not a built-in one builds a scene whose fit is as real as the built-ins'."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import part_dict, pin16, with_field

from workcell.maths.spatial import Pose, rpy_to_matrix
from workcell.parts import (
    BUILTIN_PARTS,
    PartError,
    builtin_part,
    load_part,
    parse_part,
    part_json,
)
from workcell.probes import (
    analytic_play,
    depth_below_entry,
    go_above_entry,
    object_board_penetration,
    probe_play,
    push_down,
)
from workcell.scene import BoardMode, SceneConfig, build_model
from workcell.task_geometry import (
    BoardGeometry,
    FitGeometry,
    SlaveGeometry,
    TaskKind,
)
from workcell.workcell import Workcell, WorkcellConfig


def _hub() -> dict:
    """A part with a 12 mm bore onto a shaft (0.1 mm clearance), on a larger hub and disk."""
    d = part_dict("gear")
    d["name"] = "hub12"
    d["profile"]["diameter_mm"] = 11.9
    d["fit"].update(clearance_mm=0.1)
    d["part"]["hub"] = {"radius_mm": 14.0, "height_mm": 20.0}
    d["part"]["disk"] = {"radius_mm": 28.0, "height_mm": 8.0, "teeth": 24}
    d["part"]["grasp_mm"] = 24.0
    d["board"]["insertion_mm"] = [0, 60]
    return d


@pytest.mark.parametrize("kind", list(TaskKind), ids=str)
def test_builtin_parts_are_the_geometry_the_figures_were_measured_with(kind: TaskKind) -> None:
    part = builtin_part(kind)
    assert part.kind is kind and part.name == str(kind)
    assert part.fit == FitGeometry() and part.board == BoardGeometry()
    assert part.slave == SlaveGeometry(kind=kind, grasp=part.slave.grasp)
    assert part.slave.grasp_depth == (0.046 if kind is TaskKind.PEG else 0.022)
    assert SceneConfig(task=kind).part == part  # the scene's default is the shipped file


@pytest.mark.parametrize("make", [*(lambda n=n: part_dict(n) for n in BUILTIN_PARTS), pin16, _hub])
def test_a_part_file_reads_back_to_the_same_geometry_and_hash(make) -> None:
    part = parse_part(make())
    assert parse_part(part_json(part)) == part
    respelt = json.loads(json.dumps(make()), parse_int=float)  # 60 → 60.0, same geometry
    assert parse_part(dict(reversed(list(respelt.items())))).digest == part.digest
    moved = make()
    moved["board"]["insertion_mm"][0] += 1.0
    assert parse_part(moved).digest != part.digest


REFUSED = [
    ("format", "cm4rasse.part/0", "format must be 'cm4rasse.part/1'"),
    ("bore_on", "both", "bore_on must be one of board, part"),
    ("profile.shape", "hexagon", "profile.shape must be one of circle"),
    ("profile.diameter_mm", "8", "profile.diameter_mm must be a number"),
    ("fit.clearance_mm", -0.05, "fit.clearance_mm must be positive"),
    ("fit.clearance_mm", 0, "fit.clearance_mm must be positive"),
    ("fit.tip_chamfer_mm", 5.0, "fit.tip_chamfer_mm must be in [0.05, 1]"),
    ("fit.depth_mm", 10, "fit.depth_mm must be in [15, 40]"),
    ("part.length_mm", 30, "part.length_mm must leave ≥ 15 mm"),
    ("part.grasp_mm", 25, "part.grasp_mm must be in [30, 55]"),
    ("board.insertion_mm", [0, 120], "board.insertion_mm: the insertion structure does not fit"),
    ("board.insertion_mm", [0, 12], "board.insertion_mm: the bore or the seated part would cut"),
    ("board.plate_mm", [180, 130, 20], "board.plate_mm: the plate is thinner than the fit's"),
    ("board.features.1.colour", "red", "board.features[1].colour must be [r, g, b]"),
    ("board.features.0.at_mm", [-95, 30], "board.features[0].at_mm: the feature is not on the"),
    ("board.features.0.shape", "star", "board.features[0].shape must be one of disc, square"),
]


@pytest.mark.parametrize(("field", "value", "says"), REFUSED, ids=[r[0] for r in REFUSED])
def test_a_part_that_cannot_be_built_is_refused_naming_the_field(field, value, says) -> None:
    with pytest.raises(PartError, match="^" + says.replace("[", r"\[").replace("(", r"\(")):
        parse_part(with_field(part_dict("peg"), field, value))


def test_a_bore_on_the_part_is_refused_where_it_cannot_be_held_or_built() -> None:
    gear = part_dict("gear")
    wide = with_field(with_field(gear, "part.hub.radius_mm", 42.0), "part.disk.radius_mm", 50.0)
    with pytest.raises(PartError, match="does not fit the gripper's 85 mm stroke"):
        parse_part(with_field(wide, "board.insertion_mm", [0, 40]))
    with pytest.raises(PartError, match="part.hub.radius_mm must leave a wall"):
        parse_part(with_field(gear, "part.hub.radius_mm", 4.5))
    with pytest.raises(PartError, match="part.disk.radius_mm must be larger"):
        parse_part(with_field(gear, "part.disk.radius_mm", 9.0))
    with pytest.raises(PartError, match="board.features must list two features"):
        parse_part(with_field(gear, "board.features", gear["board"]["features"][:1]))


def test_a_profile_that_cannot_be_built_is_refused_as_a_part_error() -> None:
    """A D whose flat lies inside its tip chamfer: the geometry's own bound, as a PartError."""
    thin = with_field(
        part_dict("dshaft"), "profile", {"shape": "d", "diameter_mm": 4, "flat_mm": 1.8}
    )
    with pytest.raises(PartError, match="a D profile's flat must lie between"):
        parse_part(with_field(thin, "fit.tip_chamfer_mm", 0.9))
    with pytest.raises(PartError, match="profile.height_mm must be a number"):
        parse_part(with_field(part_dict("key"), "profile", {"shape": "rectangle", "width_mm": 10}))


def test_an_unreadable_file_is_refused_with_its_path(tmp_path) -> None:
    with pytest.raises(PartError, match="no such part file"):
        load_part(tmp_path / "nothing.json")
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "cm4rasse.part/1",')
    with pytest.raises(PartError, match=f"^{bad}: not valid JSON"):
        load_part(bad)
    bad.write_text(json.dumps(with_field(part_dict("peg"), "fit.clearance_mm", -1)))
    with pytest.raises(PartError, match=f"^{bad}: fit.clearance_mm must be positive"):
        load_part(bad)


@pytest.mark.parametrize("make", [pin16, _hub], ids=["pin16", "hub12"])
def test_a_new_part_builds_its_scene_from_the_file(make) -> None:
    part = parse_part(make())
    cfg = SceneConfig(part=part)
    assert cfg.task is part.kind and cfg.fit == part.fit and cfg.board == part.board
    assert cfg.slave.fit.gap == pytest.approx(1e-4, abs=1e-12)
    model = build_model(cfg)
    assert model.body("board").id > 0 and model.site("seat").id > 0


# ------------------------------------------------------------------ physics of a new part
NEW_PARTS = {
    "key": lambda: part_dict("key"),  # shipped: a 10 × 6 mm rectangular key in a slot
    "dshaft": lambda: part_dict("dshaft"),  # shipped: a 10 mm D shaft, flat 3.5 mm off the axis
    "pin16": pin16,  # a round part of another size (the hub12 file is built, not simulated)
}


@pytest.fixture(scope="module", params=list(NEW_PARTS))
def new_cell(request):
    part = parse_part(NEW_PARTS[request.param]())
    scene = SceneConfig(part=part, board_mode=BoardMode.FIXTURED)
    with Workcell(WorkcellConfig(scene=scene)) as w:
        yield w


@pytest.mark.slow
def test_a_new_part_plays_its_declared_clearance_only(new_cell) -> None:
    """The probe (16 directions) reads ≤ the 0.1 mm gap + 10 % in every direction (a
    rectangle: along its sides; across its corners any rectangular fit plays √2 × the gap),
    within 3 µm of what the primitives predict, and the walls take 10 N with < 0.01 mm
    penetration. (The built-ins agree to 1 µm; the 16 mm pin's contacts, each on a larger
    cylinder, sink 2.6 µm and read up to 2.2 µm wider: measured, 24 to 48 facets.)"""
    cfg = new_cell.cfg.scene
    probe, analytic = probe_play(cfg, 16), analytic_play(cfg, 16)
    np.testing.assert_allclose(probe.play, analytic.play, atol=3e-6)
    sides = probe.play[::4] if cfg.fit.profile.shape == "rectangle" else probe.play
    assert sides.max() <= 1.1 * cfg.fit.gap
    assert probe.play.max() <= cfg.fit.largest_play + 3e-6
    assert probe.penetration < 1e-5
    if cfg.fit.profile.shape == "circle":
        largest = cfg.fit.gap / math.cos(math.pi / cfg.fit.facets)
        assert cfg.fit.largest_play == pytest.approx(largest)


@pytest.mark.slow
def test_a_new_part_aligned_goes_in_to_full_depth(new_cell) -> None:
    new_cell.reset()
    go_above_entry(new_cell, 0.003, (0.00003, 0.0))
    push_down(new_cell, 10.0, K_lateral=300.0, seconds=4.0)
    _, seat = new_cell.fit_frames()
    assert abs(new_cell.object_pose().p[2] - seat.p[2]) < 0.0001
    assert depth_below_entry(new_cell) >= new_cell.cfg.scene.fit.depth
    assert new_cell.slip().in_hand


@pytest.mark.slow
def test_a_new_part_beyond_its_lead_in_rests_on_the_face(new_cell) -> None:
    """Held stiffly 0.5 mm beyond the lead-in (both chamfers + the radial clearance), pushed
    with 10 N: it stays on the face and sinks < 0.01 mm into it."""
    new_cell.reset()
    go_above_entry(new_cell, 0.003, (new_cell.cfg.scene.fit.lead_in + 0.0005, 0.0))
    push_down(new_cell, 10.0, K_lateral=20000.0, seconds=2.0, K_rot=60.0)
    assert new_cell.wrench()[2] == pytest.approx(10.0, abs=0.5)
    assert depth_below_entry(new_cell) < 0.0002
    assert object_board_penetration(new_cell) < 1e-5


@pytest.mark.slow
def test_a_part_that_is_not_round_jams_when_turned(new_cell) -> None:
    """Aligned in x and y but turned about its axis, compliant laterally, pushed with 10 N: the
    key turned 2°, the D turned 3° go no further than their chamfers (1.1–1.2 mm) and carry
    the push, in 5 of 5 runs with the start moved by up to 30 µm when this test was written.
    (Turned 2°, the D's flat corner levers it round in the hand: 3 of those 5 went in.) A
    round part is not asked."""
    shape = new_cell.cfg.scene.fit.profile.shape
    if shape == "circle":
        pytest.skip("a round part fits at any turn")
    new_cell.reset()
    entry, _ = new_cell.fit_frames()
    turn = math.radians(2.0 if shape == "rectangle" else 3.0)
    turned = entry @ Pose(np.zeros(3), rpy_to_matrix(0.0, 0.0, turn))
    go_above_entry(new_cell, 0.003, frame=turned)
    push_down(new_cell, 10.0, K_lateral=300.0, seconds=3.0, K_rot=60.0)
    assert depth_below_entry(new_cell) < 0.002
    assert new_cell.wrench()[2] == pytest.approx(10.0, abs=0.5)
