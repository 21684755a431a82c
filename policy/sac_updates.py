"""How the residual's SAC gradient updates run: DrQ's image shift on every sampled batch, and the
200 updates after an episode beside the next episode instead of before it.

Both exist for issue 5's wall-clock budget (300 episodes on this 2-core machine): a round of
200 updates costs more than the episode it follows, so the two are run at once, one on each
core; MuJoCo, the renderer and torch release the GIL while they compute.
"""

from __future__ import annotations

import copy
import threading

import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import DictReplayBuffer
from stable_baselines3.common.type_aliases import DictReplayBufferSamples


def random_shift(images: np.ndarray, pad: int) -> np.ndarray:
    """Each image of ``(n, c, h, w)`` translated by its own integer shift in ``[-pad, pad]`` px,
    edges replicated (DrQ's augmentation, Kostrikov et al., 2020)."""
    n, _, h, w = images.shape
    padded = np.pad(images, ((0, 0), (0, 0), (pad, pad), (pad, pad)), mode="edge")
    shifts = np.random.randint(0, 2 * pad + 1, (n, 2))
    return np.stack([padded[i, :, y : y + h, x : x + w] for i, (y, x) in enumerate(shifts)])


class ShiftedReplayBuffer(DictReplayBuffer):
    """SB3's dict replay buffer whose sampled images, the observations' and the next
    observations', are shifted by :func:`random_shift` (``image_shift`` px), once per sampled
    batch as DrQ does: the critic's TD loss and the actor's loss see the same shifted
    observation, the target its own shifted next one. The shift runs on the stored uint8
    images, a sixth of the cost of shifting float images inside every forward pass.

    The crop's content (tool against fit) moves as one, so what the policy must read is
    unchanged; the shift lets an image critic learn from a few thousand transitions.
    """

    def __init__(self, *args, image_shift: int = 0, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.image_shift = image_shift

    def _get_samples(self, batch_inds: np.ndarray, env=None) -> DictReplayBufferSamples:
        samples = super()._get_samples(batch_inds, env)
        if self.image_shift and "image" in samples.observations:
            for obs in (samples.observations, samples.next_observations):
                obs["image"] = torch.from_numpy(
                    random_shift(obs["image"].numpy(), self.image_shift)
                )
        return samples


def with_image_shift(buffer: DictReplayBuffer, image_shift: int) -> ShiftedReplayBuffer:
    """A replay buffer loaded from a checkpoint saved before the shift moved out of the feature
    extractor (a plain ``DictReplayBuffer``), made to shift as a new run's does."""
    if not isinstance(buffer, ShiftedReplayBuffer):
        buffer.__class__ = ShiftedReplayBuffer  # the subclass adds one attribute and no state
    buffer.image_shift = image_shift
    return buffer


class _Pending:
    """Transitions played while a round of updates runs; they join the buffer after it."""

    def __init__(self) -> None:
        self.transitions: list[tuple] = []

    def add(self, *args, **kwargs) -> None:
        self.transitions.append(copy.deepcopy((args, kwargs)))

    def flush(self, buffer: DictReplayBuffer) -> None:
        for args, kwargs in self.transitions:
            buffer.add(*args, **kwargs)
        self.transitions.clear()


class _SerialLogger:
    """SB3's logger, one call at a time: a round's updates record while an episode's log dumps."""

    def __init__(self, logger) -> None:
        self._logger, self._lock = logger, threading.Lock()

    def record(self, *args, **kwargs) -> None:
        with self._lock:
            self._logger.record(*args, **kwargs)

    def record_mean(self, *args, **kwargs) -> None:
        with self._lock:
            self._logger.record_mean(*args, **kwargs)

    def dump(self, *args, **kwargs) -> None:
        with self._lock:
            self._logger.dump(*args, **kwargs)

    def __getattr__(self, name: str):
        return getattr(self._logger, name)


class PipelinedSAC(SAC):
    """SAC whose round of gradient updates after an episode runs on a thread of its own while
    the next episode is played.

    That episode is played by a copy of the actor as it stood when the round began (one round
    behind, as in actor-learner set-ups), and its transitions join the replay buffer when the
    round ends, so a round samples only episodes that were complete when it began. Everything
    that reads the learner (saving the model or the buffer, the next round) first waits for
    the round in flight. The global random generators are shared by the two threads, so a
    seed fixes the run only up to their interleaving.
    """

    def _setup_model(self) -> None:
        super()._setup_model()
        self._round: threading.Thread | None = None
        self._round_error: BaseException | None = None
        self._pending = _Pending()
        self._behaviour = copy.deepcopy(self.policy)
        self._behaviour.set_training_mode(False)

    @property
    def logger(self):
        if not isinstance(self._logger, _SerialLogger):
            self._logger = _SerialLogger(self._logger)
        return self._logger

    def train(self, gradient_steps: int, batch_size: int) -> None:
        """Start a round of ``gradient_steps`` updates and return; the next episode plays."""
        self.finish_round()
        self._behaviour.actor.load_state_dict(self.actor.state_dict())
        self._round = threading.Thread(
            target=self._run_round, args=(gradient_steps, batch_size), daemon=True
        )
        self._round.start()

    def _run_round(self, gradient_steps: int, batch_size: int) -> None:
        try:
            super().train(gradient_steps, batch_size)
        except BaseException as e:  # re-raised on the main thread by finish_round
            self._round_error = e

    def finish_round(self) -> None:
        """Wait for the round in flight, if any; then the played transitions join the buffer."""
        if self._round is not None:
            self._round.join()
            self._round = None
        self._pending.flush(self.replay_buffer)
        if self._round_error is not None:
            error, self._round_error = self._round_error, None
            raise RuntimeError("a round of SAC updates failed") from error

    def predict(self, observation, state=None, episode_start=None, deterministic=False):
        policy = self._behaviour if self._round is not None else self.policy
        return policy.predict(observation, state, episode_start, deterministic)

    def _store_transition(self, replay_buffer, *args) -> None:
        target = self._pending if self._round is not None else replay_buffer
        super()._store_transition(target, *args)

    def save(self, *args, **kwargs) -> None:
        self.finish_round()
        super().save(*args, **kwargs)

    def save_replay_buffer(self, path) -> None:
        self.finish_round()
        super().save_replay_buffer(path)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_round", "_round_error", "_pending",
                "_behaviour"]  # fmt: skip
