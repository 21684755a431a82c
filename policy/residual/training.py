"""Classroom training of the residual policy: SAC on node n4 with the error curriculum (eq. 14).

A run lives in one directory: ``config.json`` (what made it), ``episodes.csv`` (one row per
episode: reward, length, success, the E_r it was played at, the curriculum's next E_r, wall
time), TensorBoard events under ``tb/``, a checkpoint every ``checkpoint_every`` episodes
(model, replay buffer, curriculum state, written to a fresh folder and then named by
``latest.json``, so a kill at any moment leaves the previous checkpoint whole), and at the end
``model.zip`` + ``policy.json``, the files deployment loads, and ``summary.json``. Starting a
run in a directory that holds a checkpoint of the same config resumes it from there.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import cast

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from policy.residual.actor_critic import ResidualPolicy
from policy.residual.agent import MODEL_FILE, AgentConfig, PolicyCard, make_sac
from policy.residual.curriculum import CurriculumConfig, ErrorCurriculum
from policy.residual.env import FORCE_AXES, EnvConfig, InsertionEnv
from policy.residual.methods import method
from policy.residual.observation import AttentionSource, ImageInput, ObservationConfig
from policy.residual.sac_updates import (
    PipelinedSAC,
    ResidualSAC,
    dict_buffer,
    expand,
    save_filled,
    with_image_shift,
)
from policy.skills.event_log import log_line, log_scalars, model_versions
from recordings import McapRecorder, Recorder
from workcell.errors import ConfigError
from workcell.task_geometry import TaskKind

CSV_FIELDS: tuple[str, ...] = (
    "episode",
    "reward",
    "length",
    "success",
    "E_r",
    "E_r_next",
    "wall_s",
    "timesteps",
)


@dataclass(frozen=True)
class TrainConfig:
    task: TaskKind
    method: str = "ours"
    episodes: int = 300
    seed: int = 0
    checkpoint_every: int = 25
    max_steps: int = 120
    image_size: int = 64
    axes: tuple[str, ...] = FORCE_AXES  # the components of F_d the residual sets
    agent: AgentConfig = field(default_factory=AgentConfig)
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)
    #: The attention detector whose box crops the image, as at deployment (the paper trains on
    #: its detector's crops); None: the simulator's box (``OracleAttention``).
    attention_detector: str | None = None
    #: Each round of 200 updates runs beside the next episode (``PipelinedSAC``, one round
    #: behind); False: before it, as SB3 orders them.
    pipelined: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "task", TaskKind(self.task))
        object.__setattr__(self, "axes", tuple(self.axes))
        method(self.method)  # raises on an unknown method
        if self.episodes < 1 or self.checkpoint_every < 1:
            raise ConfigError("episodes and checkpoint_every must be ≥ 1")
        if self.attention_detector and method(self.method).image is not ImageInput.ATTENTION:
            raise ConfigError(f"{self.method} sees no attention crop: no attention detector")

    def sized_agent(self) -> AgentConfig:
        """The agent with a replay buffer just big enough to keep every transition of the run."""
        need = max(self.agent.batch_size, self.episodes * self.max_steps)
        return replace(self.agent, buffer_size=min(self.agent.buffer_size, need))

    def observation(self) -> ObservationConfig:
        return ObservationConfig(image=method(self.method).image, size=self.image_size)

    def env_config(self) -> EnvConfig:
        return EnvConfig(
            task=self.task,
            E_r=self.curriculum.start,
            observation=self.observation(),
            base=method(self.method).base,
            max_steps=self.max_steps,
            axes=self.axes,
        )

    def to_json(self) -> dict:
        d = asdict(self)
        d["task"] = str(self.task)
        d["agent"]["net_arch"] = list(self.agent.net_arch)
        d["axes"] = list(self.axes)
        return d


class CurriculumWrapper(gym.Wrapper):
    """Plays every episode at the curriculum's E_r and reports each outcome to it (eq. 14)."""

    def __init__(self, env: gym.Env, curriculum: ErrorCurriculum) -> None:
        super().__init__(env)
        self.curriculum = curriculum
        self._E_r = curriculum.E_r

    def reset(self, *, seed=None, options=None):
        self._E_r = self.curriculum.E_r
        return self.env.reset(seed=seed, options={**(options or {}), "E_r": self._E_r})

    def step(self, action):
        obs, r, terminated, truncated, info = self.env.step(action)
        if terminated or truncated:
            info["E_r"] = self._E_r
            info["E_r_next"] = self.curriculum.record(info["is_success"])
        return obs, r, terminated, truncated, info


