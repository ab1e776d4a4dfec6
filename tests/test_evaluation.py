"""The batched evaluator gives the same episodes as one at a time, and agrees with SB3's own loop."""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import DDPG, TD3
from stable_baselines3.common.envs import SimpleMultiObsEnv

from sb3_paramact.common.evaluation import evaluate_episodes
from sb3_paramact.common.wrappers import ActuatorResponseWrapper

SEEDS = [5, 6, 7, 8, 9, 5]


@pytest.fixture(scope="module")
def model() -> DDPG:
    model = DDPG("ParamTanhPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[400, 300]), learning_starts=50, seed=0)
    model.learn(150)
    return model


def test_batched_equals_one_at_a_time(model: DDPG) -> None:
    one = evaluate_episodes(model, "Pendulum-v1", SEEDS, n_envs=1)
    for n_envs in (2, 3, 6):  # 3 is a batch size where torch's float32 kernels round differently
        batched = evaluate_episodes(model, "Pendulum-v1", SEEDS, n_envs=n_envs)
        assert [r.seed for r in batched] == SEEDS
        for a, b in zip(one, batched):
            assert a.reward == b.reward and a.length == b.length
            np.testing.assert_array_equal(a.actions, b.actions)
            np.testing.assert_array_equal(a.rewards, b.rewards)
    # The same seed twice gives the same episode.
    assert one[0].reward == one[-1].reward


def test_agrees_with_sb3_predict_loop(model: DDPG) -> None:
    results = evaluate_episodes(model, "Pendulum-v1", SEEDS[:3], n_envs=3)
    env = gym.make("Pendulum-v1")
    for result in results:
        obs, _ = env.reset(seed=result.seed)
        total, done = 0.0, False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            done = terminated or truncated
        assert result.length == 200
        assert result.reward == pytest.approx(total, rel=1e-5)
        assert result.rewards.sum() == pytest.approx(result.reward)


def test_cap_wrapper_and_bounds(model: DDPG) -> None:
    capped = evaluate_episodes(model, "Pendulum-v1", [1, 2], max_steps=30)
    assert [r.length for r in capped] == [30, 30]
    weak = evaluate_episodes(model, "Pendulum-v1", [1], wrapper=lambda env: ActuatorResponseWrapper(env, gain=0.0))
    assert weak[0].actions.shape == (200, 1)
    assert np.all(np.abs(weak[0].actions) <= 2.0)
    # The wrapper must act: with gain 0 the pendulum receives no torque, whatever the policy commands.
    env = gym.make("Pendulum-v1")
    env.reset(seed=1)
    unpowered = sum(float(env.step(np.zeros(1, np.float32))[1]) for _ in range(200))
    assert weak[0].reward == pytest.approx(unpowered, rel=1e-6)
    plain = evaluate_episodes(model, "Pendulum-v1", [1])[0]
    assert np.abs(plain.actions).max() > 0.1 and plain.reward != pytest.approx(unpowered, rel=1e-3)


def test_dict_observations() -> None:
    env_kwargs = dict(random_start=False, discrete_actions=False)
    gym.register("SimpleMultiObsContinuous-v0", entry_point=lambda **kw: SimpleMultiObsEnv(**kw), max_episode_steps=20)
    model = TD3("MultiInputParamTanhPolicy", SimpleMultiObsEnv(**env_kwargs), policy_kwargs=dict(net_arch=[8]))
    results = evaluate_episodes(model, "SimpleMultiObsContinuous-v0", [0, 1, 2], env_kwargs=env_kwargs, n_envs=2)
    assert len(results) == 3 and all(r.length <= 20 for r in results)


def test_bad_arguments(model: DDPG) -> None:
    with pytest.raises(ValueError, match="max_steps must be a positive integer"):
        evaluate_episodes(model, "Pendulum-v1", [0], max_steps=0)
    with pytest.raises(ValueError, match="n_envs must be a positive integer"):
        evaluate_episodes(model, "Pendulum-v1", [0], n_envs=0)
    assert evaluate_episodes(model, "Pendulum-v1", []) == []


@pytest.mark.parametrize("policy", ["ParamTanhPolicy", "MlpPolicy"])
def test_right_after_a_training_step_that_kept_the_actor_graph(policy: str) -> None:
    """CrossQ's last call of a training step is the actor loss's sample, whose graph its distribution keeps."""
    from sb3_contrib import CrossQ

    model = CrossQ(policy, "Pendulum-v1", policy_kwargs=dict(net_arch=[8]), learning_starts=20, batch_size=16,
                   policy_delay=1, seed=0)  # fmt: skip
    model.learn(40)
    with pytest.raises(RuntimeError, match="graph leaves"):  # what a plain deep copy of the policy meets
        copy.deepcopy(model.policy)
    [result] = evaluate_episodes(model, "Pendulum-v1", [3], max_steps=20)
    env = gym.make("Pendulum-v1")
    obs, _ = env.reset(seed=3)
    for expected in result.actions:
        action, _ = model.predict(obs, deterministic=True)
        np.testing.assert_allclose(action, expected, atol=1e-5)
        obs, *_ = env.step(action)
