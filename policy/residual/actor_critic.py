"""The residual policy's network (paper §V-B-3): a CNN over the image (the attention crop, or the
raw eye-in-hand image for baseline 5), an LSTM over the wrench history, an MLP over the relative
pose ``R_p``, merged by an MLP into the features on which SAC's actor and its critics build
(each its own copy of this extractor, trained by its own loss; or, shared, one copy trained by
the TD loss).

Its own module so that the agent (:mod:`policy.residual.agent`) and the learner process
(:mod:`policy.residual.sac_updates`) both import it, and neither the other.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, cast

import gymnasium as gym
import torch
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.sac.policies import MultiInputPolicy
from torch import nn


class ResidualFeatures(BaseFeaturesExtractor):
    """CNN(image) ⊕ LSTM(wrench history) ⊕ MLP(R_p) → MLP (paper §V-B-3).

    The same in acting and in updates: DrQ's image shift is applied to the sampled batches
    (:class:`~policy.residual.sac_updates.ShiftedReplayBuffer`). ``image_shift`` is accepted,
    unused, so that models saved while the shift was done here still load.
    """

    def __init__(
        self, observation_space: gym.spaces.Dict, features_dim: int = 128, image_shift: int = 0
    ) -> None:
        super().__init__(observation_space, features_dim)
        image = observation_space.spaces.get("image")
        self.cnn = None if image is None else _cnn(_shape(image))
        cnn_dim = 0 if image is None else 64
        n_wrench = _shape(observation_space["wrench"])[-1]
        self.lstm = nn.LSTM(n_wrench, 32, batch_first=True)
        n_pose = _shape(observation_space["relative_pose"])[0]
        self.pose = nn.Sequential(nn.Linear(n_pose, 32), nn.ReLU())
        self.merge = nn.Sequential(nn.Linear(cnn_dim + 64, features_dim), nn.ReLU())

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        _, (h, _) = self.lstm(obs["wrench"])
        parts = [h[-1], self.pose(obs["relative_pose"])]
        if self.cnn is not None:  # SB3 hands images channel-first in [0, 1]
            parts.insert(0, self.cnn(obs["image"]))
        return self.merge(torch.cat(parts, dim=1))


def _shape(space: gym.spaces.Space[Any]) -> tuple[int, ...]:
    """A box's shape (gymnasium types every space's shape as optional)."""
    assert space.shape is not None, "the residual's observations are boxes"
    return space.shape


def _cnn(shape: tuple[int, ...]) -> nn.Sequential:
    """The image branch: two convolutions and a linear layer to 64 features. The convolution
    weights are channels-last, so that oneDNN computes the same sums in NHWC, which on this
    CPU takes about half of NCHW's time (``bench/sac_update.py``); the input may stay NCHW."""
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
    cnn = nn.Sequential(layers, nn.Linear(n, 64), nn.ReLU())
    return cnn.to(memory_format=torch.channels_last)  # pyright: ignore[reportCallIssue] - torch's overloads of Module.to omit its memory_format keyword


class TdFeatureCritic(ContinuousCritic):
    """SB3's critic, except that its features carry gradients only where they are learnt:
    in the TD loss. The actor's loss differentiates Q(s, π(s)) with respect to the action
    alone (the critic's optimizer never steps on it), and the target critic runs under
    ``no_grad``; SB3 builds the graph of the critic's CNN and LSTM in both, and the actor's
    loss then runs a backward pass through them for nothing. The learning is the same; an
    update is about 10 % cheaper (``bench/sac_update.py``)."""

    def forward(self, obs, actions: torch.Tensor) -> tuple[torch.Tensor, ...]:
        grad = (
            torch.is_grad_enabled()
            and not self.share_features_extractor
            and not actions.requires_grad
        )  # π's action: the actor's loss
        with torch.set_grad_enabled(grad):
            features = self.extract_features(obs, self.features_extractor)
        return tuple(q(torch.cat([features, actions], dim=1)) for q in self.q_networks)


class ResidualPolicy(MultiInputPolicy):
    """SB3's multi-input SAC policy with :class:`TdFeatureCritic` critics.

    With ``share_features_extractor``, DrQ's arrangement (Kostrikov et al., 2020) instead of
    SB3's: one extractor, which the critic's optimizer trains through the TD loss and the actor
    reads detached (its optimizer holds the actor's heads alone); SB3 would train a shared
    extractor through the actor's loss only. The update that goes with it is
    :meth:`policy.residual.sac_updates.ResidualSAC.train_shared`."""

    def _build(self, lr_schedule) -> None:
        super()._build(lr_schedule)
        if not self.share_features_extractor:
            return
        heads = [p for n, p in self.actor.named_parameters() if not n.startswith("features_")]
        # SB3 types it type[Optimizer], whose base __init__ has no lr; every subclass has one:
        make = cast(Callable[..., torch.optim.Optimizer], self.optimizer_class)
        self.actor.optimizer = make(heads, lr=lr_schedule(1), **self.optimizer_kwargs)
        self.critic.optimizer = make(
            self.critic.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs
        )

    def make_critic(self, features_extractor=None) -> TdFeatureCritic:
        kwargs = self._update_features_extractor(self.critic_kwargs, features_extractor)
        return TdFeatureCritic(**kwargs).to(self.device)
