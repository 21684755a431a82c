"""The skill graph driving the real cell: teaching, reproducible trials, each failure kind."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from policy.experiments.evaluation import (
    EvalConfig,
    _cell,
    ground_truth_seated,
    run_trial,
    run_trials,
)
from policy.skills.coarse_planner import PlannerConfig
from policy.skills.deployment import NoResidual, OraclePose, SafetyLimits, TrialContext, deploy
from policy.skills.skill_graph import Outcome
from policy.task.task_spec import load_builtin
from policy.task.teaching import teach_scripted
from server.cli import main
from workcell.errors import ConfigError
from workcell.maths.spatial import Pose
from workcell.parts import builtin_part
from workcell.task_geometry import TaskKind

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module", params=[TaskKind.PEG, TaskKind.GEAR], ids=str)
def setup(request):
    cfg = EvalConfig(task=request.param, trials=3, seed=7)
    spec = load_builtin(request.param)
    with _cell(cfg, spec) as cell:
        yield cell, spec, cfg


def test_teaching_by_demonstration_reproduces_the_shipped_spec(setup) -> None:
    _, shipped, cfg = setup
    taught = teach_scripted(builtin_part(cfg.task))
    for name, pose in shipped.key_poses.items():
        dp, dr = taught.key_poses[name].distance(pose)
        assert dp < 1e-4 and np.degrees(dr) < 0.1, name
    assert taught.z_con == pytest.approx(shipped.z_con, abs=1e-4)


def test_base_policy_seats_the_object_on_a_free_board(setup) -> None:
    cell, spec, cfg = setup
    r = run_trial(cell, spec, cfg, 0)
    assert r.success and r.outcome == "success", r
    assert 20 <= r.steps <= 120 and r.peak_force < 20.0


def test_trials_are_reproducible_across_workers() -> None:
    """A property of the harness, not of the task: the peg's trials alone."""
    cfg = EvalConfig(task=TaskKind.PEG, trials=3, seed=7)
    serial = list(run_trials(cfg, workers=1))
    parallel = list(run_trials(cfg, workers=2))
    assert [(t.success, t.steps, t.board_xyrz) for t in serial] == [
        (t.success, t.steps, t.board_xyrz) for t in parallel
    ]


def test_large_goal_error_times_out_on_the_face(setup) -> None:
    cell, spec, cfg = setup
    r = run_trial(
        cell, spec, EvalConfig(task=cfg.task, error_mm=5.0, seed=7), 0, SafetyLimits(cr_steps=40)
    )
    assert r.outcome == Outcome.TIMEOUT and not r.success


def test_excessive_force_aborts(setup) -> None:
    cell, spec, cfg = setup
    r = run_trial(cell, spec, cfg, 0, SafetyLimits(max_force=3.0))
    assert r.outcome == Outcome.EXCESSIVE_FORCE


class OpensGripper(NoResidual):
    """A 'residual' that lets go of the object on its third step."""

    def reset(self) -> None:
        self.n = 0

    def act(self, ctx):
        self.n += 1
        if self.n == 3:
            ctx.cell.set_gripper(closed=False)
        return np.zeros(6)


def test_object_slipping_out_aborts(setup) -> None:
    cell, spec, cfg = setup
    r = run_trial(cell, spec, cfg, 0, residual=OpensGripper())
    assert r.outcome == Outcome.SLIP


def test_board_outside_the_workspace_aborts_at_global_perception(setup) -> None:
    cell, spec, _ = setup
    cell.reset((spec.s_uncon.x.hi + 0.03, 0.0, 0.0))
    events = []
    ctx = TrialContext(cell, spec, OraclePose(), NoResidual(), PlannerConfig(), SafetyLimits())
    r = deploy(ctx, subscribers=[events.append])
    assert r.outcome == Outcome.OUT_OF_WORKSPACE
    assert [e.kind for e in events] == ["enter", "abort", "end"] and r.steps["n3_contact_free"] == 0


def test_an_estimate_just_past_the_workspace_edge_is_a_board_at_the_edge(setup) -> None:
    """c1 allows the detector's error: 0.5° beyond the rz limit is a board at the limit."""
    cell, spec, _ = setup
    events = []
    cell.reset((spec.s_uncon.x.centre, 0.0, spec.s_uncon.rz.hi + math.radians(0.5)))
    ctx = TrialContext(cell, spec, OraclePose(), NoResidual(), PlannerConfig(), SafetyLimits())
    deploy(ctx, subscribers=[events.append])
    assert [e.node for e in events if e.kind == "enter"][:2] == ["n1_global_perception", "n2_plan"]
    strict = SafetyLimits(workspace_margin=(0.0, 0.0))
    ctx = TrialContext(cell, spec, OraclePose(), NoResidual(), PlannerConfig(), strict)
    assert deploy(ctx).outcome == Outcome.OUT_OF_WORKSPACE


