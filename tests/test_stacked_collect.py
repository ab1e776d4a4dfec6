"""Batched collection trains the numbers SB3's per-model collection code trains, bit for bit."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import DDPG, TD3
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

import sb3_paramact  # noqa: F401  (registers the policy names)
from sb3_paramact.stacked import StackedEngine
from sb3_paramact.stacked.batched import _box_draw, batched_collection, warmup_sampler

ALGOS = {"td3": TD3, "ddpg": DDPG}
BUFFER_FIELDS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def _make(algo: str, policy: str, env: str = "Pendulum-v1", **kwargs: Any) -> Any:
    def make(seed: int) -> Any:
        actions = gym.make(env).action_space.shape[0]  # type: ignore[index]
        settings: dict[str, Any] = {
            "learning_starts": 100,
            "batch_size": 32,
            "policy_kwargs": {"net_arch": [16, 16]},
            "action_noise": NormalActionNoise(np.zeros(actions), np.full(actions, 0.3)),
        }
        settings.update(kwargs)
        return ALGOS[algo](policy, env, seed=seed, **settings)

    return make


class _Locals(BaseCallback):
    """Keeps, at every step, the values of the locals a callback reads (copied)."""

    def __init__(self) -> None:
        super().__init__()
        self.seen: list[tuple[Any, ...]] = []

    def _on_step(self) -> bool:
        keys = ("actions", "buffer_actions", "new_obs", "rewards", "dones", "num_collected_steps")
        self.seen.append(tuple(np.array(self.locals[key]).tolist() for key in keys))
        return True


def _assert_same_training(a: Any, b: Any) -> None:
    """Every weight, optimizer moment, replay row, counter and last observation of two models, equal bit for bit."""
    for (name, x), y in zip(a.policy.state_dict().items(), b.policy.state_dict().values(), strict=True):
        assert th.equal(x, y), name
    for net in ("actor", "critic"):
        sa, sb = getattr(a, net).optimizer.state_dict()["state"], getattr(b, net).optimizer.state_dict()["state"]
        assert sa.keys() == sb.keys()
        for key in sa:
            for moment in sa[key]:
                assert th.equal(sa[key][moment], sb[key][moment]), (net, key, moment)
    for field in (f for f in BUFFER_FIELDS if hasattr(b.replay_buffer, f)):  # optimize_memory_usage: no next obs
        np.testing.assert_array_equal(getattr(a.replay_buffer, field), getattr(b.replay_buffer, field), field)
    assert (a.replay_buffer.pos, a.replay_buffer.full) == (b.replay_buffer.pos, b.replay_buffer.full)
    np.testing.assert_array_equal(a._last_obs, b._last_obs)
    np.testing.assert_array_equal(a._last_original_obs, b._last_original_obs)
    assert (a.num_timesteps, a._episode_num, a._n_updates) == (b.num_timesteps, b._episode_num, b._n_updates)
    assert [info["r"] for info in a.ep_info_buffer] == [info["r"] for info in b.ep_info_buffer]


CASES = [
    ("td3", "ParamTanhPolicy", {}),
    ("td3", "ClassicTanhPolicy", {}),
    ("td3", "MlpPolicy", {}),
    ("ddpg", "ParamTanhPolicy", {}),
    ("ddpg", "ClassicTanhPolicy", {}),
    ("ddpg", "MlpPolicy", {"train_freq": 3, "gradient_steps": 2}),
]


@pytest.mark.parametrize(("algo", "policy", "kwargs"), CASES, ids=lambda c: str(c))
def test_batched_collection_trains_the_same_numbers_bit_for_bit(algo: str, policy: str, kwargs: dict[str, Any]) -> None:
    steps, seeds = 700, [0, 1, 2]
    make = _make(algo, policy, **kwargs)
    fast, slow = (StackedEngine.build(make, seeds, batched_collection=flag) for flag in (True, False))
    seen_fast, seen_slow = [_Locals() for _ in seeds], [_Locals() for _ in seeds]
    fast.learn(steps, callbacks=seen_fast)
    slow.learn(steps, callbacks=seen_slow)
    assert fast._batched_steps is not None and slow._batched_steps is None  # the fast path ran, and only there
    for a, b, locals_a, locals_b in zip(fast.models, slow.models, seen_fast, seen_slow, strict=True):
        assert a.num_timesteps >= steps and a.replay_buffer.pos == a.num_timesteps  # whole rollouts of train_freq
        _assert_same_training(a, b)
        assert locals_a.seen == locals_b.seen


@pytest.mark.parametrize("optimize_memory", [False, True], ids=["next-obs-kept", "optimize_memory_usage"])
def test_terminations_and_a_stateful_noise_are_stored_as_sb3_stores_them(optimize_memory: bool) -> None:
    """LunarLander's episodes end by termination (a crash) with a terminal observation; Ornstein-Uhlenbeck noise
    keeps a state and is reset at each episode's end; the buffer wraps around, without time-outs."""
    noise = OrnsteinUhlenbeckActionNoise(np.zeros(2), np.full(2, 0.5))
    settings: dict[str, Any] = {"action_noise": noise, "buffer_size": 250, "optimize_memory_usage": optimize_memory}
    settings["replay_buffer_kwargs"] = {"handle_timeout_termination": False}
    make = _make("td3", "ParamTanhPolicy", "LunarLanderContinuous-v3", **settings)
    fast, slow = (StackedEngine.build(make, [4, 5], batched_collection=flag) for flag in (True, False))
    fast.learn(400)
    slow.learn(400)
    assert fast._batched_steps is not None
    for a, b in zip(fast.models, slow.models, strict=True):
        assert a._episode_num > 0 and a.replay_buffer.full
        _assert_same_training(a, b)
        np.testing.assert_array_equal(a.action_noise.noise_prev, b.action_noise.noise_prev)


