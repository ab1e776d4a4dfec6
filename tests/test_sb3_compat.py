"""Each private SB3 member the package relies on still exists and behaves as the package expects."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.logger import HumanOutputFormat
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecTransposeImage

from sb3_paramact import ParamTanhPolicy
from sb3_paramact.common.sb3_compat import PRIVATE_MEMBERS, keep_float64_observations, require, stdout_key, wrap_env


class ImageEnv(gym.Env[np.ndarray, np.ndarray]):
    """Channels-last images, as SB3 transposes them."""

    observation_space = gym.spaces.Box(0, 255, shape=(36, 36, 3), dtype=np.uint8)
    action_space = gym.spaces.Box(-1, 1, shape=(1,), dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        return self.observation_space.sample(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        return self.observation_space.sample(), 0.0, False, True, {}


@pytest.mark.parametrize("name", sorted(PRIVATE_MEMBERS))
def test_every_private_member_is_there_with_the_expected_parameters(name: str) -> None:
    assert callable(require(name))


def test_a_changed_member_gets_an_error_that_names_it(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(HumanOutputFormat, "_truncate", lambda self, text, extra: text)
    with pytest.raises(RuntimeError, match=r"changed HumanOutputFormat\._truncate"):
        stdout_key("x")
    monkeypatch.delattr(HumanOutputFormat, "_truncate")
    with pytest.raises(RuntimeError, match=r"no longer has HumanOutputFormat\._truncate"):
        stdout_key("x")


def test_wrap_env_vectorises_and_transposes_images_like_sb3() -> None:
    vec = wrap_env(gym.make("Pendulum-v1"))
    assert isinstance(vec, DummyVecEnv) and vec.num_envs == 1
    image = wrap_env(ImageEnv())
    assert isinstance(image, VecTransposeImage) and isinstance(image, VecEnv)
    assert image.observation_space.shape[0] == 3  # channels first


def test_stdout_key_truncates_long_keys() -> None:
    assert stdout_key("short") == "short"
    long = "k" * 80
    assert len(stdout_key(long)) < len(long) and stdout_key(long).startswith("k")


def test_float64_observations_reach_the_features_extractor() -> None:
    env = gym.make("Pendulum-v1")
    policy = ParamTanhPolicy(env.observation_space, env.action_space, lambda _: 1e-3, net_arch=[8]).to(th.float64)
    seen: list[th.dtype] = []
    policy.actor.features_extractor.register_forward_hook(lambda m, i, o: seen.append(i[0].dtype))
    obs = th.tensor(np.array([[1.0, 0.0, 0.5]]), dtype=th.float64)
    with pytest.raises(RuntimeError):  # SB3's own path casts to float32, which float64 layers refuse
        policy.actor(obs)
    assert seen[-1] == th.float32
    keep_float64_observations(policy)
    assert policy.actor(obs).dtype == th.float64
    assert seen[-1] == th.float64
