"""bench/headline.py's assembly of the headline figures from a run's reports (the runs
themselves are the pipeline's own commands, tested where they live)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

spec = importlib.util.spec_from_file_location(
    "headline", Path(__file__).parent.parent / "bench" / "headline.py"
)
headline = importlib.util.module_from_spec(spec)
spec.loader.exec_module(headline)


def _seed(seed: int, ours: float, first: int | None, deploy: float) -> dict:
    row = {"success_rate": ours, "steps_mean": 30.0 + seed, "trials": 100}
    return {
        "seed": seed,
        "table1_all": {"rTc_mm": 1.0 + seed / 10},
        "table2": {"global": {"localisation_mm": 1.3}, "attention": {"mAP50_95": 0.9}},
        "fig7_first_20mm": first,
        "deploy_s": deploy,
        "deploy_cpu_s": 2 * deploy,
        "table3": {"ours": row, "b1": row | {"success_rate": 0.4, "steps_mean": None}},
    }


def test_the_headline_is_the_mean_and_range_over_pipeline_seeds():
    per_seed = [_seed(0, 0.97, 150, 1800), _seed(1, 1.0, None, 2100), _seed(2, 0.94, 170, 1500)]
    s = headline.summarise(per_seed)
    assert s["table3"]["ours"]["success_rate"] == pytest.approx(
        {"mean": 0.97, "min": 0.94, "max": 1.0, "n": 3}
    )
    assert s["table3"]["b1"]["steps_mean"] is None
    assert s["fig7_first_20mm"] == {"mean": 160, "min": 150, "max": 170, "n": 2}  # one never
    assert s["deploy_min"]["max"] == pytest.approx(35.0)
    result = {
        "report_seed": 803381,
        "protocol": {"thresholds": "abc", "frozen": True},
        "budget": "hour",
        "seeds": [0, 1, 2],
        "tasks": {"peg": {"summary": s}},
    }
    text = "\n".join(headline.markdown(result))
    assert "report seed 803381" in text and "(frozen)" in text
    assert "| peg | Table III ours: success / steps | 1.0 / 54.4 ± 17.17 | 0.97 (0.94–1.00)" in text
    assert "| peg | Fig. 7: first episode at E_r ≥ 20 mm | ≈ 300 | 160 (150–170) |" in text


def test_fig7_figure_from_the_episode_log(tmp_path):
    log = tmp_path / "episodes.csv"
    log.write_text("episode,E_r\n1,0.002\n2,0.0195\n3,0.020\n4,0.0205\n")
    assert headline.first_at(log) == 3
    assert headline.first_at(log, 0.03) is None
