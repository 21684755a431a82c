"""Residual training on tiny budgets: logs, checkpoints, resume after SIGKILL, deployment."""

from __future__ import annotations

import csv
import hashlib
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import validate_mcap
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from policy.experiments.evaluation import EvalConfig, evaluate
from policy.residual.agent import AgentConfig, PolicyCard, SacResidual
from policy.residual.observation import ImageInput
from policy.residual.training import TrainConfig, train
from recordings import info, iter_messages
from workcell.errors import ConfigError

pytestmark = pytest.mark.slow

TINY = AgentConfig(gradient_steps=3, learning_starts=8, batch_size=8)


def _rows(run: Path) -> list[dict]:
    return list(csv.DictReader((run / "episodes.csv").open()))


def test_short_run_writes_logs_checkpoint_and_a_deployable_model(tmp_path: Path) -> None:
    cfg = TrainConfig(task="peg", episodes=3, checkpoint_every=2, max_steps=6, agent=TINY)
    summary = train(cfg, tmp_path)
    rows = _rows(tmp_path)
    assert [int(r["episode"]) for r in rows] == [1, 2, 3]
    assert all(int(r["length"]) <= 6 and float(r["E_r"]) == 0.002 for r in rows)
    # checkpoints at 2 and at the end, so that a longer run goes on from episode 3
    assert json.loads((tmp_path / "latest.json").read_text())["episodes"] == 3
    assert [p.name for p in tmp_path.glob("checkpoint-*")] == ["checkpoint-00003"]
    (events,) = (tmp_path / "tb").rglob("events.out.tfevents.*")
    tb = EventAccumulator(str(events.parent))
    tb.Reload()
    logged = {"episode/reward", "episode/success", "episode/success_rate", "episode/E_r"}
    assert logged <= set(tb.Tags()["scalars"])
    assert summary["episodes"] == 3 and summary["replay_buffer_bytes_used"] > 0
    card = PolicyCard.load(tmp_path)
    assert card.method == "ours" and card.observation["image"] == ImageInput.ATTENTION
    # The run is recorded: every step's residual action and reward, every episode's curriculum
    # state, progress and log line, on a clock that runs on across episodes.
    counts = validate_mcap(tmp_path / "training-00000.mcap")
    steps = sum(int(r["length"]) for r in rows)
    assert counts["/residual"] == counts["/reward"] == steps
    assert counts["/curriculum"] == counts["/progress"] == counts["/log"] == 3
    times = [e.time for e in iter_messages(tmp_path / "training-00000.mcap", {"/reward"})]
    assert np.all(np.diff(times) > 0)
    # …and the cell's state at the policy rate (approach included), so the run can be replayed.
    states = [e.time for e in iter_messages(tmp_path / "training-00000.mcap", {"/state"})]
    assert len(states) > steps and np.all(np.diff(states) > 0)
    # The trained residual plugs into deployment; a recorded trial holds what it did and saw.
    result = evaluate(
        EvalConfig(
            task="peg",
            method="ours",
            model=str(tmp_path),
            trials=1,
            cell="classroom",
            record_dir=str(tmp_path / "rec"),
        )
    )
    trial = result["trials"][0]
    assert trial["outcome"] in {"success", "timeout", "excessive_force", "slip"}
    (path,) = (tmp_path / "rec").glob("*.mcap")
    counts = validate_mcap(path)
    assert counts["/residual"] == counts["/camera/attention_crop"] == trial["steps"]
    assert counts["/camera/eye_in_hand/attention"] == trial["steps"] and counts["/log"] == 1
    session = info(path).metadata["session"]  # which model made it, by content
    digest = hashlib.sha256((tmp_path / "model.zip").read_bytes()).hexdigest()[:12]
    assert session["model_version"] == digest and session["cm4rasse_version"]


