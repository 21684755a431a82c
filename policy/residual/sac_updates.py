"""How the residual's SAC gradient updates run: DrQ's image shift on every sampled batch, DrQ's
shared encoder if asked for (:class:`ResidualSAC`), and the 200 updates after an episode beside
the next episode instead of before it.

Both exist for issue 5's wall-clock budget (300 episodes on this 2-core machine): a round of
200 updates costs more than the episode it follows, so the two are run at once, one on each
core, the updates in a learner process.
"""

from __future__ import annotations

import copy
import io
import multiprocessing as mp
import os
import tempfile
import traceback
from multiprocessing.connection import Connection
from typing import Any, cast

import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.save_util import save_to_pkl
from stable_baselines3.common.type_aliases import DictReplayBufferSamples
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.sac.policies import LOG_STD_MAX, LOG_STD_MIN
from torch.nn import functional as F

from policy.residual.actor_critic import ResidualPolicy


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
    images, before they become floats.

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


def dict_buffer(model: OffPolicyAlgorithm) -> DictReplayBuffer:
    """The model's replay buffer: a dict one, the residual's observations being a dict."""
    buffer = model.replay_buffer
    assert isinstance(buffer, DictReplayBuffer), "the residual's observations are a dict"
    return buffer


def with_image_shift(buffer: DictReplayBuffer, image_shift: int) -> ShiftedReplayBuffer:
    """A replay buffer loaded from a checkpoint saved before the shift moved out of the feature
    extractor (a plain ``DictReplayBuffer``), made to shift as a new run's does."""
    if not isinstance(buffer, ShiftedReplayBuffer):
        buffer.__class__ = ShiftedReplayBuffer  # the subclass adds one attribute and no state
    shifted = cast(ShiftedReplayBuffer, buffer)  # its class was just replaced, as above
    shifted.image_shift = image_shift
    return shifted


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


BUFFER_ARRAYS = ("actions", "rewards", "dones", "timeouts")


def _buffer_arrays(buffer: DictReplayBuffer) -> dict[str, np.ndarray]:
    """Every array of a dict replay buffer, by a flat name."""
    arrays = {name: getattr(buffer, name) for name in BUFFER_ARRAYS}
    for part in ("observations", "next_observations"):
        arrays |= {f"{part}/{k}": v for k, v in getattr(buffer, part).items()}
    return arrays


def _set_buffer_array(buffer: DictReplayBuffer, name: str, array: np.ndarray) -> None:
    part, _, key = name.partition("/")
    if key:
        getattr(buffer, part)[key] = array
    else:
        setattr(buffer, name, array)


def save_filled(buffer: DictReplayBuffer, path) -> None:
    """Pickle the buffer with its arrays cut to the filled part: a run's buffer is allocated
    whole at the start (900 MB for 300 peg episodes), and a checkpoint of a quarter-full one
    need not write the zeros. :func:`expand` makes it whole again after loading."""
    trimmed = copy.copy(buffer)
    trimmed.observations, trimmed.next_observations = {}, {}
    end = buffer.buffer_size if buffer.full else buffer.pos
    for name, a in _buffer_arrays(buffer).items():
        _set_buffer_array(trimmed, name, a[:end].view(np.ndarray))
    save_to_pkl(path, trimmed)


def expand(buffer: DictReplayBuffer) -> DictReplayBuffer:
    """A loaded buffer with every array at ``buffer_size`` rows again (zeros beyond the filled
    part, as allocated); a buffer saved whole is returned as it is."""
    for name, a in _buffer_arrays(buffer).items():
        if len(a) < buffer.buffer_size:
            whole = np.zeros((buffer.buffer_size, *a.shape[1:]), a.dtype)
            whole[: len(a)] = a
            _set_buffer_array(buffer, name, whole)
    return buffer


def _map(path: str, layout: list[tuple[str, str, tuple, int]]) -> dict[str, np.ndarray]:
    return {
        name: np.memmap(path, dtype=np.dtype(dtype), mode="r+", offset=offset, shape=shape)
        for name, dtype, shape, offset in layout
    }