def test_a_diverged_simulation_ends_the_trial_instead_of_going_on_from_a_reset(setup) -> None:
    cell, spec, _ = setup
    cell.reset()
    cell.data.qvel[0] = np.inf  # MuJoCo warns at the next step and resets the whole state
    ctx = TrialContext(cell, spec, OraclePose(), NoResidual(), PlannerConfig(), SafetyLimits())
    r = deploy(ctx)
    assert r.outcome == Outcome.DIVERGED and cell.diverged()
    cell.reset()
    assert not cell.diverged()


def test_evaluate_command_writes_trials_and_summary(tmp_path, capsys) -> None:
    out = tmp_path / "eval.json"
    argv = ["policy", "evaluate", "--task", "peg", "--trials", "2", "--seed", "3"]
    argv += ["--out", str(out)]
    assert main(argv) == 0
    d = json.loads(out.read_text())
    assert d["summary"]["trials"] == 2 and len(d["trials"]) == 2
    assert set(d["trials"][0]) >= {"success", "steps", "sim_time", "peak_force", "outcome"}
    capsys.readouterr()
    one = ["policy", "evaluate", "--task", "peg", "--trials", "1", "--seed", "3"]
    assert main([*one, "--json"]) == 0  # one JSON document on stdout
    assert json.loads(capsys.readouterr().out)["trials"] == 1
    assert main(["evaluate", *one[2:], "--json"]) == 0  # the 0.3 name, for one release
    out, err = capsys.readouterr()
    assert json.loads(out)["trials"] == 1 and "is now `cm4rasse policy evaluate`" in err
    with pytest.raises(SystemExit) as bad:  # argparse names the choices
        main(["policy", "evaluate", "--task", "peg", "--method", "magic"])
    assert bad.value.code == 2
    assert main(["policy", "evaluate", "--task", "peg", "--pose-source", "detector"]) == 2
    assert "'detector' needs detector and calibration" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="localisation must be one of joint, eq34"):
        EvalConfig(task="peg", localisation="centroid")


def test_ground_truth_needs_the_object_on_the_fit_axis(setup) -> None:
    """A gear lying flat on the plate beside the shaft is at the seat height but not seated."""
    cell, _, _ = setup
    cell.reset()
    _, seat = cell.fit_frames()
    beside = seat @ Pose(np.array([0.03, 0.0, 0.0002]), np.eye(3))
    cell.teleport_tcp(cell.tcp_for_object(beside))
    assert cell.slip().in_hand and not ground_truth_seated(cell)


def _classroom(method: str, error_mm: float, trials: list[int]) -> list[dict]:
    """Classroom trials of seed 3 at ``error_mm`` of goal error (each its own direction), with
    the simulator's verdict beside the policy's."""

    def seated(r) -> bool:
        return r.outcome == "success" and r.success  # c4 and the ground truth agree

    cfg = EvalConfig(
        task="peg",
        method=method,
        error_mm=error_mm,
        trials=max(trials) + 1,
        seed=3,
        cell="classroom",
    )
    results = {r.index: r for r in run_trials(cfg, workers=2, indices=trials)}
    return [
        {"index": i, "seated": seated(results[i]), "outcome": results[i].outcome} for i in trials
    ]


def test_baseline_1_open_loop_seats_on_a_right_pose_and_jams_on_a_wrong_one() -> None:
    """Tracked stiffly, with the overshoot sized for that stiffness, a peg posed within the
    chamfers' lead-in is seated and scored so (5 of 5 at 0.5 mm, ``bench/wrench_filter.py``);
    3 mm off, it never gets down to the seat."""
    right = _classroom("b1", 0.5, [0, 1, 2])
    assert sum(r["seated"] for r in right) >= 2, right
    cfg = EvalConfig(task="peg", method="b1", trials=1, seed=3, cell="classroom")
    spec = load_builtin(TaskKind.PEG)
    with _cell(cfg, spec) as cell:
        wrong = run_trial(cell, spec, dataclasses.replace(cfg, error_mm=3.0), 0)
        assert not ground_truth_seated(cell), wrong
    assert not wrong.success and wrong.outcome in {"timeout", "excessive_force"}, wrong


def test_the_spiral_search_finds_holes_the_base_policy_misses() -> None:
    """2 mm off (past the 1.26 mm lead-in), the base policy's compliant push stays on the face;
    the spiral search finds the hole in most directions (5 of 6 trials of seed 3 here)."""
    assert not any(r["seated"] for r in _classroom("base", 2.0, [0, 2])), "base seated"
    found = _classroom("spiral", 2.0, list(range(6)))
    assert sum(r["seated"] for r in found) >= 3, found
