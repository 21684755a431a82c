"""The docs as a test: the README's paper → code table points at code, tests and scripts that
exist, and every ``cm4rasse`` command in the README and ``docs/`` parses."""

from __future__ import annotations

import contextlib
import importlib
import io
import re
import shlex
from pathlib import Path

import pytest

from server.cli import build_parser
from server.cli_options import InvalidOptions, parse_model
from server.cli_reference import BEGIN, DOC, reference

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def _paper_rows() -> list[list[str]]:
    """The cells of the README's "Paper → code" table, code spans unquoted."""
    text = (ROOT / "README.md").read_text()
    table = text.split("## Paper → code", 1)[1].split("\n\n", 2)[1]
    rows = [r.strip("|").split("|") for r in table.splitlines()[2:]]
    return [[c.strip().strip("`") for c in row] for row in rows]


@pytest.mark.parametrize("row", _paper_rows(), ids=lambda r: f"eq-{r[0]}")
def test_every_equation_points_at_code_a_test_and_a_script(row: list[str]) -> None:
    _, _, code, test, bench = row
    module, _, name = code.rpartition(".")
    assert hasattr(importlib.import_module(module), name), code
    path, _, test_name = test.partition("::")
    assert re.search(rf"^def {re.escape(test_name)}\(", (ROOT / path).read_text(), re.M), test
    assert (ROOT / bench).is_file(), bench


def test_the_table_covers_every_numbered_equation_of_the_method() -> None:
    covered = set()
    for eq, *_ in _paper_rows():
        lo, _, hi = eq.partition("–")
        covered |= {lo} if not hi else {str(i) for i in range(int(lo), int(hi) + 1)}
    assert {"A-1", *map(str, range(1, 15))} <= covered


def _commands(text: str) -> list[str]:
    """Every ``cm4rasse …`` command: lines of fenced blocks (continuations joined, comments
    dropped) and inline code spans with options (a bare ``cm4rasse calibrate`` in prose names
    the command)."""
    found = []
    for block in re.findall(r"```\n(.*?)```", text, re.S):
        for line in block.replace("\\\n", " ").splitlines():
            command = line.split("  #")[0].strip()
            if command.startswith("cm4rasse "):
                found.append(command)
    found += [c for c in re.findall(r"`(cm4rasse [^`]+)`", text) if " -" in c]
    return found


def _concrete(command: str) -> list[str]:
    """A usage line made concrete: optional ``[…]`` parts dropped, ``a|b`` choices → ``a``."""
    while re.search(r"\[[^\[\]]*\]", command):
        command = re.sub(r"\[[^\[\]]*\]", "", command)
    return [t.split("|")[0] for t in shlex.split(command)[1:]]


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_every_documented_command_parses(doc: Path) -> None:
    parser, wrong = build_parser(), []
    for command in _commands(doc.read_text()):
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            try:
                args = parser.parse_args(_concrete(command))
            except SystemExit as e:
                if e.code:  # 0: --help
                    wrong.append(f"{command}\n    {err.getvalue().strip()}")
                continue
        if args.cm_alias:
            wrong.append(f"{command}\n    the 0.3 name: cm4rasse {args.cm_name}")
            continue
        try:
            parse_model(args.cm_model, args)  # the command's own checks, as it runs
        except InvalidOptions as e:
            wrong.append(f"{command}\n    {e}")
    assert not wrong, "\n".join(wrong)


def test_a_wrong_command_is_caught() -> None:
    assert _concrete("cm4rasse evaluate --task peg|gear [--trials 3 [--seed 1]]") == [
        "evaluate",
        "--task",
        "peg",
    ]
    with pytest.raises(SystemExit), contextlib.redirect_stderr(io.StringIO()):
        build_parser().parse_args(_concrete("cm4rasse evaluate --no-such-flag"))


def test_the_command_reference_is_written_from_the_commands_themselves() -> None:
    """docs/commands.md's reference is what ``python -m server.cli_reference`` writes now."""
    written = DOC.read_text().split(BEGIN, 1)
    assert len(written) == 2, f"{DOC.name} lost its generated part"
    assert BEGIN + written[1] == reference(), "run python -m server.cli_reference --write"
