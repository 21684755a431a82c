"""The residual policy π_θ (eq. 8) as a Stable-Baselines3 soft actor-critic, and its baselines.

Network (paper §V-B-3): a CNN over the image (the attention crop, or the raw eye-in-hand image
for baseline 5), an LSTM over the wrench history, an MLP over the relative pose ``R_p``, merged
by an MLP into the features on which SAC's actor and its critics build (each its own copy of
this extractor, trained by its own loss). The methods (``ours`` and the
paper's baselines 3, 4, 5, see :mod:`policy.residual.methods`) differ only in what the policy sees
and whether the base policy moves underneath.

:class:`SacResidual` plugs a trained model into deployment's ``Residual`` slot.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from stable_baselines3 import SAC
from stable_baselines3.common.vec_env import VecEnv

from policy.residual.actor_critic import ResidualFeatures, ResidualPolicy
from policy.residual.env import WRENCH_AXES, full_action
from policy.residual.methods import METHODS
from policy.residual.observation import AttentionSource, ObservationConfig, Observer
from policy.residual.sac_updates import PipelinedSAC, ResidualSAC, ShiftedReplayBuffer
from workcell.errors import ConfigError


@dataclass(frozen=True)
class AgentConfig:
    """SAC settings; 200 gradient updates after every episode as in the paper."""

    learning_rate: float = 3e-4
    batch_size: int = 64
    gamma: float = 0.98
    gradient_steps: int = 200  # per episode (train_freq: one episode)
    learning_starts: int = 600  # env steps of uniform random residuals before learning
    buffer_size: int = 40_000  # ≥ 300 episodes × 120 steps: nothing is ever dropped
    features_dim: int = 128
    net_arch: tuple[int, ...] = (128, 128)
    # Entropy temperature α, tuned automatically from SB3's start of 1.0. Starting at 0.1 was
    # tried (2026-12-13): the residual turned near-deterministic before the critic knew
    # anything and pushed the peg off a 0.5 mm goal error in 19 of 20 episodes (b4, seed 0).
    ent_coef: str = "auto"
    image_shift: int = 4  # px: random-shift augmentation of sampled images (DrQ)
    #: One feature extractor, trained by the TD loss and read detached by the actor (DrQ's
    #: arrangement, ``ResidualSAC.train_shared``); False: the actor and the critics each their
    #: own, trained by its own loss.
    shared_encoder: bool = False

    def __post_init__(self) -> None:
        if self.batch_size < 1 or self.gradient_steps < 1 or self.buffer_size < self.batch_size:
            raise ConfigError("need batch_size ≥ 1, gradient_steps ≥ 1, buffer ≥ batch")
        if self.image_shift < 0:
            raise ConfigError("image_shift must be ≥ 0 px")


def make_sac(
    env: VecEnv,
    cfg: AgentConfig,
    seed: int,
    tensorboard_log: str | None = None,
    pipelined: bool = False,
) -> SAC:
    """SB3 SAC with the residual features (:class:`~policy.residual.sac_updates.ResidualSAC`),
    trained once per episode; ``pipelined``: each round of updates beside the next episode
    (:class:`~policy.residual.sac_updates.PipelinedSAC`)."""
    return (PipelinedSAC if pipelined else ResidualSAC)(
        ResidualPolicy,
        env,
        learning_rate=cfg.learning_rate,
        buffer_size=cfg.buffer_size,
        learning_starts=cfg.learning_starts,
        batch_size=cfg.batch_size,
        gamma=cfg.gamma,
        train_freq=(1, "episode"),
        gradient_steps=cfg.gradient_steps,
        ent_coef=cfg.ent_coef,
        policy_kwargs={
            "features_extractor_class": ResidualFeatures,
            "features_extractor_kwargs": {"features_dim": cfg.features_dim},
            "net_arch": list(cfg.net_arch),
            # Actor and critics each have their own extractor, or one that the TD loss trains
            # (ResidualPolicy's optimizers for it; SB3's own would train it through the
            # actor's loss only, and the TD error would never shape the features).
            "share_features_extractor": cfg.shared_encoder,
            "optimizer_kwargs": {"fused": True},  # one kernel per step, not one per tensor
        },
        replay_buffer_class=ShiftedReplayBuffer,
        replay_buffer_kwargs={"image_shift": cfg.image_shift},
        tensorboard_log=tensorboard_log,
        seed=seed,
        device="cpu",
        verbose=0,
    )


MODEL_FILE, CARD_FILE = "model.zip", "policy.json"


def load_model(path: Path) -> SAC:
    """A saved residual; one saved by cm4rasse before 0.4, whose classes lived in modules that
    have moved (``policy.residual_agent``), is refused with what to do."""
    try:
        return SAC.load(path, device="cpu")
    except ModuleNotFoundError as e:
        raise ConfigError(
            f"{path}: saved by an older cm4rasse ({e.name} no longer exists); "
            "train it again with this version"
        ) from e


@dataclass(frozen=True)
class PolicyCard:
    """What a trained residual needs at deployment, saved next to its model."""

    task: str
    method: str
    observation: dict
    seed: int
    episodes: int
    final_E_r: float
    axes: list[str] = field(default_factory=lambda: list(WRENCH_AXES))  # of F_d it sets
    #: The error range it was trained to correct: the median curriculum E_r over the last
    #: episodes (the last E_r alone jumps by ε every episode). None on older cards.
    trained_range: float | None = None
    #: The attention detector whose crops it was trained on; None: the simulator's box.
    attention_detector: str | None = None

    def save(self, directory: Path) -> None:
        (directory / CARD_FILE).write_text(json.dumps(asdict(self), indent=2) + "\n")

    @classmethod
    def load(cls, directory: Path) -> PolicyCard:
        path = Path(directory) / CARD_FILE
        if not path.is_file() or not (Path(directory) / MODEL_FILE).is_file():
            raise ConfigError(f"{directory} holds no trained policy ({CARD_FILE} + {MODEL_FILE})")
        try:
            return cls(**json.loads(path.read_text()))
        except (json.JSONDecodeError, TypeError) as e:
            raise ConfigError(f"{path}: not a policy card ({e})") from e


class SacResidual:
    """A trained π_θ in deployment's ``Residual`` slot: ``F_d = π_θ(I_atten, R_p, F) ⊙ F_max``.

    The crop's box comes from ``attention``; without one, from the attention detector the
    policy was trained on (its card names it), else from the simulator."""

    def __init__(self, directory: Path, attention: AttentionSource | None = None) -> None:
        self.card = PolicyCard.load(directory)
        self.name = self.card.method
        self.trained_range = self.card.trained_range or self.card.final_E_r
        self.base = METHODS[self.card.method].base
        attention = attention or self._trained_attention(directory)
        self.observer = Observer(ObservationConfig(**self.card.observation), attention)
        self.model = load_model(Path(directory) / MODEL_FILE)
        if self.model.action_space.shape != (len(self.card.axes),):
            raise ConfigError(
                f"{directory}: the model acts on {self.model.action_space.shape} "
                f"axes, its card names {self.card.axes}"
            )

    def _trained_attention(self, directory: Path) -> AttentionSource | None:
        if not self.card.attention_detector:
            return None
        from perception.errors import DetectorError
        from perception.localisation import DetectorAttention

        try:
            return DetectorAttention.load(self.card.attention_detector)
        except DetectorError as e:
            raise ConfigError(
                f"{directory} was trained on the crops of "
                f"{self.card.attention_detector}, which does not load ({e}); "
                "pass the attention detector to use"
            ) from e

    def reset(self) -> None:
        self.observer.reset()

    def act(self, ctx) -> np.ndarray:
        obs = self.observer.observe(ctx.cell, ctx.spec, ctx.plan)
        action, _ = self.model.predict(obs, deterministic=True)
        return full_action(action, tuple(self.card.axes)) * ctx.spec.F_max
