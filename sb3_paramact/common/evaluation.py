"""The test protocol's evaluator: deterministic episodes, many at once, one batched forward per step.

Batching changes nothing in the results: each episode is fixed by its seed, and the forward pass runs in
float64 on a copy of the policy before the actions are rounded to float32. In float32, torch's CPU kernels
round differently for some batch sizes (seen here for batches of 1 and 3 at ``net_arch=[400, 300]``), so a
batched and a one-at-a-time evaluation could drift apart over a long episode; in float64 the difference is
far below float32's resolution, so both give the same float32 actions. They may differ from the model's
own float32 ``predict`` by one unit in the last place.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import BasePolicy

from sb3_paramact.common.sb3_compat import copy_without_samples, keep_float64_observations

EnvWrapper = Callable[[gym.Env], gym.Env]


@dataclass
class EpisodeResult:
    """One test episode.

    :param seed: Seed passed to ``env.reset``
    :param reward: Sum of the step rewards
    :param length: Number of steps
    :param actions: Actions sent to the environment, ``(length, n_actuators)``, in the env's units
    :param rewards: Step rewards, ``(length,)``
    """

    seed: int
    reward: float
    length: int
    actions: np.ndarray = field(repr=False)
    rewards: np.ndarray = field(repr=False)


class _Episode:
    """An episode in progress on one environment."""

    def __init__(self, seed: int) -> None:
        self.seed = seed
        self.actions: list[np.ndarray] = []
        self.rewards: list[float] = []

    def result(self) -> EpisodeResult:
        return EpisodeResult(
            seed=self.seed,
            reward=float(np.sum(self.rewards, dtype=np.float64)),
            length=len(self.rewards),
            actions=np.asarray(self.actions, dtype=np.float32),
            rewards=np.asarray(self.rewards, dtype=np.float64),
        )


def _stack(observations: list[Any]) -> Any:
    if isinstance(observations[0], dict):
        return {key: np.stack([obs[key] for obs in observations]) for key in observations[0]}
    return np.stack(observations)


class BatchedPolicy:
    """Deterministic actions for a batch of raw observations, computed in float64.

    :param policy: An SB3 policy (its weights are copied; the original is left untouched)
    """

    def __init__(self, policy: BasePolicy) -> None:
        self.policy = policy
        self.policy64 = copy_without_samples(policy).to(dtype=th.float64)
        self.policy64.set_training_mode(False)
        keep_float64_observations(self.policy64)
        assert isinstance(policy.action_space, spaces.Box)
        self.low, self.high = policy.action_space.low, policy.action_space.high

    def __call__(self, observation: Any) -> np.ndarray:
        """Actions in the env's units, clipped to the bounds, for a batch of observations."""
        obs_tensor, _ = self.policy.obs_to_tensor(observation)
        with th.no_grad():
            actions = self.policy64(obs_tensor, deterministic=True).to(th.float32).cpu().numpy()
        if self.policy.squash_output:
            actions = self.policy.unscale_action(actions)
        return np.clip(actions, self.low, self.high)


def evaluate_episodes(
    model: BaseAlgorithm | BasePolicy,
    env_id: str,
    seeds: Sequence[int],
    *,
    max_steps: int = 500,
    env_kwargs: dict[str, Any] | None = None,
    wrapper: EnvWrapper | None = None,
    n_envs: int | None = None,
) -> list[EpisodeResult]:
    """Run one deterministic episode per seed, up to ``n_envs`` at a time, and return them in seed order.

    :param model: A trained SB3 model (or its policy) with a ``Box`` action space
    :param env_id: Gymnasium id of the environment
    :param seeds: One ``reset`` seed per episode
    :param max_steps: Cap on each episode's length, on top of the env's own time limit
    :param env_kwargs: Keyword arguments for ``gym.make``
    :param wrapper: Applied to each new env (e.g. an actuator response)
    :param n_envs: How many episodes run side by side; default ``min(len(seeds), 16)``
    :return: One :class:`EpisodeResult` per seed
    """
    if max_steps <= 0:
        raise ValueError(f"max_steps must be a positive integer, got {max_steps!r}")
    if len(seeds) == 0:
        return []
    n_envs = min(len(seeds), 16) if n_envs is None else n_envs
    if n_envs <= 0:
        raise ValueError(f"n_envs must be a positive integer, got {n_envs!r}")
    policy = model.policy if isinstance(model, BaseAlgorithm) else model
    act = BatchedPolicy(policy)

    envs = [gym.make(env_id, **(env_kwargs or {})) for _ in range(min(n_envs, len(seeds)))]
    if wrapper is not None:
        envs = [wrapper(env) for env in envs]
    try:
        finished = _run_side_by_side(envs, act, list(seeds), max_steps)
    finally:
        for env in envs:
            env.close()
    return _in_seed_order(finished, list(seeds))


def _run_side_by_side(envs: list[gym.Env], act: BatchedPolicy, seeds: list[int], max_steps: int) -> list[EpisodeResult]:
    """One episode per seed on ``envs``, one batched action per step; each env takes the next seed when done."""
    pending = seeds[::-1]
    finished: list[EpisodeResult] = []
    running: dict[int, tuple[_Episode, Any]] = {}  # env index -> (episode, last observation)
    for index, env in enumerate(envs):
        seed = int(pending.pop())
        obs, _ = env.reset(seed=seed)
        running[index] = (_Episode(seed), obs)
    while running:
        indices = sorted(running)
        actions = act(_stack([running[i][1] for i in indices]))
        for index, action in zip(indices, actions):
            episode, _ = running[index]
            obs, reward, terminated, truncated, _ = envs[index].step(action)
            episode.actions.append(action)
            episode.rewards.append(float(reward))
            if not (terminated or truncated or len(episode.rewards) >= max_steps):
                running[index] = (episode, obs)
                continue
            finished.append(episode.result())
            if pending:
                seed = int(pending.pop())
                obs, _ = envs[index].reset(seed=seed)
                running[index] = (_Episode(seed), obs)
            else:
                del running[index]
    return finished


def _in_seed_order(results: list[EpisodeResult], seeds: list[int]) -> list[EpisodeResult]:
    """Order ``results`` as ``seeds`` (seeds may repeat: each occurrence takes the next result)."""
    buckets: dict[int, list[EpisodeResult]] = {}
    for result in results:
        buckets.setdefault(result.seed, []).append(result)
    return [buckets[int(seed)].pop(0) for seed in seeds]