# ---------------------------------------------------------------------- run directory
@dataclass(frozen=True)
class RunDir:
    root: Path

    @property
    def latest(self) -> Path:
        return self.root / "latest.json"

    @property
    def csv(self) -> Path:
        return self.root / "episodes.csv"

    def checkpoint_state(self) -> dict | None:
        if not self.latest.is_file():
            return None
        state = json.loads(self.latest.read_text())
        if not (self.root / state["folder"] / MODEL_FILE).is_file():
            raise ConfigError(f"{self.latest} names a checkpoint that is missing")
        return state

    def save_checkpoint(self, model: SAC, curriculum: ErrorCurriculum, episodes: int) -> None:
        folder = f"checkpoint-{episodes:05d}"
        path = self.root / folder
        path.mkdir(parents=True, exist_ok=True)
        model.save(path / MODEL_FILE)  # a pipelined model first takes the round in flight
        save_filled(dict_buffer(model), path / "replay_buffer.pkl")
        state = {
            "folder": folder,
            "episodes": episodes,
            "timesteps": model.num_timesteps,
            "curriculum": curriculum.state_dict(),
        }
        _write_atomic(self.latest, json.dumps(state, indent=2) + "\n")
        for old in self.root.glob("checkpoint-*"):
            if old.name != folder:
                shutil.rmtree(old, ignore_errors=True)

    def truncate_csv(self, episodes: int) -> None:
        """Drop rows logged after the checkpoint we resume from (they will be played again)."""
        if not self.csv.is_file():
            return
        rows = list(csv.DictReader(self.csv.open()))[:episodes]
        with self.csv.open("w", newline="") as f:
            w = csv.DictWriter(f, CSV_FIELDS)
            w.writeheader()
            w.writerows(rows)


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


# ---------------------------------------------------------------------- the callback
class EpisodeLog(BaseCallback):
    """Per episode: a CSV row, TensorBoard scalars, progress; checkpoints; stop after N."""

    def __init__(
        self,
        run: RunDir,
        cfg: TrainConfig,
        curriculum: ErrorCurriculum,
        episodes: int,
        progress: Callable[[dict], None] | None,
        recorder: Recorder,
    ) -> None:
        super().__init__()
        self.run, self.cfg, self.curriculum, self.recorder = run, cfg, curriculum, recorder
        self.episodes, self.saved_at, self.progress = episodes, episodes, progress
        self.t0 = time.monotonic()
        self.wall0 = 0.0

    def _on_rollout_start(self) -> None:
        # After the previous episode's gradient updates: the right moment for a checkpoint.
        if self.episodes % self.cfg.checkpoint_every == 0 and self.episodes != self.saved_at:
            assert isinstance(self.model, SAC), "the residual's algorithm is SAC"
            self.run.save_checkpoint(self.model, self.curriculum, self.episodes)
            self.saved_at = self.episodes

    def _on_step(self) -> bool:
        for done, info in zip(self.locals["dones"], self.locals["infos"], strict=True):
            if done:
                self._episode_end(info)
        return self.episodes < self.cfg.episodes

    def _episode_end(self, info: dict) -> None:
        self.episodes += 1
        row = {
            "episode": self.episodes,
            "reward": round(float(info["episode"]["r"]), 4),
            "length": int(info["episode"]["l"]),
            "success": int(info["is_success"]),
            "E_r": info["E_r"],
            "E_r_next": info["E_r_next"],
            "wall_s": round(self.wall0 + time.monotonic() - self.t0, 2),
            "timesteps": self.num_timesteps,
        }
        new = not self.run.csv.is_file()
        with self.run.csv.open("a", newline="") as f:
            w = csv.DictWriter(f, CSV_FIELDS)
            if new:
                w.writeheader()
            w.writerow(row)
        for k in ("reward", "length", "success", "E_r"):
            self.logger.record(f"episode/{k}", row[k])
        if self.curriculum.success_rate is not None:  # over eq. 14's sliding window
            self.logger.record("episode/success_rate", self.curriculum.success_rate)
        self.logger.dump(self.num_timesteps)
        self._record(row)
        if self.progress:
            self.progress({**row, "progress": self.episodes / self.cfg.episodes})

    def _record(self, row: dict) -> None:
        """Curriculum state, progress and a log line of the episode, on the env's clock."""
        # make_env's DummyVecEnv, perhaps in SB3's VecTransposeImage, which forwards .envs:
        envs = cast(DummyVecEnv, self.training_env).envs
        t = cast(InsertionEnv, envs[0].unwrapped).clock
        rate = self.curriculum.success_rate
        log_scalars(
            self.recorder,
            "/curriculum",
            t,
            {
                "E_r": row["E_r"],
                "E_r_next": row["E_r_next"],
                "success_rate": -1.0 if rate is None else rate,
            },
        )
        log_scalars(
            self.recorder,
            "/progress",
            t,
            {
                "episode": row["episode"],
                "progress": row["episode"] / self.cfg.episodes,
            },
        )
        log_line(
            self.recorder,
            t,
            f"episode {row['episode']}: reward {row['reward']:.1f}, "
            f"success {row['success']}, E_r {1000 * row['E_r']:.1f} mm",
        )


