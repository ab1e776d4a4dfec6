"""Every seed's replay batches and noise for one stacked update, drawn as ``TD3.train`` or ``SAC.train`` draws them.

Each seed draws its batch indices from its own numpy stream and its noise (TD3's target noise, SAC's actor
samples: :class:`NoiseDraws`) from its own torch stream, in the order ``ReplayBuffer.sample`` and ``train`` draw
them; the rows are then gathered straight into arrays stacked over seeds, instead of one ``ReplayBufferSamples``
of five tensors per seed and step stacked afterwards.
A buffer whose samples SB3 would normalise (a ``VecNormalize`` environment) is sampled by SB3's own ``sample``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th
from stable_baselines3 import TD3
from stable_baselines3.common.buffers import ReplayBuffer

from sb3_paramact.stacked.streams import SeedStreams

Batch = dict[str, th.Tensor]

#: The replay fields of a stacked batch, each ``(N, batch_size, ...)``; the noise fields come from :class:`NoiseDraws`.
FIELDS = ("observations", "actions", "next_observations", "dones", "rewards")


def replay_indices(buffer: ReplayBuffer, batch_size: int) -> np.ndarray:
    """The batch indices ``buffer.sample(batch_size)`` draws, from the global numpy stream.

    The same calls in the same order as SB3's ``ReplayBuffer.sample`` and ``_get_samples``, so that the stream
    is left as SB3 leaves it: its environment indices are drawn too, and dropped (the engine trains one
    environment per seed, ``check_settings``, so they are all 0).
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


@dataclass(frozen=True)
class NoiseDraws:
    """The Gaussian noise an algorithm's ``train`` draws from the torch stream per gradient step, in its order.

    :param fields: The batch fields the noise goes into, each ``(N, batch_size, n_actions)`` per step
    :param draw: ``draw(model, out, j, steps)`` fills ``out[field][k, j]`` for every step ``k`` with model ``j``'s
        noise, in the order its ``train`` draws it (run in that seed's streams)
    """

    fields: tuple[str, ...]
    draw: Callable[[Any, dict[str, th.Tensor], int, int], None]


def _td3_noise(model: TD3, out: dict[str, th.Tensor], j: int, steps: int) -> None:
    for k in range(steps):
        out["noise"][k, j].normal_(0, model.target_policy_noise)


#: TD3's target policy noise, ``"noise"``.
TD3_NOISE = NoiseDraws(("noise",), _td3_noise)


def draw_batches(
    models: Sequence[Any],
    seeds: Sequence[int],
    streams: SeedStreams,
    gradient_steps: int,
    batch_size: int,
    noise: NoiseDraws = TD3_NOISE,
) -> list[Batch]:
    """Each gradient step's batch and noise, stacked over the models, each drawn from its seed's streams.

    Within a seed numpy (the replay indices) and torch (the noise) draw from separate generators, so drawing a
    call's batches first and its noises next gives each generator the sequence ``train`` gives it.

    :param models: The models, in the stack's order
    :param seeds: Their indices in ``streams``
    :param streams: The seeds' random streams
    :param gradient_steps: Batches per model
    :param batch_size: Rows per batch
    :param noise: The noise that the models' ``train`` draws (TD3's target noise by default)
    """
    if any(model._vec_normalize_env is not None for model in models):
        return _sb3_batches(models, seeds, streams, gradient_steps, batch_size, noise)
    buffers: list[ReplayBuffer] = [model.replay_buffer for model in models]
    rows = _Rows(buffers, gradient_steps, batch_size)
    noises = {field: th.empty_like(th.from_numpy(rows.actions)) for field in noise.fields}
    for j, (i, model, buffer) in enumerate(zip(seeds, models, buffers, strict=True)):
        with streams.active(i):
            for k in range(gradient_steps):
                rows.gather(buffer, k, j, replay_indices(buffer, batch_size))
            noise.draw(model, noises, j, gradient_steps)
    fields = {**rows.tensors(), **noises}
    return [{name: tensor[k] for name, tensor in fields.items()} for k in range(gradient_steps)]


def _sb3_batches(
    models: Sequence[Any],
    seeds: Sequence[int],
    streams: SeedStreams,
    gradient_steps: int,
    batch_size: int,
    noise: NoiseDraws,
) -> list[Batch]:
    """:func:`draw_batches` through SB3's own ``ReplayBuffer.sample`` (with its normalisation), seed by seed."""
    per_seed: list[list[Any]] = []
    noises: dict[str, th.Tensor] = {}
    for j, (i, model) in enumerate(zip(seeds, models, strict=True)):
        with streams.active(i):
            assert model.replay_buffer is not None
            batches = [
                model.replay_buffer.sample(batch_size, env=model._vec_normalize_env) for _ in range(gradient_steps)
            ]
            if not noises:
                shape = (gradient_steps, len(models), *batches[0].actions.shape)
                noises = {field: th.empty(shape, dtype=batches[0].actions.dtype) for field in noise.fields}
            noise.draw(model, noises, j, gradient_steps)
        per_seed.append(batches)
    steps = []
    for k in range(gradient_steps):
        batch = [seed[k] for seed in per_seed]
        step = {field: th.stack([getattr(b, field) for b in batch]) for field in FIELDS}
        step.update({field: tensor[k] for field, tensor in noises.items()})
        steps.append(step)
    return steps
