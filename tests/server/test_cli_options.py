"""The command line generated from the command models: flags, lists, workspace names, refusals
in one line, the hidden 0.3 names, and the deployed-stack group that ``bench/`` shares."""

from __future__ import annotations

import argparse

import pytest

from server.cli import add_stack_options, build_parser, main, stack_config
from server.cli_options import InvalidOptions, parse_model, to_argv
from server.commands import ALIASES, TREE, CollectJob, ReproduceJob


def _parse(*argv: str):
    args = build_parser().parse_args(list(argv))
    return args, parse_model(args.cm_model, args)


def test_a_flag_is_on_or_off_as_its_default_says() -> None:
    _, collect = _parse("dataset", "collect", "--task", "peg", "--points", "2", "--poses", "1")
    assert isinstance(collect, CollectJob) and collect.record and not collect.overwrite
    base = ("dataset", "collect", "--task", "peg", "--points", "2", "--poses", "1")
    _, off = _parse(*base, "--no-record", "--overwrite")
    assert not off.record and off.overwrite
    assert "--no-record" in to_argv(off) and "--overwrite" in to_argv(off)
    assert "--no-overwrite" not in to_argv(collect)  # an off-by-default flag has no --no-


def test_lists_take_commas_or_repeats_and_each_item_is_checked() -> None:
    _, r = _parse("reproduce", "--task", "peg", "--methods", "base,ours", "--methods", "b2")
    assert isinstance(r, ReproduceJob) and r.methods == ["base", "ours", "b2"]
    _, r = _parse("reproduce", "--task", "gear", "--seeds", "0,1,2", "--seed", "dev")
    assert r.seeds == [0, 1, 2] and r.seed != 0
    with pytest.raises(InvalidOptions, match=r"^--seeds: "):
        _parse("reproduce", "--task", "peg", "--seeds", "0,x")


def test_a_refusal_names_the_flag_in_one_line(capsys) -> None:
    assert main(["policy", "evaluate", "--task", "peg", "--trials", "0", "--workers", "9"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("cm4rasse policy evaluate: --trials: ")
    assert "--workers: " in err


def test_every_old_name_is_a_hidden_alias_of_its_new_command() -> None:
    parser = build_parser()
    assert not any(old in parser.format_help() for old in ("train-policy", "eval-detector"))
    for old, (group, leaf) in ALIASES.items():
        args = parser.parse_args([old, *_required(group, leaf)])
        assert args.cm_alias == old and args.cm_model is TREE[group][leaf]


def _required(group: str, leaf: str) -> list[str]:
    """Options enough for the command to parse (its required ones, any value)."""
    model = TREE[group][leaf]
    argv = []
    for name, info in model.model_fields.items():
        if info.is_required() and name != "file":
            argv += ["--" + name.replace("_", "-"), "peg" if name == "task" else "global"]
    return ["f.mcap", *argv] if "file" in model.model_fields else argv


def test_the_stack_group_resolves_names_in_the_workspace_and_keeps_paths(tmp_path) -> None:
    parser = argparse.ArgumentParser()
    add_stack_options(parser)
    args = parser.parse_args(
        ["--home", str(tmp_path), "--detector", "d-global", "--calibration", "d"]
        + ["--policy", str(tmp_path / "elsewhere" / "run")]
    )
    assert stack_config(args) == {
        "detector": str(tmp_path / "models" / "d-global"),
        "calibration": str(tmp_path / "datasets" / "d" / "calibration.json"),
        "attention_detector": None,
        "model": str(tmp_path / "elsewhere" / "run"),
    }