# ---------------------------------------------------------------------- training
def training_env(
    cfg: TrainConfig, curriculum: ErrorCurriculum, recorder: Recorder | None = None
) -> DummyVecEnv:
    """The classroom env of n4 the run trains in, its E_r set by the curriculum, cropping
    with the run's attention detector when it names one."""

    def make() -> gym.Env:
        env = InsertionEnv(cfg.env_config(), attention=_attention(cfg), recorder=recorder)
        return Monitor(CurriculumWrapper(env, curriculum))

    return DummyVecEnv([make])


def _attention(cfg: TrainConfig) -> AttentionSource | None:
    if not cfg.attention_detector:
        return None
    from perception.localisation import DetectorAttention

    return DetectorAttention.load(cfg.attention_detector)


def _recorder(run: RunDir, cfg: TrainConfig, start_episode: int) -> McapRecorder:
    """This session's recording: one file per start (an MCAP file cannot be appended to)."""
    rec = McapRecorder(run.root / f"training-{start_episode:05d}.mcap")
    rec.metadata(
        "session",
        {
            "kind": "train",
            "task": str(cfg.task),
            "method": cfg.method,
            "seed": str(cfg.seed),
            "start_episode": str(start_episode),
            "episodes": str(cfg.episodes),
            **model_versions(),
        },
    )
    return rec


def train(
    cfg: TrainConfig, out: Path, progress: Callable[[dict], None] | None = None, fresh: bool = False
) -> dict:
    """Train (or resume) the residual; return the run's summary."""
    run = RunDir(Path(out))
    run.root.mkdir(parents=True, exist_ok=True)
    if fresh:
        for p in [run.latest, run.csv, *run.root.glob("checkpoint-*"), run.root / "tb"]:
            shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
    _check_same_config(run.root / "config.json", cfg)
    curriculum = ErrorCurriculum(cfg.curriculum)
    state = run.checkpoint_state()
    recorder = _recorder(run, cfg, 0 if state is None else state["episodes"])
    env = training_env(cfg, curriculum, recorder)
    if state is None:  # no checkpoint yet: the run starts over, and so does its log
        model = make_sac(env, cfg.sized_agent(), cfg.seed, pipelined=cfg.pipelined)
        episodes, wall0 = 0, 0.0
        run.truncate_csv(0)
    else:
        folder = run.root / state["folder"]
        model = (PipelinedSAC if cfg.pipelined else ResidualSAC).load(
            folder / MODEL_FILE,
            env=env,
            device="cpu",
            custom_objects={"policy_class": ResidualPolicy},
        )  # older runs too
        model.load_replay_buffer(folder / "replay_buffer.pkl")
        model.replay_buffer = with_image_shift(expand(dict_buffer(model)), cfg.agent.image_shift)
        model.set_random_seed(cfg.seed + state["episodes"])
        curriculum.load_state_dict(state["curriculum"])
        episodes = state["episodes"]
        run.truncate_csv(episodes)
        wall0 = _last_wall(run)
    model.set_logger(configure(str(run.root / "tb"), ["tensorboard"]))
    log = EpisodeLog(run, cfg, curriculum, episodes, progress, recorder)
    log.wall0 = wall0
    if episodes < cfg.episodes:
        model.learn(total_timesteps=10**9, callback=log, reset_num_timesteps=state is None)
        if model.num_timesteps > cfg.agent.learning_starts:  # updates for the last episode
            model.train(gradient_steps=cfg.agent.gradient_steps, batch_size=cfg.agent.batch_size)
    if log.saved_at != log.episodes:  # so that a run extended later goes on from its end
        run.save_checkpoint(model, curriculum, log.episodes)
    model.save(run.root / MODEL_FILE)
    if isinstance(model, PipelinedSAC):
        model.stop_learner()
    PolicyCard(
        task=str(cfg.task),
        method=cfg.method,
        observation={
            "image": str(cfg.observation().image),
            "size": cfg.image_size,
            "history": cfg.observation().history,
        },
        seed=cfg.seed,
        episodes=cfg.episodes,
        final_E_r=curriculum.E_r,
        axes=list(cfg.axes),
        trained_range=trained_range(run),
        attention_detector=cfg.attention_detector,
    ).save(run.root)
    env.close()
    recorder.close()
    result = summary(run, model)
    _write_atomic(run.root / "summary.json", json.dumps(result, indent=2) + "\n")
    return result


