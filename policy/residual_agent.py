"""The residual policy π_θ (eq. 8) as a Stable-Baselines3 soft actor-critic, and its baselines.

Network (paper §V-B-3): a CNN over the image (the attention crop, or the raw eye-in-hand image
for baseline 5), an LSTM over the wrench history, an MLP over the relative pose ``R_p``, merged
by an MLP into the features on which SAC's actor and its critics build (each its own copy of
this extractor, trained by its own loss). The methods (``ours`` and the
paper's baselines 3, 4, 5, see :mod:`policy.methods`) differ only in what the policy sees and
whether the base policy moves underneath.

:class:`SacResidual` plugs a trained model into deployment's ``Residual`` slot.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.sac.policies import MultiInputPolicy
from torch import nn

from policy.methods import METHODS
from policy.observation import AttentionSource, ObservationConfig, Observer
from policy.residual_env import WRENCH_AXES, full_action
from policy.sac_updates import PipelinedSAC, ShiftedReplayBuffer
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

    def __post_init__(self) -> None:
        if self.batch_size < 1 or self.gradient_steps < 1 or self.buffer_size < self.batch_size:
            raise ConfigError("need batch_size ≥ 1, gradient_steps ≥ 1, buffer ≥ batch")
        if self.image_shift < 0:
            raise ConfigError("image_shift must be ≥ 0 px")


class ResidualFeatures(BaseFeaturesExtractor):
    """CNN(image) ⊕ LSTM(wrench history) ⊕ MLP(R_p) → MLP (paper §V-B-3).

    The same in acting and in updates: DrQ's image shift is applied to the sampled batches
    (:class:`~policy.sac_updates.ShiftedReplayBuffer`). ``image_shift`` is accepted, unused,
    so that models saved while the shift was done here still load.
    """

    def __init__(
        self, observation_space: gym.spaces.Dict, features_dim: int = 128, image_shift: int = 0
    ) -> None:
        super().__init__(observation_space, features_dim)
        image = observation_space.spaces.get("image")
        self.cnn = None if image is None else _cnn(image.shape)
        cnn_dim = 0 if image is None else 64
        n_wrench = observation_space["wrench"].shape[-1]
        self.lstm = nn.LSTM(n_wrench, 32, batch_first=True)
        n_pose = observation_space["relative_pose"].shape[0]
        self.pose = nn.Sequential(nn.Linear(n_pose, 32), nn.ReLU())
        self.merge = nn.Sequential(nn.Linear(cnn_dim + 64, features_dim), nn.ReLU())

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        _, (h, _) = self.lstm(obs["wrench"])
        parts = [h[-1], self.pose(obs["relative_pose"])]
        if self.cnn is not None:  # SB3 hands images channel-first in [0, 1]
            parts.insert(0, self.cnn(obs["image"]))
        return self.merge(torch.cat(parts, dim=1))


def _cnn(shape: tuple[int, ...]) -> nn.Sequential:
    c, h, w = shape
    layers = nn.Sequential(  # small on purpose: 200 updates per episode on one CPU core
        nn.Conv2d(c, 16, 8, stride=4, padding=2),
        nn.ReLU(),
        nn.Conv2d(16, 32, 4, stride=2, padding=1),
        nn.ReLU(),
        nn.Flatten(),
    )
    with torch.no_grad():
        n = layers(torch.zeros(1, c, h, w)).shape[1]
    return nn.Sequential(layers, nn.Linear(n, 64), nn.ReLU())


class TdFeatureCritic(ContinuousCritic):
    """SB3's critic, except that its features carry gradients only where they are learnt:
    in the TD loss. The actor's loss differentiates Q(s, π(s)) with respect to the action
    alone (the critic's optimizer never steps on it), and the target critic runs under
    ``no_grad``; SB3 builds the graph of the critic's CNN and LSTM in both, and the actor's
    loss then runs a backward pass through them for nothing. The learning is the same; an
    update is about 10 % cheaper (``bench/sac_update.py``)."""

    def forward(self, obs, actions: torch.Tensor) -> tuple[torch.Tensor, ...]:
        grad = (torch.is_grad_enabled() and not self.share_features_extractor
                and not actions.requires_grad)  # π's action: the actor's loss  # fmt: skip
        with torch.set_grad_enabled(grad):
            features = self.extract_features(obs, self.features_extractor)
        return tuple(q(torch.cat([features, actions], dim=1)) for q in self.q_networks)


class ResidualPolicy(MultiInputPolicy):
    """SB3's multi-input SAC policy with :class:`TdFeatureCritic` critics."""

    def make_critic(self, features_extractor=None) -> TdFeatureCritic:
        kwargs = self._update_features_extractor(self.critic_kwargs, features_extractor)
        return TdFeatureCritic(**kwargs).to(self.device)


def make_sac(
    env: VecEnv,
    cfg: AgentConfig,
    seed: int,
    tensorboard_log: str | None = None,
    pipelined: bool = False,
) -> SAC:
    """SB3 SAC with the residual features, trained once per episode; ``pipelined``: each
    round of updates beside the next episode (:class:`~policy.sac_updates.PipelinedSAC`)."""
    return (PipelinedSAC if pipelined else SAC)(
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
            # Actor and critics each have their own extractor. Shared, SB3 trains it through
            # the actor's loss only (the critic's forward runs with gradients off), so the
            # TD error never shapes the image or wrench features.
            "share_features_extractor": False,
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
        self.model = SAC.load(Path(directory) / MODEL_FILE, device="cpu")
        if self.model.action_space.shape != (len(self.card.axes),):
            raise ConfigError(f"{directory}: the model acts on {self.model.action_space.shape} "
                              f"axes, its card names {self.card.axes}")  # fmt: skip

    def _trained_attention(self, directory: Path) -> AttentionSource | None:
        if not self.card.attention_detector:
            return None
        from perception.errors import DetectorError
        from perception.localisation import DetectorAttention

        try:
            return DetectorAttention.load(self.card.attention_detector)
        except DetectorError as e:
            raise ConfigError(f"{directory} was trained on the crops of "
                              f"{self.card.attention_detector}, which does not load ({e}); "
                              "pass the attention detector to use") from e  # fmt: skip

    def reset(self) -> None:
        self.observer.reset()

    def act(self, ctx) -> np.ndarray:
        obs = self.observer.observe(ctx.cell, ctx.spec, ctx.plan)
        action, _ = self.model.predict(obs, deterministic=True)
        return full_action(action, tuple(self.card.axes)) * ctx.spec.F_max
