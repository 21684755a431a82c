"""The report-seed protocol: seeds from the command line, the frozen thresholds, and what a
table and a multi-seed reproduction print."""

from __future__ import annotations

import argparse
import json

import pytest

from policy.experiments import report_seeds as rs
from policy.experiments.report import spread, table3
from policy.experiments.reproduce import Names


def test_the_frozen_thresholds_are_todays():
    """A threshold changed after the freeze invalidates every report figure measured before:
    re-freeze (a new report seed) and re-measure them."""
    frozen = rs.load_frozen()
    assert rs.fingerprint(rs.thresholds()) == frozen.fingerprint, (
        "a tuned threshold moved since the report seed was frozen: run "
        "`python -m policy.experiments.report_seeds --freeze` and re-measure the report figures"
    )
    assert frozen.report_seed >= rs.DEVELOPMENT_LIMIT > rs.DEVELOPMENT_SEED


def test_seeds_from_the_command_line():
    assert rs.parse_seed("report") == rs.REPORT_SEED
    assert rs.parse_seed("dev") == rs.DEVELOPMENT_SEED
    assert rs.parse_seed("42") == 42
    for bad in ("-1", "eleven", "1.5"):
        with pytest.raises(argparse.ArgumentTypeError):
            rs.parse_seed(bad)
    assert rs.seed_kind(rs.REPORT_SEED) == "report"
    assert rs.seed_kind(rs.DEVELOPMENT_LIMIT - 1) == "development"


def test_a_moved_threshold_is_not_a_report_figure(monkeypatch):
    assert rs.protocol(rs.REPORT_SEED)["frozen"]
    moved = {**rs.thresholds(), "inconsistent_px": 5.0}
    monkeypatch.setattr(rs, "thresholds", lambda: moved)
    p = rs.protocol(rs.REPORT_SEED)
    assert not p["frozen"] and p["seed_kind"] == "report"


def test_freeze_draws_a_report_seed_above_the_limit(tmp_path):
    path = tmp_path / "frozen.json"
    f = rs.freeze("9.9", "2026-12-24", path)
    assert f.report_seed >= rs.DEVELOPMENT_LIMIT
    assert rs.load_frozen(path) == rs.Frozen(**json.loads(path.read_text()))
    path.write_text("{")
    with pytest.raises(rs.ConfigError, match="not a frozen-thresholds file"):
        rs.load_frozen(path)


def _summary(rate: float, seed: int, steps: float | None = 40.0) -> dict:
    return {
        "config": {"seed": seed},
        "trials": 100,
        "success_rate": rate,
        "success_ci95": [rate - 0.05, min(1.0, rate + 0.03)],
        "steps_mean": steps,
        "steps_std": 5.0 if steps else None,
        "failures": {},
        "protocol": rs.protocol(seed),
    }


def test_table3_sets_the_development_seed_beside_the_report_seed():
    report = {"b1": _summary(0.5, rs.REPORT_SEED), "ours": _summary(0.97, rs.REPORT_SEED)}
    rows = table3(report, {"ours": (1.0, "54")}, {"ours": _summary(0.99, 11)})
    assert "seed 11 success" in rows[0]
    assert "| ours | 100 | 0.97 (0.92–1.00) |" in rows[3] and "0.99 (0.94–1.00)" in rows[3]
    assert "| — |" in rows[2]  # b1 has no development figure
    assert "seed 11" not in table3(report, {})[0]


def test_spread_over_pipeline_seeds():
    runs = [
        {
            "results": {"evaluate": {"ours": _summary(r, rs.REPORT_SEED)}},
            "deploy_s": d,
            "deploy_cpu_s": 2 * d,
        }
        for r, d in ((0.96, 1800.0), (1.0, 1500.0), (0.98, 2100.0))
    ]
    s = spread(runs)
    assert s["seeds"] == 3
    assert s["ours"]["success_rate"] == pytest.approx({"mean": 0.98, "min": 0.96, "max": 1.0})
    assert s["deploy_s"] == {"mean": 1800.0, "min": 1500.0, "max": 2100.0}


def test_pipeline_seed_names():
    """Seed 0 keeps the names of the runs before pipeline seeds; others never collide."""
    assert Names("peg", "hour").dataset == "repro-hour-peg"
    one = Names("peg", "hour", 1)
    assert one.dataset == "repro-hour-peg-p1" and one.policy == "repro-hour-peg-p1-ours"
    assert one.pretrained("global") != Names("peg", "hour").pretrained("global")