#: Settings a resumed run may change: how long it runs, how often it checkpoints, whether its
#: updates run beside its episodes.
RESUMABLE_CHANGES = {"episodes": None, "checkpoint_every": None, "pipelined": None}
#: Settings added since runs were first saved, at the value older runs had: they resume.
ADDED_SETTINGS = {"attention_detector": None}
ADDED_AGENT_SETTINGS = {"shared_encoder": False}


def _check_same_config(path: Path, cfg: TrainConfig) -> None:
    if path.is_file():
        old = {**ADDED_SETTINGS, **json.loads(path.read_text())}
        old["agent"] = {**ADDED_AGENT_SETTINGS, **old.get("agent", {})}
        if {**old, **RESUMABLE_CHANGES} != {**cfg.to_json(), **RESUMABLE_CHANGES}:
            raise ConfigError(
                f"{path.parent} holds a run with another config; pass --fresh or another --out"
            )
    _write_atomic(path, json.dumps(cfg.to_json(), indent=2) + "\n")


def trained_range(run: RunDir, last: int = 50) -> float:
    """Median of the curriculum's E_r over the run's last ``last`` episodes (m)."""
    rows = list(csv.DictReader(run.csv.open()))[-last:]
    return float(np.median([float(r["E_r"]) for r in rows]))


def _last_wall(run: RunDir) -> float:
    rows = list(csv.DictReader(run.csv.open())) if run.csv.is_file() else []
    return float(rows[-1]["wall_s"]) if rows else 0.0


def summary(run: RunDir, model: SAC) -> dict:
    rows = list(csv.DictReader(run.csv.open()))
    buf = dict_buffer(model)
    filled = buf.buffer_size if buf.full else buf.pos
    per_step = sum(a[0].nbytes for a in buf.observations.values()) * 2  # obs + next obs
    return {
        "episodes": len(rows),
        "timesteps": model.num_timesteps,
        "wall_s": float(rows[-1]["wall_s"]) if rows else 0.0,
        "final_E_r": float(rows[-1]["E_r_next"]) if rows else None,
        "max_E_r": max((float(r["E_r"]) for r in rows), default=None),
        "success_last_50": sum(int(r["success"]) for r in rows[-50:]) / max(1, len(rows[-50:])),
        "replay_buffer_bytes_used": filled * per_step,
        "replay_buffer_bytes_allocated": buf.buffer_size * per_step,
    }


def trailing_mean(y: np.ndarray, k: int = 10) -> np.ndarray:
    """Mean over the last ``k`` episodes at each episode (fewer at the start), as Fig. 7 is
    smoothed."""
    y = np.asarray(y, dtype=float)
    c = np.cumsum(np.insert(y, 0, 0.0))
    i = np.arange(1, len(y) + 1)
    n = np.minimum(i, k)
    return (c[i] - c[i - n]) / n


def set_threads(n: int) -> None:
    torch.set_num_threads(max(1, n))
