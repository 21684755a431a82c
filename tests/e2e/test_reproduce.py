"""`cm4rasse reproduce --budget quick`: the whole pipeline from an empty workspace on a tiny
budget (plumbing, not quality) — every stage runs, the report holds Tables I–III and Fig. 7."""

from __future__ import annotations

import json
import multiprocessing
import time

import pytest

from server.cli import main

STAGES = [
    "collect",
    "label",
    "calibrate",
    "pretrain",
    "self-calibrate",
    "autolabel",
    "detectors",
    "refine",
    "offset-classifier",
    "residual",
    "evaluate",
]


@pytest.mark.slow
def test_quick_reproduction_runs_every_stage_and_writes_the_report(tmp_path, capsys) -> None:
    argv = ["--home", str(tmp_path), "reproduce", "--task", "peg", "--budget", "quick"]
    argv += ["--progress", "json"]
    assert main([*argv, "--json"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines() if line[:1] == "{"]
    report = rows[-1]["report"]
    progress = [(r["stage"], r["progress"]) for r in rows if "stage" in r]  # the jobs table's bar
    assert progress == [(s, (i + 1) / len(STAGES)) for i, s in enumerate(STAGES)]
    out = tmp_path / "reports" / "reproduce-peg-quick"
    text = (out / "report.md").read_text()
    assert report == str(out / "report.md")
    for heading in ("Table I", "Table II", "Fig. 7", "Table III"):
        assert f"## {heading}" in text
    results = json.loads((out / "results.json").read_text())
    assert list(results["wall_s"]) == STAGES
    assert list(results["cpu_s"]) == STAGES and results["cpu_s"]["residual"] > 0
    assert results["deploy_s"] == pytest.approx(sum(list(results["wall_s"].values())[:-1]), abs=0.2)
    assert "From an empty workspace, to a deployed policy (every stage before evaluate)" in text
    assert results["reused"] == []
    assert set(results["results"]["evaluate"]) == {"base", "b1", "spiral", "b2", "ours"}
    assert (tmp_path / "models" / "repro-quick-peg-offsets" / "classifier.pt").is_file()
    assert "thresholds" in text and "report seed" in text  # Table III's protocol sentence
    assert (out / "fig7.png").stat().st_size > 1000
    assert (tmp_path / "policies" / "repro-quick-peg-ours" / "model.zip").is_file()
    assert (tmp_path / "models" / "repro-quick-peg-global" / "model.pt").is_file()
    # The robot collected the dataset itself (embodied), and the session is recorded.
    collect = results["results"]["collect"]
    assert collect["samples"] == 8 and collect["placement_error"]["max_mm"] < 3.0
    assert (tmp_path / "recordings" / "collect_repro-quick-peg.mcap").is_file()
    assert "embodied" in text
    # A one-epoch detector may find too little to refit from: then the report says why.
    for stage, whose in (("self-calibrate", "pre-trained"), ("refine", "fine-tuned")):
        refit = results["results"][stage]
        if "skipped" in refit:
            assert f"No refit on the {whose} detectors' boxes" in text
        else:
            assert refit["refined_with"]["images"] == 8
            assert f"on the {whose} detectors' boxes over every image; kept where" in text


def test_reproduce_refuses_an_unknown_method_before_any_stage(tmp_path) -> None:
    from policy.experiments.reproduce import QUICK, reproduce
    from workcell.errors import ConfigError

    for methods in [("ours", "b4"), ("ours", "ours"), ()]:
        with pytest.raises(
            ConfigError, match="methods must be distinct ones of base, b1, spiral, b2"
        ):
            reproduce("peg", tmp_path, QUICK, methods=methods)
    assert not any(tmp_path.iterdir())


ALL = ("base", "b1", "spiral", "b2", "ours")


@pytest.mark.parametrize(
    "flags, budget, methods",
    [
        ([], "full", ALL),
        (["--budget", "quick"], "quick", ALL),
        (["--budget", "hour", "--methods", "ours,b1"], "hour", ("ours", "b1")),
    ],
)
def test_the_cli_hands_reproduce_its_budget_and_methods(
    flags, budget, methods, tmp_path, monkeypatch
) -> None:
    import policy.experiments.reproduce

    seen = {}

    def reproduce(task, home, budget, progress, methods, seed, eval_seed):
        seen.update(b=budget, m=methods, s=seed, e=eval_seed)
        return home

    monkeypatch.setattr(policy.experiments.reproduce, "reproduce", reproduce)
    assert main(["--home", str(tmp_path), "reproduce", "--task", "gear", *flags]) == 0
    b = policy.experiments.reproduce.BUDGETS[budget]
    assert seen == {"b": b, "m": methods, "s": 0, "e": policy.experiments.reproduce.REPORT_SEED}


def test_the_cli_refuses_methods_it_cannot_run_in_one_line(tmp_path, capsys) -> None:
    argv = ["--home", str(tmp_path), "reproduce", "--task", "peg", "--methods", "ours,b4"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert (
        err.startswith("cm4rasse reproduce: --methods: Input should be 'base'") and "\n" not in err
    )


def _busy(seconds: float) -> None:
    end = time.process_time() + seconds
    while time.process_time() < end:
        pass


def test_a_stage_counts_the_cpu_time_of_the_children_it_waited_for() -> None:
    from policy.experiments.reproduce import Stages

    def stage() -> None:
        child = multiprocessing.get_context("spawn").Process(target=_busy, args=(0.6,))
        child.start()
        child.join()

    stages = Stages(None, total=1)
    t0 = time.process_time()
    stages.run("child", stage)
    assert stages.cpu["child"] >= 0.6 > time.process_time() - t0  # the child's, not ours


def test_the_report_says_empty_workspace_only_when_nothing_was_reused() -> None:
    from policy.experiments.report import deploy_sentence

    assert deploy_sentence([], 1840, 2503).startswith("From an empty workspace, to a deployed")
    reused = deploy_sentence(["rendered set", "residual run"], 60, 90)
    assert reused.startswith("In this workspace, reusing its rendered set, residual run, to")
    assert "60 s (1.0 min) wall-clock, 90 s (1.5 min) CPU" in reused


def test_what_a_run_would_reuse_is_found_before_it_starts(tmp_path) -> None:
    from policy.experiments.reproduce import HOUR, Names, already_there

    n = Names("gear", "hour")
    assert already_there(tmp_path, HOUR, n) == []
    (tmp_path / "datasets" / "synthetic-240x4-seed0").mkdir(parents=True)  # peg's run rendered it
    (tmp_path / "models" / n.pretrained("global")).mkdir(parents=True)
    (tmp_path / "models" / Names("gear", "quick").pretrained("attention")).mkdir()
    assert already_there(tmp_path, HOUR, n) == ["rendered set", "pre-trained global detector"]
