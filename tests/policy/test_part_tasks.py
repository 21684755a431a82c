"""A task taught from a part file (issue 24): its spec names the part and its hash, a part
changed after teaching or after a collection is refused, and a new part goes from its file to
trials that seat it with no code: ``cm4rasse teach --part``, then ``evaluate --spec``."""

from __future__ import annotations

import json

import pytest
from conftest import pin16, spec_on_part, with_field

from perception.dataset.directory import Dataset
from perception.errors import DatasetError
from policy.task.task_spec import OLD_SCHEMA, SpecError, TaskSpec, builtin_spec_path, load_builtin
from server.cli import main
from workcell.parts import builtin_part, parse_part
from workcell.task_geometry import TaskKind


def test_a_spec_names_its_part_and_reads_back_to_it(tmp_path) -> None:
    spec = spec_on_part(parse_part(pin16()))
    assert spec.part_ref == "pin16.part.json" and spec.fit == spec.part.fit
    spec.save(tmp_path / "pin16.json")
    assert (tmp_path / "pin16.part.json").is_file()  # the part file beside the spec
    again = TaskSpec.load(tmp_path / "pin16.json")
    assert again.part == spec.part and again.part_ref == spec.part_ref
    for task in TaskKind:  # the shipped specs name the shipped parts
        assert load_builtin(task).part == builtin_part(task)
        assert load_builtin(task).to_json()["part"] == str(task)


def test_a_part_changed_after_teaching_is_refused(tmp_path) -> None:
    spec_on_part(parse_part(pin16())).save(tmp_path / "pin16.json")
    changed = with_field(pin16(), "fit.clearance_mm", 0.3)
    (tmp_path / "pin16.part.json").write_text(json.dumps(changed))
    with pytest.raises(SpecError, match="part pin16.part.json changed since this task was taught"):
        TaskSpec.load(tmp_path / "pin16.json")
    (tmp_path / "pin16.part.json").unlink()
    with pytest.raises(SpecError, match="no such part file"):
        TaskSpec.load(tmp_path / "pin16.json")


@pytest.mark.parametrize(
    ("part", "says"),
    [
        ("../elsewhere.part.json", "a file name beside the spec"),
        ("screw", "part must be peg, gear or a file NAME.part.json"),
        ("gear", "task peg does not hold the bore where part gear does"),
    ],
)
def test_a_spec_names_only_a_builtin_part_or_a_file_beside_it(tmp_path, part, says) -> None:
    d = json.loads(builtin_spec_path(TaskKind.PEG).read_text())
    d["part"], d["part_sha256"] = part, builtin_part(TaskKind.GEAR).digest
    with pytest.raises(SpecError, match=says):
        TaskSpec.from_json(d, "spec", tmp_path)


def test_an_old_spec_reads_as_its_builtin_part_and_only_so() -> None:
    d = json.loads(builtin_spec_path(TaskKind.PEG).read_text())
    old = {**d, "schema": OLD_SCHEMA}
    del old["part"], old["part_sha256"]
    fit = {"hole_diameter": 0.0081, "peg_diameter": 0.007986, "chamfer": 0.0008}
    fit |= {"tip_chamfer": 0.0004, "depth": 0.02, "facets": 24}
    assert TaskSpec.from_json({**old, "fit": fit}).part == builtin_part(TaskKind.PEG)
    with pytest.raises(SpecError, match="builds nothing"):
        TaskSpec.from_json({**old, "fit": {**fit, "hole_diameter": 0.0082}})


def test_a_dataset_knows_its_part_and_refuses_to_mix_with_another(tmp_path) -> None:
    pin = parse_part(pin16())
    Dataset.save_part(tmp_path, pin)
    (tmp_path / "dataset.json").write_text(
        json.dumps(
            {
                "schema": "cm4rasse.dataset/1",
                "task": "peg",
                "image_sizes": {"eye_to_hand": [640, 480], "eye_in_hand": [256, 256]},
                "samples": [
                    {
                        "id": "000000",
                        "placement": [0.5, 0.0, 0.0],
                        "offset": [0.0, 0.0, 0.0],
                        "images": {"eye_to_hand": "a.png", "eye_in_hand": "b.png"},
                    }
                ],
            }
        )
    )
    dataset = Dataset.load(tmp_path)
    assert dataset.part() == pin
    dataset.check_part(pin)
    with pytest.raises(DatasetError, match="collected with part pin16 .* collect it again"):
        dataset.check_part(builtin_part(TaskKind.PEG))
    (tmp_path / "part.json").unlink()  # a dataset from before part files: its task's part
    assert Dataset.load(tmp_path).part() == builtin_part(TaskKind.PEG)


@pytest.mark.slow
def test_a_new_part_is_taught_and_seated_from_its_file_alone(tmp_path, capsys) -> None:
    """The 16 mm pin (25 mm deep, 0.1 mm clearance) from its file: taught by the scripted
    demonstration, then the base policy on the oracle pose seats it in at least 2 of 3 trials
    (10 of 10 on seed 7 and 4 of 4 on seed 0 when this test was written)."""
    (tmp_path / "pin16.json").write_text(json.dumps(pin16()))
    home = ["--home", str(tmp_path / "home")]
    assert main([*home, "teach", "--part", str(tmp_path / "pin16.json"), "--json"]) == 0
    written = json.loads(capsys.readouterr().out)
    assert written["part"] == "pin16.part.json" and written["written"].endswith("tasks/pin16.json")
    out = tmp_path / "result.json"
    argv = [
        *home,
        "policy",
        "evaluate",
        "--task",
        "pin16",
        "--trials",
        "3",
    ]  # the taught task, by name
    assert main([*argv, "--pose-source", "oracle", "--seed", "7", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["summary"]["success_rate"] >= 2 / 3, result["summary"]  # a rate, with margin
