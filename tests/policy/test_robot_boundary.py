"""The skill graph talks to the cell through the ``Robot`` protocol, plus the named few things
only a simulator can answer: a hardware backend that implements ``Robot`` runs every node."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from workcell.robot import Robot

SKILLS = Path(__file__).resolve().parents[2] / "policy" / "skills"
#: Read from the simulator's truth, each named in ``workcell.robot``'s docstring.
SIMULATOR_ONLY = {"board_pose", "object_pose", "fit_frames", "slip", "diverged"}


def _members(protocol: type) -> set[str]:
    names = set(getattr(protocol, "__annotations__", {}))
    return names | {n for n in vars(protocol) if not n.startswith("_")}


def _cell_attributes(path: Path) -> set[str]:
    """Every ``X`` of ``ctx.cell.X`` in a module."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        inner = getattr(node, "value", None)
        if (
            isinstance(node, ast.Attribute)
            and isinstance(inner, ast.Attribute)
            and inner.attr == "cell"
            and isinstance(inner.value, ast.Name)
            and inner.value.id == "ctx"
        ):
            found.add(node.attr)
    return found


@pytest.mark.parametrize("module", sorted(p.name for p in SKILLS.glob("*.py")))
def test_skill_nodes_use_only_the_robot_protocol(module: str) -> None:
    used = _cell_attributes(SKILLS / module)
    beyond = used - _members(Robot) - SIMULATOR_ONLY
    assert not beyond, f"{module} reads {sorted(beyond)} of the cell outside workcell.robot.Robot"


def test_the_check_sees_what_a_node_reads() -> None:
    assert {"tcp_pose", "step_policy", "wrench_watch"} <= _cell_attributes(SKILLS / "deployment.py")


@pytest.mark.slow
def test_the_mujoco_workcell_is_a_robot() -> None:
    from workcell.workcell import Workcell

    with Workcell() as cell:
        assert isinstance(cell, Robot)
