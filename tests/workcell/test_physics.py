"""The workcell's physics is credible: the 0.1 mm gap is real, stiffness is what was asked,
the wrist sensor tells the truth. These run the real simulator for a few seconds each."""

from __future__ import annotations

import numpy as np
import pytest

from workcell.controller import Setpoint
from workcell.maths.spatial import Pose
from workcell.probes import (
    B_CONTACT,
    K_STIFF,
    depth_below_entry,
    free_motion_peak_force,
    go_above_entry,
    object_board_penetration,
    plate_face,
    push_down,
    step_response,
)
from workcell.scene import WALL, BoardMode, SceneConfig
from workcell.task_geometry import TaskKind
from workcell.workcell import Workcell, WorkcellConfig

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module", params=[TaskKind.PEG, TaskKind.GEAR], ids=str)
def cell(request) -> Workcell:
    cfg = WorkcellConfig(scene=SceneConfig(task=request.param, board_mode=BoardMode.FIXTURED))
    with Workcell(cfg) as w:
        yield w


@pytest.mark.parametrize("beyond", ["lead_in", "chamfer"])
def test_misaligned_object_does_not_enter(cell: Workcell, beyond: str) -> None:
    """Held off-axis by the whole lead-in (both chamfers + clearance) plus 0.5 mm, or by the
    fit's chamfer plus 0.5 mm (1.3 mm: only 0.043 mm outside the lead-in), pushed down with
    10 N: it rests on the face (or the chamfer's rim) and does not go in. Penetration < 0.01 mm
    on the face; on the rim's edge one contact carries all 10 N (bench/physics_fidelity.py)."""
    cell.reset()
    fit = cell.cfg.scene.slave.fit
    offset = getattr(fit, beyond) + 0.0005
    go_above_entry(cell, 0.003, (offset, 0.0))
    # Held stiffly: a 5 N chamfer push would move it 0.25 mm.
    push_down(cell, 10.0, K_lateral=20000.0, seconds=2.0, K_rot=60.0)
    assert cell.wrench()[2] == pytest.approx(10.0, abs=0.5)
    assert depth_below_entry(cell) < 0.0002
    if beyond == "lead_in":
        assert object_board_penetration(cell) < 1e-5


@pytest.mark.parametrize("offset_mm", [6.0, 10.0, 18.0])
def test_far_off_axis_object_stays_on_top(cell: Workcell, offset_mm: float) -> None:
    """Far off the axis the peg rests on the plate, the gear on the shaft's top, through the hub
    or the disk: no part of the gear lets the shaft pass (the gear used to seat 10 mm off)."""
    cell.reset()
    go_above_entry(cell, 0.003, (0.001 * offset_mm, 0.0))
    push_down(cell, 10.0, K_lateral=20000.0, seconds=2.0, K_rot=60.0)
    assert cell.wrench()[2] == pytest.approx(10.0, abs=0.5)
    assert depth_below_entry(cell) < 0.0005


def test_aligned_object_enters_full_depth(cell: Workcell) -> None:
    """Aligned within 0.03 mm and compliant laterally, 10 N push: seated at full depth."""
    cell.reset()
    go_above_entry(cell, 0.003, (0.00003, 0.0))
    push_down(cell, 10.0, K_lateral=300.0, seconds=4.0)
    _, seat = cell.fit_frames()
    assert abs(cell.object_pose().p[2] - seat.p[2]) < 0.0001
    assert cell.slip().in_hand
    fit = cell.cfg.scene.slave.fit
    assert depth_below_entry(cell) >= fit.depth


def test_walls_hold_a_seated_object_within_the_clearance(cell: Workcell) -> None:
    """Seated, then pushed sideways with 10 N along x and along the diagonal: the object's axis
    stays within half the fit's largest free play (its axis's travel to a corner of the
    facetted bore) plus the soft contact's penetration under 10 N.
    For the peg the walls do this (without them it moves 0.13 mm); a seated gear is also held
    by its mouth's chamfer ring and its friction on the plate, so for the gear the pair test
    below is what guards the walls."""
    fit = cell.cfg.scene.slave.fit
    for direction in (np.array([1.0, 0.0, 0.0]), np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0)):
        cell.reset()
        go_above_entry(cell, 0.003, (0.00003, 0.0))
        push_down(cell, 10.0, K_lateral=300.0, seconds=3.0)
        X0 = cell.tcp_pose()
        K = np.array([0.0, 0.0, 3000.0, 60.0, 60.0, 60.0])
        sideways = Setpoint(
            X0, F_d=np.concatenate([10.0 * direction, np.zeros(3)]), K=K, B=B_CONTACT
        )
        cell.step(sideways, ticks=120)
        _, seat = cell.fit_frames()
        lateral = cell.object_pose().p[:2] - seat.p[:2]
        assert np.linalg.norm(lateral) < fit.largest_play / 2 + 0.02e-3
        assert np.linalg.norm(cell.wrench()[:2]) == pytest.approx(10.0, rel=0.1)


