"""The Workcell API a driver would offer: kinematics, reset, commands, snapshots, CLI."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from server.cli import main
from workcell.controller import ControllerConfig
from workcell.errors import ConfigError
from workcell.maths.spatial import Pose, rotvec_to_matrix
from workcell.scene import PhysicsConfig, SceneConfig
from workcell.workcell import Workcell, WorkcellConfig


@pytest.fixture(scope="module")
def cell() -> Workcell:
    with Workcell() as w:
        yield w


def test_jacobian_matches_finite_differences(cell: Workcell) -> None:
    import mujoco

    cell.reset()
    m, d = cell.model, cell.data
    mujoco.mj_forward(m, d)  # after mj_step, kinematics lag qpos by one step
    q0 = cell.joint_positions()
    J = cell.arm_jacobian()
    X0 = cell.tcp_pose()
    eps = 1e-6
    for i in range(6):
        q = q0.copy()
        q[i] += eps
        d.qpos[cell._arm_qpos] = q
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(X0.error_to(cell.tcp_pose()) / eps, J[:, i], atol=1e-4)
    d.qpos[cell._arm_qpos] = q0
    mujoco.mj_forward(m, d)


def test_teleport_reaches_pose_and_reset_is_reproducible(cell: Workcell) -> None:
    cell.reset((0.45, 0.05, 0.2))
    target = Pose(np.array([0.45, 0.0, 0.15]), cell.tcp_pose().R @ rotvec_to_matrix([0, 0, 0.3]))
    cell.teleport_tcp(target)
    dp, dr = cell.tcp_pose().distance(target)
    assert dp < 1e-6 and dr < 1e-6
    cell.reset((0.45, 0.05, 0.2))
    a = cell.data.qpos.copy()
    cell.reset((0.45, 0.05, 0.2))
    np.testing.assert_array_equal(a, cell.data.qpos)
    board = cell.board_pose()
    assert np.allclose(board.p[:2], [0.45, 0.05], atol=1e-4)


def test_configs_reject_inconsistent_rates() -> None:
    with pytest.raises(ConfigError, match="integer multiple"):
        WorkcellConfig(controller=ControllerConfig(rate_hz=125.0))
    with pytest.raises(ConfigError, match="500 Hz"):
        PhysicsConfig(timestep=0.004)
    with pytest.raises(ValueError):
        SceneConfig(task="screw")


def test_a_policy_step_is_24_controller_ticks_of_5_physics_steps(cell: Workcell) -> None:
    """5 Hz policy, 120 Hz controller, 600 Hz physics: one ``step_policy`` is 0.2 s of sim
    time, the setpoint is asked for and observers called once per tick, at the tick's end."""
    from workcell.controller import Setpoint

    cell.reset()
    hold = Setpoint(cell.tcp_pose())
    asked, seen = [], []
    cell.observers.append(lambda c, sp: seen.append((c.time, sp)))
    try:
        t0 = cell.time
        cell.step_policy(lambda t: asked.append(t) or hold)
    finally:
        cell.observers.pop()
    assert cell.cfg.substeps == 5 and cell.cfg.ticks_per_policy_step == 24
    assert cell.time - t0 == pytest.approx(0.2, abs=1e-9)
    np.testing.assert_allclose(np.diff(asked), 1 / 120, atol=1e-9)
    np.testing.assert_allclose([t for t, _ in seen], t0 + np.arange(1, 25) / 120, atol=1e-9)
    assert all(sp is hold for _, sp in seen)


@pytest.mark.slow
def test_snapshot_command_writes_both_cameras(tmp_path) -> None:
    assert main(["snapshot", "--out", str(tmp_path), "--task", "peg"]) == 0
    names = sorted(p.name for p in tmp_path.glob("*.png"))
    assert names == sorted(
        f"peg_{pose}_{cam}.png"
        for pose in ("home", "bottleneck")
        for cam in ("eye_to_hand", "eye_in_hand")
    )
    assert Image.open(tmp_path / "peg_home_eye_to_hand.png").size == (640, 480)


def test_serve_refuses_public_bind_without_token(capsys) -> None:
    assert main(["serve", "--host", "0.0.0.0"]) == 2
    assert "--token" in capsys.readouterr().err


def test_replay_refuses_any_address_but_loopback(capsys, tmp_path) -> None:
    assert main(["recordings", "replay", str(tmp_path / "x.mcap"), "--host", "0.0.0.0"]) == 2
    assert "loopback only" in capsys.readouterr().err


def test_home_is_taken_before_or_after_the_command(tmp_path) -> None:
    from server.cli import build_parser

    parse = build_parser().parse_args
    assert parse(["serve", "--home", str(tmp_path)]).home == tmp_path
    assert parse(["--home", str(tmp_path), "serve"]).home == tmp_path
    assert parse(["--home", "/elsewhere", "serve", "--home", str(tmp_path)]).home == tmp_path
    assert parse(["recordings", "info", "f.mcap", "--home", str(tmp_path)]).home == tmp_path


def test_viewer_meshes_draw_the_gear_shaft_without_gaps() -> None:
    """The 3D view's triangles of the shaft (capsule core, cylinder, tip) cover it from its
    foot to its tip, as the cameras draw it."""
    from workcell.meshes import geom_triangles
    from workcell.scene import build_model
    from workcell.task_geometry import TaskKind

    m = build_model(SceneConfig(task=TaskKind.GEAR))
    spans = []
    for name in ("shaft_core", "shaft", "shaft_tip"):
        g = m.geom(name).id
        z = geom_triangles(m, g)[0][:, 2] + m.geom_pos[g][2]
        spans.append((z.min(), z.max()))
    spans.sort()
    reach = spans[0][1]
    for lo, hi in spans[1:]:
        assert lo <= reach + 1e-9  # no gap between one part and the next
        reach = max(reach, hi)
    fit = SceneConfig(task=TaskKind.GEAR).slave.fit
    assert reach - spans[0][0] >= fit.depth
