"""Small environments for the tests."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class BoundsEnv(gym.Env[np.ndarray, np.ndarray]):
    """A short episodic task with any ``Box`` action bounds; reward is minus the distance to a target action.

    :param low: Lower action bounds
    :param high: Upper action bounds
    :param obs_scale: Scale of the observations (large values test numerical robustness)
    """

    def __init__(self, low: list[float], high: list[float], obs_scale: float = 1.0, episode_length: int = 20) -> None:
        self.action_space = spaces.Box(np.array(low, np.float32), np.array(high, np.float32))
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(3,), dtype=np.float32)
        self.obs_scale = obs_scale
        self.episode_length = episode_length
        self._t = 0

    def _obs(self) -> np.ndarray:
        return (self.np_random.standard_normal(3) * self.obs_scale).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self._t = 0
        return self._obs(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        assert self.action_space.contains(np.asarray(action, np.float32)), action
        self._t += 1
        target = (self.action_space.low + self.action_space.high) / 2
        reward = -float(np.abs(np.asarray(action) - target).sum())
        return self._obs(), reward, False, self._t >= self.episode_length, {}