def test_only_tip_against_wall_pairs_are_left_out(cell: Workcell) -> None:
    """The collision classes of the fit: the chamfered tip of the peg or shaft meets the bore's
    mouth (chamfer and entrance ring) but not its straight walls; the round body meets both."""
    m = cell.model
    peg = cell.cfg.scene.task is TaskKind.PEG
    bore_body = m.body("board" if peg else "object").id
    collides = [g for g in range(m.ngeom) if m.geom_contype[g] or m.geom_conaffinity[g]]
    names = ("peg", "peg_tip") if peg else ("shaft_core", "shaft", "shaft_tip")
    rod = [m.geom(n).id for n in names]
    tip = rod[-1:]
    bore = [g for g in collides if m.geom_bodyid[g] == bore_body and m.geom_type[g] == 6]
    walls = [g for g in bore if m.geom_contype[g] == WALL]

    def meets(a: int, b: int) -> bool:
        return bool(
            m.geom_contype[a] & m.geom_conaffinity[b] or m.geom_contype[b] & m.geom_conaffinity[a]
        )

    assert len(walls) == cell.cfg.scene.slave.fit.facets
    mouth = [g for g in bore if g not in walls and meets(rod[0], g)]
    assert len(mouth) >= 2 * len(walls)  # the chamfer ring and the entrance ring
    assert not any(meets(tip[0], g) for g in walls) and all(meets(tip[0], g) for g in mouth)
    assert all(meets(r, g) for r in rod if r not in tip for g in walls + mouth)


@pytest.mark.parametrize("K", [500.0, 2000.0])
def test_static_contact_stiffness_and_sensor_truth(cell: Workcell, K: float) -> None:
    """Pressing on the board's face: F = K·Δx within 10 %; the zeroed wrist sensor equals
    MuJoCo's contact forces within 5 %; penetration under the load < 0.01 mm."""
    cell.reset()
    go_above_entry(cell, 0.003, (0.035, 0.0), frame=plate_face(cell))  # beside the fit
    X0 = cell.tcp_pose()
    Xd = Pose(X0.p - np.array([0.0, 0.0, 0.003 + 10.0 / K]), X0.R)
    cell.step(Setpoint(Xd, K=np.array([3000.0, 3000.0, K, 80.0, 80.0, 80.0]), B=B_CONTACT), 360)
    F = cell.wrench()
    dx = cell.tcp_pose().p[2] - Xd.p[2]
    assert F[2] > 5.0
    assert F[2] == pytest.approx(K * dx, rel=0.10)
    truth = cell.contact_force_on_tool()
    assert np.linalg.norm(F[:3] - truth) <= 0.05 * np.linalg.norm(truth)
    assert object_board_penetration(cell) < 1e-5


@pytest.mark.parametrize("K", [800.0, 3000.0])
def test_free_space_step_without_overshoot(cell: Workcell, K: float) -> None:
    """A 20 mm step in X_d is tracked, overshooting by less than 5 %."""
    xs = step_response(cell, 0.02, K)
    assert xs[-1] == pytest.approx(0.02, abs=0.0005)
    assert xs.max() <= 0.02 * 1.05


@pytest.mark.parametrize("turn", [(0.0, 0.0, 0.0), (0.6, -0.4, 0.8)])
def test_sensor_reads_near_zero_in_free_motion(cell: Workcell, turn) -> None:
    """After zeroing, a 150 mm free-space move reads < 0.2 N throughout, also while the tool
    turns by up to 60° (rotation vector ``turn``): gravity of gripper and object is
    compensated at every orientation, not only tared at the start."""
    peak, turn_error = free_motion_peak_force(cell, turn)
    assert turn_error < 0.01  # it did turn
    assert peak < 0.2


def test_slip_out_is_detected(cell: Workcell) -> None:
    cell.reset()
    assert cell.slip().in_hand and cell.slip().offset < 1e-4
    cell.set_gripper(closed=False)
    cell.step(Setpoint(cell.tcp_pose(), K=K_STIFF), ticks=120)
    assert cell.slip().slipped_out
    assert cell.slip().offset > 0.01


def test_free_board_slides_under_lateral_push() -> None:
    """The free board (2 kg, μ 0.5) holds below ~10 N of lateral push and slides above it."""
    cfg = WorkcellConfig(scene=SceneConfig(task=TaskKind.PEG, board_mode=BoardMode.FREE))
    with Workcell(cfg) as w:
        board = w.model.body("board").id
        start = w.board_pose().p.copy()
        w.data.xfrc_applied[board, :3] = [0.7 * w.cfg.scene.board.sliding_force, 0.0, 0.0]
        w.step(Setpoint(w.tcp_pose(), K=K_STIFF), ticks=60)
        held = np.linalg.norm(w.board_pose().p - start)
        w.data.xfrc_applied[board, :3] = [1.3 * w.cfg.scene.board.sliding_force, 0.0, 0.0]
        w.step(Setpoint(w.tcp_pose(), K=K_STIFF), ticks=60)
        moved = np.linalg.norm(w.board_pose().p - start)
    assert held < 0.0005
    assert moved > 0.01


@pytest.mark.parametrize("task", [TaskKind.PEG, TaskKind.GEAR], ids=str)
def test_seating_on_a_free_board_is_stable(task: TaskKind) -> None:
    """Seated with 10 N on a free board at several placements: no ringing, no blow-up, the
    board stays put (a stiff board–table contact once made this explode at seating)."""
    cfg = WorkcellConfig(scene=SceneConfig(task=task, board_mode=BoardMode.FREE))
    with Workcell(cfg) as w:
        for xyrz in [(0.48, -0.02, -0.08), (0.44, 0.04, 0.008), (0.6, -0.1, -0.4)]:
            w.reset(xyrz)
            start = w.board_pose().p
            go_above_entry(w, 0.003)
            push_down(w, 10.0, K_lateral=300.0, seconds=3.0)
            _, seat = w.fit_frames()
            assert np.linalg.norm(w.object_pose().p - seat.p) < 0.0003
            assert np.linalg.norm(w.board_pose().p - start) < 0.0005
            assert w.slip().in_hand
