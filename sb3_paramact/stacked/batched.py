"""The parts of SB3's per-model collection code that the engine does for all seeds at once, with SB3's numbers.

:func:`batched_collection` says whether a group's models qualify; where they do, the engine draws each seed's
warm-up action from its action space's own generator in one call (:func:`warmup_sampler`, checked once against
``Box.sample``), scales every seed's action in one numpy operation (:func:`scaled_actions`: SB3's and the heads'
scalings are elementwise), and writes each transition straight into its replay buffer's rows
(:func:`store_transition`: what ``_store_transition`` and ``ReplayBuffer.add`` write). What draws from the global
streams (the exploration noise), the environment step and the callbacks stay per seed, in that seed's streams.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy

from sb3_paramact.heads.policy import HeadPolicyMixin

#: The scalings whose arithmetic is elementwise: one call over the seeds' stacked actions gives each seed's numbers.
_SCALINGS: frozenset[Any] = frozenset({BasePolicy.scale_action})
_UNSCALINGS: frozenset[Any] = frozenset({BasePolicy.unscale_action, HeadPolicyMixin.unscale_action})

#: Draws from a ``Box``'s own generator that :func:`warmup_sampler` compares with ``Box.sample`` before using it.
_PROBE_DRAWS = 3

Sampler = Callable[[], np.ndarray]


def _box_draw(space: spaces.Box) -> np.ndarray:
    """One draw of a bounded float ``Box`` from its own generator: the one ``uniform`` call ``Box.sample`` makes."""
    return _box_drawer(space)()


def _box_drawer(space: spaces.Box) -> Sampler:
    """:func:`_box_draw` of ``space`` with its flattened bounds, shape and dtype looked up once (the generator
    each time: ``space.seed`` replaces it)."""
    low, high, shape, dtype = space.low.reshape(-1), space.high.reshape(-1), space.shape, space.dtype
    size = low.shape

    def draw() -> np.ndarray:
        return space.np_random.uniform(low=low, high=high, size=size).reshape(shape).astype(dtype)

    return draw


def _same_draws(space: spaces.Box) -> bool:
    """Whether :func:`_box_draw` gives ``space.sample()``'s numbers and leaves its generator as ``sample`` does
    (checked on two copies of ``space``; ``space`` itself draws nothing)."""
    theirs, ours = copy.deepcopy(space), copy.deepcopy(space)
    for _ in range(_PROBE_DRAWS):
        expected, got = theirs.sample(), _box_draw(ours)
        if expected.dtype != got.dtype or expected.shape != got.shape or not np.array_equal(expected, got):
            return False
    return bool(theirs.np_random.bit_generator.state == ours.np_random.bit_generator.state)


def warmup_sampler(space: spaces.Space[Any]) -> Sampler:
    """``space.sample`` as the warm-up calls it, or an equal draw with less overhead for a bounded float ``Box``.

    :param space: A model's action space (its own generator draws; the global streams do not)
    """
    if (
        type(space) is spaces.Box
        and space.dtype is not None
        and space.dtype.kind == "f"
        and space.is_bounded("both")
        and _same_draws(space)
    ):
        return _box_drawer(space)
    return space.sample  # type: ignore[no-any-return]


def _alike_box(models: Sequence[OffPolicyAlgorithm]) -> bool:
    """Whether every model's action space is a ``Box`` with the first one's shape, dtype and bounds, exactly."""
    first = models[0].action_space
    if not isinstance(first, spaces.Box):
        return False
    for model in models:
        space = model.action_space
        if not isinstance(space, spaces.Box) or space.shape != first.shape or space.dtype != first.dtype:
            return False
        if not (np.array_equal(space.low, first.low) and np.array_equal(space.high, first.high)):
            return False
    return True


def _stores_plainly(model: OffPolicyAlgorithm) -> bool:
    """Whether ``_store_transition`` is SB3's own for ``model``, into SB3's ``ReplayBuffer`` of a ``Box``
    observation, with no ``VecNormalize`` and one environment: what :func:`store_transition` writes for."""
    return (
        type(model)._store_transition is OffPolicyAlgorithm._store_transition
        and type(model.replay_buffer) is ReplayBuffer
        and type(model.replay_buffer).add is ReplayBuffer.add
        and isinstance(model.observation_space, spaces.Box)
        and model._vec_normalize_env is None
        and model.n_envs == 1
    )


def batched_collection(models: Sequence[OffPolicyAlgorithm]) -> bool:
    """Whether the engine may scale, sample and store for ``models`` together: alike ``Box`` action spaces, SB3's
    or the heads' elementwise scalings, SB3's ``_sample_action``, and plain stores (:func:`_stores_plainly`)."""
    if not _alike_box(models):
        return False
    for model in models:
        policy = type(model.policy)
        if policy.scale_action not in _SCALINGS or policy.unscale_action not in _UNSCALINGS:
            return False
        if type(model)._sample_action is not OffPolicyAlgorithm._sample_action or not _stores_plainly(model):
            return False
    return True


def scaled_actions(model: OffPolicyAlgorithm, unscaled: np.ndarray) -> np.ndarray:
    """``model.policy.scale_action`` of every seed's action at once: ``(N, 1, *shape)`` in, the same out."""
    return model.policy.scale_action(unscaled)  # type: ignore[no-any-return]


def explored(model: OffPolicyAlgorithm, scaled: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rest of ``_sample_action`` for one seed's scaled action ``(1, *shape)``: its exploration noise (drawn
    here, in the seed's streams), clipped to [-1, 1], and unscaled; returns (action, buffer action) as SB3 does."""
    if model.action_noise is not None:
        scaled = (scaled + model.action_noise()).clip(-1, 1)  # np.clip's ufunc, without its wrapper
    return model.policy.unscale_action(scaled), scaled


def store_transition(
    model: OffPolicyAlgorithm,
    buffer_action: np.ndarray,
    new_obs: np.ndarray,
    rewards: np.ndarray,
    dones: np.ndarray,
    infos: list[dict[str, Any]],
) -> None:
    """What ``model._store_transition(...)`` writes, for a model that :func:`_stores_plainly`: the buffer's row at
    ``pos`` (the terminal observation as next observation where the episode ended, the time-outs where the buffer
    keeps them), ``pos`` and ``full`` moved on, ``_last_original_obs`` and ``_last_obs`` as SB3 leaves them."""
    buffer = model.replay_buffer
    assert isinstance(buffer, ReplayBuffer)
    pos, last = buffer.pos, model._last_obs
    model._last_original_obs = last
    buffer.observations[pos] = last  # type: ignore[assignment]
    next_obs = new_obs
    terminal = infos[0].get("terminal_observation") if dones[0] else None
    if terminal is not None:  # SB3 writes it into a copy of new_obs, in new_obs's dtype
        next_obs = new_obs.copy()
        next_obs[0] = terminal
    if buffer.optimize_memory_usage:
        buffer.observations[(pos + 1) % buffer.buffer_size] = next_obs
    else:
        buffer.next_observations[pos] = next_obs
    buffer.actions[pos] = buffer_action.reshape((buffer.n_envs, buffer.action_dim))
    buffer.rewards[pos] = rewards
    buffer.dones[pos] = dones
    if buffer.handle_timeout_termination:
        buffer.timeouts[pos] = [info.get("TimeLimit.truncated", False) for info in infos]
    buffer.pos = pos + 1
    if buffer.pos == buffer.buffer_size:
        buffer.full, buffer.pos = True, 0
    model._last_obs = new_obs