def test_baseline_4_sees_no_image_and_baseline_3_has_no_base_motion(tmp_path: Path) -> None:
    for name, image, base in (("b4", ImageInput.NONE, True), ("b3", ImageInput.ATTENTION, False)):
        cfg = TrainConfig(task="peg", method=name, episodes=1, max_steps=3, agent=TINY)
        assert cfg.env_config().base is base
        train(cfg, tmp_path / name)
        residual = SacResidual(tmp_path / name)
        assert residual.base is base
        assert ("image" in residual.model.observation_space.spaces) == (image != ImageInput.NONE)


def test_killed_run_resumes_from_its_last_checkpoint(tmp_path: Path) -> None:
    args = [
        "--task",
        "peg",
        "--episodes",
        "5",
        "--checkpoint-every",
        "2",
        "--max-steps",
        "4",
        "--gradient-steps",
        "2",
        "--learning-starts",
        "6",
        "--out",
        str(tmp_path),
        "--attention-detector",
        "oracle",
    ]
    cmd = [sys.executable, "-m", "server.cli", "policy", "train", *args, "--progress", "json"]
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=env)
    for line in proc.stdout:  # the checkpoint at 2 is written before episode 3 starts
        if json.loads(line).get("episode") == 3:
            proc.send_signal(signal.SIGKILL)
            break
    proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    checkpoint = json.loads((tmp_path / "latest.json").read_text())
    before = _rows(tmp_path)
    assert checkpoint["episodes"] == 2 and len(before) == 3
    assert not (tmp_path / "model.zip").exists()
    assert checkpoint["timesteps"] == int(before[1]["timesteps"])

    done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300, check=False)
    assert done.returncode == 0, done.stderr
    rows = _rows(tmp_path)
    assert [int(r["episode"]) for r in rows] == [1, 2, 3, 4, 5]  # episode 3 replayed, once
    timesteps = [int(r["timesteps"]) for r in rows]
    assert np.all(np.diff(timesteps) > 0) and (tmp_path / "model.zip").is_file()
    # The resumed run continues from the checkpoint's step count, not from zero.
    assert timesteps[2] - int(rows[2]["length"]) == checkpoint["timesteps"]
    assert rows[:2] == before[:2]
    assert json.loads(done.stdout.splitlines()[-1])["episodes"] == 5


def test_a_run_directory_with_another_config_is_refused(tmp_path: Path) -> None:
    train(TrainConfig(task="peg", episodes=1, max_steps=2, agent=TINY), tmp_path)
    with pytest.raises(ConfigError, match="another config"):
        train(TrainConfig(task="peg", episodes=1, max_steps=3, agent=TINY), tmp_path)
    # A run saved before a setting existed resumes, at the value it had then…
    config = tmp_path / "config.json"
    old = json.loads(config.read_text())
    del old["attention_detector"]
    config.write_text(json.dumps(old))
    first = _rows(tmp_path)
    train(TrainConfig(task="peg", episodes=2, max_steps=2, agent=TINY), tmp_path)
    rows = _rows(tmp_path)  # extended: on from the finished run's last checkpoint
    assert [r["episode"] for r in rows] == ["1", "2"] and rows[0] == first[0]
    # A run killed before its first checkpoint starts over, its log too (no second episode 1).
    (tmp_path / "latest.json").unlink()
    train(TrainConfig(task="peg", episodes=2, max_steps=2, agent=TINY), tmp_path)
    assert [r["episode"] for r in _rows(tmp_path)] == ["1", "2"]
    # …and not at another.
    config.write_text(json.dumps(old))
    with pytest.raises(ConfigError, match="another config"):
        train(
            TrainConfig("peg", episodes=3, max_steps=2, agent=TINY, attention_detector="m"),
            tmp_path,
        )


def test_missing_model_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="holds no trained policy"):
        SacResidual(tmp_path)


def test_ours_trains_on_a_detectors_crops_or_says_there_is_none(tmp_path: Path, capsys) -> None:
    from server.cli import main

    argv = ["--home", str(tmp_path), "policy", "train", "--task", "peg", "--episodes", "1"]
    assert main(argv) != 0
    err = capsys.readouterr().err
    assert "no attention detector for the peg" in err and "--attention-detector oracle" in err
    assert not (tmp_path / "policies").exists()
