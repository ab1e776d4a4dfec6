"""Every seed's replay batches and target noise for one stacked update, drawn as ``TD3.train`` draws them.

Each seed draws its batch indices from its own numpy stream and its target noise from its own torch stream, in
the order ``ReplayBuffer.sample`` and ``TD3.train`` draw them; the rows are then gathered straight into arrays
stacked over seeds, instead of one ``ReplayBufferSamples`` of five tensors per seed and step stacked afterwards.
A buffer whose samples SB3 would normalise (a ``VecNormalize`` environment) is sampled by SB3's own ``sample``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from stable_baselines3 import TD3
from stable_baselines3.common.buffers import ReplayBuffer

from sb3_paramact.stacked.streams import SeedStreams

Batch = dict[str, th.Tensor]

#: The fields of a stacked batch, each ``(N, batch_size, ...)``, and ``"noise"`` (the target noise).
FIELDS = ("observations", "actions", "next_observations", "dones", "rewards")


def replay_indices(buffer: ReplayBuffer, batch_size: int) -> np.ndarray:
    """The batch indices ``buffer.sample(batch_size)`` draws, from the global numpy stream.

    The same calls in the same order as SB3's ``ReplayBuffer.sample`` and ``_get_samples``, so that the stream
    is left as SB3 leaves it: its environment indices are drawn too, and dropped (the engine trains one
    environment per seed, ``check_models``, so they are all 0).
    """
    if buffer.optimize_memory_usage and buffer.full:  # SB3 skips the row at ``pos``: its next_obs is gone
        batch_inds = (np.random.randint(1, buffer.buffer_size, size=batch_size) + buffer.pos) % buffer.buffer_size
    else:
        upper_bound = buffer.buffer_size if buffer.full else buffer.pos
        batch_inds = np.random.randint(0, upper_bound, size=batch_size)
    np.random.randint(0, high=buffer.n_envs, size=(len(batch_inds),))
    return batch_inds


class _Rows:
    """Gathers seed after seed's rows into arrays stacked over ``(step, seed)``."""

    def __init__(self, buffers: Sequence[ReplayBuffer], steps: int, batch_size: int) -> None:
        first, n = buffers[0], len(buffers)
        self.obs = np.empty((steps, n, batch_size, *first.obs_shape), first.observations.dtype)
        self.next_obs = np.empty_like(self.obs)
        self.actions = np.empty((steps, n, batch_size, first.action_dim), first.actions.dtype)
        self.dones = np.empty((steps, n, batch_size), first.dones.dtype)
        self.timeouts = np.empty((steps, n, batch_size), first.timeouts.dtype)
        self.rewards = np.empty((steps, n, batch_size), first.rewards.dtype)

    def gather(self, buffer: ReplayBuffer, k: int, i: int, batch_inds: np.ndarray) -> None:
        """Step ``k``'s rows of seed ``i``: what ``_get_samples(batch_inds)`` returns (environment 0), before its
        normalisation."""
        np.take(buffer.observations[:, 0], batch_inds, axis=0, out=self.obs[k, i])
        if buffer.optimize_memory_usage:
            next_inds = (batch_inds + 1) % buffer.buffer_size
            np.take(buffer.observations[:, 0], next_inds, axis=0, out=self.next_obs[k, i])
        else:
            np.take(buffer.next_observations[:, 0], batch_inds, axis=0, out=self.next_obs[k, i])
        np.take(buffer.actions[:, 0], batch_inds, axis=0, out=self.actions[k, i])
        np.take(buffer.dones[:, 0], batch_inds, out=self.dones[k, i])
        np.take(buffer.timeouts[:, 0], batch_inds, out=self.timeouts[k, i])
        np.take(buffer.rewards[:, 0], batch_inds, out=self.rewards[k, i])

    def tensors(self) -> dict[str, th.Tensor]:
        """Each field as ``_get_samples`` makes it (dones that are not time-outs, rewards as a column)."""
        return {
            "observations": th.from_numpy(self.obs),
            "actions": th.from_numpy(self.actions),
            "next_observations": th.from_numpy(self.next_obs),
            "dones": th.from_numpy((self.dones * (1 - self.timeouts))[..., None]),
            "rewards": th.from_numpy(self.rewards[..., None]),
        }


def draw_batches(
    models: Sequence[TD3], seeds: Sequence[int], streams: SeedStreams, gradient_steps: int, batch_size: int
) -> list[Batch]:
    """Each gradient step's batch and target noise, stacked over the models, each drawn from its seed's streams.

    Within a seed numpy (the replay indices) and torch (the noise) draw from separate generators, so drawing a
    call's batches first and its noises next gives each generator the sequence ``TD3.train`` gives it.

    :param models: The models, in the stack's order
    :param seeds: Their indices in ``streams``
    :param streams: The seeds' random streams
    :param gradient_steps: Batches per model
    :param batch_size: Rows per batch
    """
    if any(model._vec_normalize_env is not None for model in models):
        return _sb3_batches(models, seeds, streams, gradient_steps, batch_size)
    buffers: list[ReplayBuffer] = [model.replay_buffer for model in models]  # type: ignore[misc]
    rows = _Rows(buffers, gradient_steps, batch_size)
    noise = th.empty_like(th.from_numpy(rows.actions))
    for j, (i, model, buffer) in enumerate(zip(seeds, models, buffers, strict=True)):
        with streams.active(i):
            for k in range(gradient_steps):
                rows.gather(buffer, k, j, replay_indices(buffer, batch_size))
            for k in range(gradient_steps):
                noise[k, j].normal_(0, model.target_policy_noise)
    fields = rows.tensors()
    return [{**{name: tensor[k] for name, tensor in fields.items()}, "noise": noise[k]} for k in range(gradient_steps)]


def _sb3_batches(
    models: Sequence[TD3], seeds: Sequence[int], streams: SeedStreams, gradient_steps: int, batch_size: int
) -> list[Batch]:
    """:func:`draw_batches` through SB3's own ``ReplayBuffer.sample`` (with its normalisation), seed by seed."""
    per_seed: list[list[Any]] = []
    noises: list[list[th.Tensor]] = []
    for i, model in zip(seeds, models, strict=True):
        with streams.active(i):
            assert model.replay_buffer is not None
            batches = [
                model.replay_buffer.sample(batch_size, env=model._vec_normalize_env) for _ in range(gradient_steps)
            ]
            noises.append([b.actions.clone().normal_(0, model.target_policy_noise) for b in batches])
        per_seed.append(batches)
    steps = []
    for k in range(gradient_steps):
        batch = [seed[k] for seed in per_seed]
        step = {field: th.stack([getattr(b, field) for b in batch]) for field in FIELDS}
        step["noise"] = th.stack([seed[k] for seed in noises])
        steps.append(step)
    return steps