def share_buffer(buffer: DictReplayBuffer) -> tuple[str, list]:
    """Move the buffer's arrays into one file in shared memory (``/dev/shm``) and return its
    path and layout, for a second process to map. The caller unlinks the file once both have
    it open, so that nothing is left behind when either is killed."""
    arrays, layout, offset = _buffer_arrays(buffer), [], 0
    for name, a in arrays.items():
        layout.append((name, a.dtype.str, a.shape, offset))
        offset += -(-a.nbytes // 4096) * 4096  # page-aligned
    shm = "/dev/shm" if os.path.isdir("/dev/shm") else None  # else the temp dir
    fd, path = tempfile.mkstemp(prefix="cm4rasse-replay-", dir=shm)
    os.ftruncate(fd, max(offset, 1))
    os.close(fd)
    for name, view in _map(path, layout).items():
        view[...] = arrays[name]
        _set_buffer_array(buffer, name, view)
    return path, layout


def _learner(conn, model_zip: bytes, image_shift: int, path: str, layout: list, seed: int):
    """The learner process: rounds of SAC updates on the shared buffer, on request."""
    torch.set_num_threads(1)

    model = ResidualSAC.load(
        io.BytesIO(model_zip), device="cpu", custom_objects={"policy_class": ResidualPolicy}
    )
    model.set_random_seed(seed)
    buffer = with_image_shift(dict_buffer(model), image_shift)  # as load made it
    model.replay_buffer = buffer
    for name, view in _map(path, layout).items():
        _set_buffer_array(buffer, name, view)
    model.set_logger(Logger(None, []))  # no output; configure(None) would make a /tmp dir
    conn.send("ready")
    while True:
        try:
            request = conn.recv()
        except EOFError:  # the training process is gone
            return
        if request is None:
            return
        pos, full, gradient_steps, batch_size, progress = request
        model.replay_buffer.pos, model.replay_buffer.full = pos, full
        model._current_progress_remaining = progress
        try:
            model.train(gradient_steps, batch_size)
            state = _learner_state(model)
        except Exception:
            conn.send(("error", traceback.format_exc()))
            continue
        conn.send(("ok", state))


def _learner_state(model: SAC) -> bytes:
    """Networks, optimizers, entropy coefficient, update count and logged values, as bytes."""
    logged = dict(model.logger.name_to_value)
    model.logger.dump()
    state = {
        "parameters": model.get_parameters(),
        "log_ent_coef": None if model.log_ent_coef is None else model.log_ent_coef.detach(),
        "n_updates": model._n_updates,
        "logged": logged,
    }
    out = io.BytesIO()
    torch.save(state, out)
    return out.getvalue()


def _act(actor, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """SB3's ``Actor.action_log_prob`` from features already extracted: a squashed Gaussian
    sample and its log-probability, per row."""
    latent = actor.latent_pi(features)
    log_std = torch.clamp(actor.log_std(latent), LOG_STD_MIN, LOG_STD_MAX)
    return actor.action_dist.log_prob_from_params(actor.mu(latent), log_std)


def _q(critic, features: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """Every Q head of ``critic`` on ``(features, actions)``, one column each."""
    x = torch.cat([features, actions], dim=1)
    return torch.cat([q(x) for q in critic.q_networks], dim=1)


class ResidualSAC(SAC):
    """SB3's SAC, whose updates with a shared encoder are DrQ's (:meth:`train_shared`)."""

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        if self.policy.share_features_extractor:
            self.train_shared(gradient_steps, batch_size)
        else:
            super().train(gradient_steps, batch_size)

    def train_shared(self, gradient_steps: int, batch_size: int) -> None:
        """SB3's SAC update (the same losses, α's tuning, order of steps and target update),
        with the encoder φ run three times per update instead of five, and backpropagated
        once instead of twice: φ(s) with gradients, for the TD loss that alone trains it; φ(s')
        and the target's φ̄(s') without; the actor reads φ(s) detached, as it was before the
        critic's step (where DrQ runs φ(s) again after it)."""
        if self.use_sde:
            raise NotImplementedError("the shared-encoder update has no state-dependent noise")
        self.policy.set_training_mode(True)
        optimizers = [self.actor.optimizer, self.critic.optimizer]
        if self.ent_coef_optimizer is not None:
            optimizers.append(self.ent_coef_optimizer)
        self._update_learning_rate(optimizers)
        logged: dict[str, list[float]] = {"ent_coef": [], "actor_loss": [], "critic_loss": []}
        for step in range(gradient_steps):
            batch = dict_buffer(self).sample(batch_size, env=self._vec_normalize_env)
            discounts = batch.discounts if batch.discounts is not None else self.gamma
            encoder, target = self.critic.features_extractor, self.critic_target.features_extractor
            h = self.critic.extract_features(batch.observations, encoder)
            with torch.no_grad():
                h_next = self.critic.extract_features(batch.next_observations, encoder)
                h_next_target = self.critic_target.extract_features(batch.next_observations, target)
            actions_pi, log_prob = _act(self.actor, h.detach())
            ent_coef = self._step_ent_coef(log_prob.reshape(-1, 1), logged)
            with torch.no_grad():
                next_actions, next_log_prob = _act(self.actor, h_next)
                next_q = _q(self.critic_target, h_next_target, next_actions).min(1, keepdim=True)
                soft = next_q.values - ent_coef * next_log_prob.reshape(-1, 1)
                target_q = batch.rewards + (1 - batch.dones) * discounts * soft
            current = _q(self.critic, h, batch.actions)
            losses = sum(F.mse_loss(q, target_q) for q in current.split(1, dim=1))
            critic_loss = 0.5 * cast(torch.Tensor, losses)  # sum's start 0 types it "| int"
            self._step(self.critic.optimizer, critic_loss, logged["critic_loss"])
            q_pi = _q(self.critic, h.detach(), actions_pi).min(1, keepdim=True).values
            actor_loss = (ent_coef * log_prob.reshape(-1, 1) - q_pi).mean()
            self._step(self.actor.optimizer, actor_loss, logged["actor_loss"])
            if step % self.target_update_interval == 0:
                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        for key, values in logged.items():
            if values:
                self.logger.record(f"train/{key}", np.mean(values))

    def _step_ent_coef(
        self, log_prob: torch.Tensor, logged: dict[str, list[float]]
    ) -> torch.Tensor:
        """α for this update, and SB3's step of its tuning (``ent_coef="auto"``)."""
        if self.ent_coef_optimizer is None or self.log_ent_coef is None:
            ent_coef = self.ent_coef_tensor
        else:
            ent_coef = torch.exp(self.log_ent_coef.detach())
            loss = -(self.log_ent_coef * (log_prob + float(self.target_entropy)).detach()).mean()
            self._step(self.ent_coef_optimizer, loss, logged.setdefault("ent_coef_loss", []))
        logged["ent_coef"].append(ent_coef.item())
        return ent_coef

    @staticmethod
    def _step(optimizer: torch.optim.Optimizer, loss: torch.Tensor, losses: list[float]) -> None:
        losses.append(loss.item())
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()


class PipelinedSAC(ResidualSAC):
    """SAC whose round of gradient updates after an episode runs in a learner process of its
    own while the next episode is played here.

    The learner maps the replay buffer, moved into shared memory, and holds the networks and
    optimizers while it works; when the round ends they come back and replace this side's.
    So the next episode is played by the actor as it stood when the round began (one round
    behind, as in actor-learner set-ups), and its transitions join the buffer when the round
    ends: a round samples only episodes that were complete when it began. Everything that
    reads the learner's state (saving the model or the buffer, the next round) first waits for
    the round in flight. A process, not a thread: beside the simulator's Python, a learner
    thread ran at two thirds of its speed for want of the GIL.
    """

    def _setup_model(self) -> None:
        super()._setup_model()
        self._conn: Connection | None = None
        self._in_flight = False
        self._pending = _Pending()

    def train(self, gradient_steps: int, batch_size: int) -> None:
        """Start a round of ``gradient_steps`` updates and return; the next episode plays."""
        self.finish_round()
        conn = self._conn if self._conn is not None else self._start_learner()
        buf = dict_buffer(self)
        conn.send((buf.pos, buf.full, gradient_steps, batch_size, self._current_progress_remaining))
        self._in_flight = True

    def _start_learner(self) -> Connection:
        """Start the learner process on the buffer moved to shared memory; its connection."""
        path, layout = share_buffer(dict_buffer(self))
        zipped = io.BytesIO()
        super().save(zipped)
        ctx = mp.get_context("spawn")
        conn, child = ctx.Pipe()
        self._conn = conn
        seed = (self.seed or 0) + self._n_updates
        shift = getattr(self.replay_buffer, "image_shift", 0)
        args = (child, zipped.getvalue(), shift, path, layout, seed)
        self._learner = ctx.Process(target=_learner, args=args, daemon=True)
        self._learner.start()
        child.close()
        try:
            if conn.recv() != "ready":
                raise RuntimeError("the learner process did not start")
        finally:
            os.unlink(path)  # both sides have it mapped; nothing to leave behind
        return conn

    def finish_round(self) -> None:
        """Wait for the round in flight, if any, and take the learner's networks; then the
        played transitions join the buffer."""
        if self._in_flight:
            self._in_flight = False
            assert self._conn is not None, "a round in flight has its learner"
            status, result = self._conn.recv()
            if status != "ok":
                raise RuntimeError(f"a round of SAC updates failed in the learner:\n{result}")
            result = torch.load(io.BytesIO(result), weights_only=False)
            self.set_parameters(result["parameters"], exact_match=True)
            if result["log_ent_coef"] is not None:
                assert self.log_ent_coef is not None, "the learner tunes the α this side has"
                with torch.no_grad():
                    self.log_ent_coef.copy_(result["log_ent_coef"])
            self._n_updates = result["n_updates"]
            for key, value in result["logged"].items():
                self.logger.record(key, value)
        self._pending.flush(dict_buffer(self))

    def stop_learner(self) -> None:
        """End the learner process (after the last round; a later round starts a new one)."""
        self.finish_round()
        if self._conn is not None:
            self._conn.send(None)
            self._learner.join()
            self._conn.close()
            self._conn = None

    def _store_transition(self, replay_buffer: ReplayBuffer, *args: Any) -> None:
        # _Pending has the one method SB3 calls on it (add), duck-typed:
        target = cast(ReplayBuffer, self._pending) if self._in_flight else replay_buffer
        super()._store_transition(target, *args)

    def save(self, *args, **kwargs) -> None:
        self.finish_round()
        super().save(*args, **kwargs)

    def save_replay_buffer(self, path) -> None:
        self.finish_round()
        super().save_replay_buffer(path)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_conn", "_in_flight", "_pending", "_learner"]