def test_the_warm_up_rows_equal_sb3s_own_collect_rollouts() -> None:
    make = _make("ddpg", "ParamTanhPolicy")
    fast, sb3 = StackedEngine.build(make, [0, 1]), StackedEngine.build(make, [0, 1], batched_actions=False)
    fast.learn(100)
    sb3.learn(100)
    for a, b in zip(fast.models, sb3.models, strict=True):
        _assert_same_training(a, b)


def test_the_warm_up_sampler_draws_what_box_sample_draws() -> None:
    space = spaces.Box(
        low=np.array([-1.0, 0.0, -3.0], np.float32), high=np.array([2.0, 0.5, 3.0], np.float32), dtype=np.float32
    )
    theirs = spaces.Box(low=space.low, high=space.high, dtype=np.float32)
    space.seed(3)
    theirs.seed(3)
    sampler = warmup_sampler(space)
    assert getattr(sampler, "__self__", None) is not space  # the fast draw, not ``space.sample``
    for _ in range(5):
        got, expected = sampler(), theirs.sample()
        assert got.dtype == expected.dtype and np.array_equal(got, expected)
    unbounded = spaces.Box(low=-np.inf, high=np.inf, shape=(2,))
    assert warmup_sampler(unbounded) == unbounded.sample
    whole = spaces.Box(low=0, high=4, shape=(2,), dtype=np.int64)
    assert warmup_sampler(whole) == whole.sample
    assert _box_draw(space).shape == (3,)


def test_what_batched_collection_does_not_write_for_falls_back_to_sb3s_code() -> None:
    models = [_make("td3", "MlpPolicy")(s) for s in range(2)]
    assert batched_collection(models)
    normalized = TD3("MlpPolicy", VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")])), seed=0)
    assert not batched_collection([normalized])
    other_bounds = TD3("MlpPolicy", gym.make("Pendulum-v1", max_episode_steps=50), seed=1)
    other_bounds.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
    assert not batched_collection([models[0], other_bounds])


def test_sac_keeps_sb3s_per_model_collection() -> None:
    from stable_baselines3 import SAC

    engine = StackedEngine.build(lambda s: SAC("MlpPolicy", "Pendulum-v1", seed=s, learning_starts=20), [0, 1])
    engine.learn(30)
    assert engine._batched_steps is None and all(m.num_timesteps == 30 for m in engine.models)
