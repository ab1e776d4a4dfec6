"""CAPS regularisation (sb3_paramact.caps): the losses, TD3/DDPG equivalence at zero weights, gradients, save/load."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import DDPG, TD3
from stable_baselines3.common.buffers import ReplayBufferSamples

from sb3_paramact import POLICY_ALIASES
from sb3_paramact.caps import (
    CAPS_ALGOS,
    CAPS_DEFAULTS,
    CAPSDDPG,
    CAPSTD3,
    mean_action_distance,
    perturb_observations,
)
from sb3_paramact.zoo.building import build_model
from sb3_paramact.zoo.registry import hyperparams_file, known_envs, load_hyperparams
from sb3_paramact.zoo.settings import ALGO_CLASSES, CAPS_ALGO_OF, allowed_keys

PAIRS: list[tuple[type[CAPSTD3], type[TD3]]] = [(CAPSTD3, TD3), (CAPSDDPG, DDPG)]
TINY: dict[str, Any] = dict(policy_kwargs=dict(net_arch=[8]), learning_starts=64, batch_size=32, buffer_size=1000)
OBS = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, -3.0], [-0.7, 0.7, 8.0]], np.float32)
CAPS_KEYS = set(CAPS_DEFAULTS)


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    th.set_num_threads(1)


def linear_actor_model(**caps: float) -> CAPSTD3:
    """A CAPSTD3 on Pendulum whose actor is pi(s) = tanh(s_0) (no hidden layer, hand-set weights)."""
    model = CAPSTD3("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[]), seed=0, **caps)
    [linear, _] = model.actor.mu
    with th.no_grad():
        linear.weight.copy_(th.tensor([[1.0, 0.0, 0.0]]))
        linear.bias.zero_()
    return model


def test_mean_action_distance_known_case() -> None:
    actions = th.tensor([[0.0, 0.0], [1.0, 1.0]], requires_grad=True)
    other = th.tensor([[3.0, 4.0], [1.0, 1.0]])
    distance = mean_action_distance(actions, other)
    assert distance.item() == pytest.approx(2.5)  # (5 + 0) / 2
    distance.backward()
    assert actions.grad is not None
    # d/da ||a - b|| = (a - b) / ||a - b|| / batch; a zero difference gives 0, not NaN
    np.testing.assert_allclose(actions.grad.numpy(), [[-0.3, -0.4], [0.0, 0.0]], atol=1e-7)
    with pytest.raises(ValueError, match="same shape"):
        mean_action_distance(actions, other[:1])


def test_caps_losses_known_case() -> None:
    model = linear_actor_model(caps_temporal_weight=1.0, caps_spatial_weight=1.0, caps_spatial_std=0.1)
    obs = th.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    next_obs = th.tensor([[1.0, 0.0, 0.0], [1.0, 5.0, 5.0]])  # only s_0 matters to pi
    th.manual_seed(3)
    temporal, spatial = model.caps_losses(obs, next_obs)
    assert temporal is not None and spatial is not None
    assert temporal.item() == pytest.approx(math.tanh(1.0) / 2, rel=1e-6)
    th.manual_seed(3)
    noise = 0.1 * th.randn(2, 3)  # the draw caps_losses made
    expected = (th.tanh(obs[:, 0]) - th.tanh(obs[:, 0] + noise[:, 0])).abs().mean()
    assert spatial.item() == pytest.approx(expected.item(), rel=1e-6)
    assert 0 < spatial.item() < 0.1  # |tanh(a) - tanh(a + e)| <= |e|
    zero_temporal = linear_actor_model(caps_temporal_weight=0.0, caps_spatial_weight=2.0)
    assert zero_temporal.caps_losses(obs, next_obs)[0] is None


def test_actor_loss_adds_the_weighted_terms() -> None:
    model = linear_actor_model(caps_temporal_weight=0.5, caps_spatial_weight=3.0, caps_spatial_std=0.2)
    obs, next_obs = th.tensor(OBS), th.tensor(OBS[::-1].copy())
    batch = ReplayBufferSamples(obs, th.zeros(3, 1), next_obs, th.zeros(3, 1), th.zeros(3, 1), None)
    logs: dict[str, list[float]] = {}
    th.manual_seed(5)
    loss = model._actor_loss(batch, logs)
    th.manual_seed(5)
    temporal, spatial = model.caps_losses(obs, next_obs)
    assert temporal is not None and spatial is not None
    q_term = -model.critic.q1_forward(obs, model.actor(obs)).mean()
    assert loss.item() == pytest.approx((q_term + 0.5 * temporal + 3.0 * spatial).item(), rel=1e-6)
    assert logs == {"train/caps_temporal": [temporal.item()], "train/caps_spatial": [spatial.item()]}


@pytest.mark.parametrize(("caps_class", "plain_class"), PAIRS)
@pytest.mark.parametrize("policy", ["MlpPolicy", "ParamTanhPolicy"])
def test_zero_weights_train_as_the_plain_algorithm(
    caps_class: type[CAPSTD3], plain_class: type[TD3], policy: str
) -> None:
    def trained(algo: type[TD3], **caps: float) -> TD3:
        model = algo(policy, "Pendulum-v1", seed=3, **TINY, **caps)
        return model.learn(200)

    plain = trained(plain_class)
    zero = trained(caps_class, caps_temporal_weight=0.0, caps_spatial_weight=0.0)
    smoothed = trained(caps_class, caps_temporal_weight=1.0, caps_spatial_weight=0.0)
    plain_state, zero_state, smoothed_state = (m.policy.state_dict() for m in (plain, zero, smoothed))
    assert list(plain_state) == list(zero_state)
    for key, value in plain_state.items():
        assert th.equal(zero_state[key], value), key
    assert not all(th.equal(smoothed_state[key], value) for key, value in plain_state.items())
    assert "train/caps_temporal" not in zero.logger.name_to_value
    assert smoothed.logger.name_to_value["train/caps_temporal"] > 0


@pytest.mark.parametrize("caps_class", [CAPSTD3, CAPSDDPG])
@pytest.mark.parametrize("policy", ["MlpPolicy", "ClassicTanhPolicy", "ParamTanhPolicy"])
def test_regulariser_gradients_reach_the_actor_only(caps_class: type[CAPSTD3], policy: str) -> None:
    model = caps_class(policy, "Pendulum-v1", seed=0, caps_spatial_std=0.5, **TINY)
    model.learn(80)
    batch = model.replay_buffer.sample(32)  # type: ignore[union-attr]
    networks = {name: getattr(model, name) for name in ("actor", "actor_target", "critic", "critic_target")}
    model.policy.zero_grad(set_to_none=True)
    temporal, spatial = model.caps_losses(batch.observations, batch.next_observations)
    assert temporal is not None and spatial is not None
    (temporal + spatial).backward()
    for name in ("actor_target", "critic", "critic_target"):
        assert all(p.grad is None for p in networks[name].parameters()), name
    actor_grads = [p.grad for p in model.actor.parameters()]
    assert all(g is not None for g in actor_grads)
    assert sum(float(g.abs().sum()) for g in actor_grads if g is not None) > 0

    # In the full actor loss, the critic's gradient is that of -Q alone: the regulariser adds nothing to it.
    def critic_grads(loss: th.Tensor) -> list[th.Tensor]:
        model.policy.zero_grad(set_to_none=True)
        loss.backward()
        return [p.grad.clone() for p in model.critic.parameters() if p.grad is not None]

    plain_loss = -model.critic.q1_forward(batch.observations, model.actor(batch.observations)).mean()
    full_loss = model._actor_loss(batch, {})
    for plain_grad, full_grad in zip(critic_grads(plain_loss), critic_grads(full_loss), strict=True):
        assert th.equal(plain_grad, full_grad)


def test_a_large_temporal_weight_smooths_the_policy() -> None:
    """Same seed, same budget: lambda_T = 20 lowers ``||pi(s_t) - pi(s_t+1)||`` on fixed Pendulum transitions.

    A greedy episode's mean |delta a| was tried first, but after a few hundred steps it depends too much on
    where the episode goes; the policy's own step-to-step change on a fixed set of transitions does not.
    """
    env = gym.make("Pendulum-v1")
    env.action_space.seed(0)
    obs, _ = env.reset(seed=7)
    observations, next_observations = [], []
    for _ in range(400):
        next_obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        observations.append(obs)
        next_observations.append(next_obs)
        obs = env.reset()[0] if terminated or truncated else next_obs
    states, next_states = th.tensor(np.array(observations)), th.tensor(np.array(next_observations))

    def policy_change(weight: float, seed: int) -> float:
        model = CAPSTD3(
            "MlpPolicy", "Pendulum-v1", seed=seed, caps_temporal_weight=weight, caps_spatial_weight=0.0, **TINY
        )
        model.learn(300)
        with th.no_grad():
            return mean_action_distance(model.actor(states), model.actor(next_states)).item()

    for seed in (0, 1):
        plain, smoothed = policy_change(0.0, seed), policy_change(20.0, seed)
        assert smoothed < 0.75 * plain, (seed, plain, smoothed)  # measured: 0.57 and 0.17 times plain


def test_perturb_observations_by_space() -> None:
    box = spaces.Box(-1, 1, (3,))
    image = spaces.Box(0, 255, (3, 4, 4), np.uint8)
    space = spaces.Dict({"state": box, "image": image, "mode": spaces.Discrete(3)})
    obs = {"state": th.zeros(400, 3), "image": th.full((400, 3, 4, 4), 7, dtype=th.uint8), "mode": th.ones(400, 1)}
    th.manual_seed(0)
    noisy = perturb_observations(obs, space, 0.5)
    assert isinstance(noisy, dict)
    assert th.equal(noisy["mode"], obs["mode"])  # not a Box: unchanged
    assert noisy["image"].dtype == th.float32 and not th.equal(noisy["image"], obs["image"].float())
    for key, value in (("state", 0.0), ("image", 7.0)):  # noise of std 0.5 around the value, in its units
        assert (noisy[key] - value).mean().abs() < 0.05 and 0.45 < (noisy[key] - value).std() < 0.55, key


def test_dict_observations_with_the_multi_input_head() -> None:
    env = gym.wrappers.TransformObservation(
        gym.make("Pendulum-v1"),
        lambda obs: {"angle": obs[:2], "speed": obs[2:]},
        spaces.Dict({"angle": spaces.Box(-1, 1, (2,)), "speed": spaces.Box(-8, 8, (1,))}),
    )
    model = CAPSTD3("MultiInputParamTanhPolicy", env, seed=0, **TINY)
    model.learn(100)
    assert model.logger.name_to_value["train/caps_spatial"] > 0
    assert model.logger.name_to_value["train/caps_temporal"] > 0


@pytest.mark.parametrize("caps_class", [CAPSTD3, CAPSDDPG])
def test_policy_aliases(caps_class: type[CAPSTD3]) -> None:
    names = {"MlpPolicy", "CnnPolicy", "MultiInputPolicy", *POLICY_ALIASES}
    assert len(names) == 9
    for name in names:
        assert caps_class.policy_aliases[name] is TD3.policy_aliases[name]
    model = caps_class("ClassicTanhPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8]))
    assert type(model.policy) is POLICY_ALIASES["ClassicTanhPolicy"]


def test_ddpg_keeps_ddpg_settings() -> None:
    model = CAPSDDPG("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8]))
    assert isinstance(model, DDPG) and isinstance(model, CAPSTD3)
    assert (model.policy_delay, model.target_noise_clip, len(model.critic.q_networks)) == (1, 0.0, 1)
    assert vars(model).keys() >= CAPS_KEYS
    assert {name: getattr(model, name) for name in CAPS_DEFAULTS} == CAPS_DEFAULTS


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        ({"caps_temporal_weight": -1.0}, ValueError, r"caps_temporal_weight must be a finite number >= 0, got -1.0"),
        ({"caps_spatial_weight": float("nan")}, ValueError, r"caps_spatial_weight must be a finite number >= 0"),
        ({"caps_spatial_std": 0.0}, ValueError, r"caps_spatial_std must be a finite number > 0, got 0.0"),
        ({"caps_spatial_weight": True}, TypeError, r"caps_spatial_weight must be a number, got True"),
        ({"caps_temporal_weight": "1"}, TypeError, r"caps_temporal_weight must be a number, got '1'"),
        ({"n_steps": 3}, ValueError, r"caps_temporal_weight > 0 needs consecutive observations.*n_steps=3"),
    ],
)
def test_bad_arguments(kwargs: dict[str, Any], error: type[Exception], message: str) -> None:
    with pytest.raises(error, match=message):
        CAPSTD3("MlpPolicy", "Pendulum-v1", **kwargs)


def test_n_step_returns_allowed_without_the_temporal_term() -> None:
    model = CAPSTD3("MlpPolicy", "Pendulum-v1", n_steps=3, caps_temporal_weight=0.0, **TINY)
    model.learn(80)
    assert "train/caps_spatial" in model.logger.name_to_value


FRESH = """
import json, sys
import numpy as np
from sb3_paramact.caps import {algo}
model = {algo}.load(sys.argv[1], device="cpu")
obs = np.array(json.loads(sys.argv[2]), np.float32)
caps = {{name: getattr(model, name) for name in ("caps_temporal_weight", "caps_spatial_weight", "caps_spatial_std")}}
out = dict(actions=model.predict(obs, deterministic=True)[0].tolist(), policy=type(model.policy).__name__, caps=caps)
print(json.dumps(out))
"""


@pytest.mark.parametrize("caps_class", [CAPSTD3, CAPSDDPG])
def test_save_load_fresh_process(tmp_path: Path, caps_class: type[CAPSTD3]) -> None:
    caps = {"caps_temporal_weight": 0.5, "caps_spatial_weight": 2.0, "caps_spatial_std": 0.1}
    model = caps_class("ParamTanhPolicy", "Pendulum-v1", seed=2, **TINY, **caps)
    model.learn(100)
    expected = model.predict(OBS, deterministic=True)[0]
    path = tmp_path / "caps.zip"
    model.save(path)

    loaded = caps_class.load(path, device="cpu")
    assert type(loaded) is caps_class
    assert {name: getattr(loaded, name) for name in caps} == caps
    for key, value in model.policy.state_dict().items():
        assert th.equal(loaded.policy.state_dict()[key], value), key
    loaded.set_env(gym.make("Pendulum-v1"))
    loaded.learn(40, reset_num_timesteps=False)  # goes on training with the loaded weights
    assert loaded.logger.name_to_value["train/caps_spatial"] > 0

    args = [sys.executable, "-c", FRESH.format(algo=caps_class.__name__), str(path), json.dumps(OBS.tolist())]
    result = subprocess.run(args, capture_output=True, text=True, check=True, timeout=120)
    fresh = json.loads(result.stdout.strip().splitlines()[-1])
    assert fresh["policy"] == "ParamTanhPolicy" and fresh["caps"] == caps
    np.testing.assert_array_equal(np.array(fresh["actions"], np.float32), expected)


# --- registry -------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("base_algo", "caps_algo"), sorted(CAPS_ALGO_OF.items()))
def test_registry_entries_are_the_base_ones_plus_caps(caps_algo: str, base_algo: str) -> None:
    assert issubclass(ALGO_CLASSES[caps_algo], ALGO_CLASSES[base_algo])
    assert CAPS_ALGOS[caps_algo] is ALGO_CLASSES[caps_algo]
    assert hyperparams_file(caps_algo).name == f"{caps_algo}.yml"
    assert known_envs(caps_algo) == known_envs(base_algo)
    assert allowed_keys(caps_algo) == allowed_keys(base_algo) | CAPS_KEYS
    for env_id in known_envs(base_algo):
        caps_settings = load_hyperparams(caps_algo, env_id)
        assert {key: caps_settings.pop(key) for key in CAPS_KEYS} == CAPS_DEFAULTS
        assert caps_settings == load_hyperparams(base_algo, env_id)


@pytest.mark.parametrize("caps_algo", sorted(CAPS_ALGOS))
def test_build_model_from_the_registry(caps_algo: str) -> None:
    overrides = {"learning_starts": 16, "buffer_size": 500, "policy_kwargs": {"net_arch": [8]}, "caps_spatial_std": 0.2}
    settings = load_hyperparams(caps_algo, "Pendulum-v1", "classic", overrides)
    model = build_model(caps_algo, "Pendulum-v1", settings, seed=0)
    assert type(model) is CAPS_ALGOS[caps_algo]
    assert type(model.policy) is POLICY_ALIASES["ClassicTanhPolicy"]
    assert (model.caps_temporal_weight, model.caps_spatial_weight, model.caps_spatial_std) == (1.0, 1.0, 0.2)


def test_registry_rejects_bad_caps_settings() -> None:
    with pytest.raises(ValueError, match=r"unknown override key\(s\) \['caps_spatial_std'\] for td3 \(CAPS settings"):
        load_hyperparams("td3", "Pendulum-v1", overrides={"caps_spatial_std": 0.1})
    with pytest.raises(ValueError, match=r"caps_spatial_std must be a finite number > 0, got -0.1"):
        load_hyperparams("caps_td3", "Pendulum-v1", overrides={"caps_spatial_std": -0.1})
    with pytest.raises(ValueError, match=r"unknown override key\(s\) \['caps_weight'\] for caps_ddpg; allowed"):
        load_hyperparams("caps_ddpg", "Pendulum-v1", overrides={"caps_weight": 1.0})
