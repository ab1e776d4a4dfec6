"""The six policies with TD3 and DDPG: training, spaces, parameter counts, bounds and bad input."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import DDPG, TD3, HerReplayBuffer
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import BitFlippingEnv, FakeImageEnv, SimpleMultiObsEnv
from stable_baselines3.common.torch_layers import CombinedExtractor
from stable_baselines3.td3.policies import TD3Policy

import sb3_paramact
from sb3_paramact import ClassicTanhActor, ParamTanhActor, ParamTanhPolicy
from sb3_paramact.td3.policies import POLICY_ALIASES
from tests.envs import BoundsEnv

ALGOS = [TD3, DDPG]
MLP_POLICIES = ["ParamTanhPolicy", "ClassicTanhPolicy"]
TINY: dict[str, Any] = dict(learning_starts=32, batch_size=16, buffer_size=1_000, seed=0)


def lr(_: float) -> float:
    return 1e-3


def env_for(policy: str) -> gym.Env:
    if policy.startswith("Cnn"):
        return FakeImageEnv(screen_height=40, screen_width=40, n_channels=1, discrete=False)
    if policy.startswith("MultiInput"):
        return SimpleMultiObsEnv(random_start=True, discrete_actions=False)
    return gym.make("Pendulum-v1")


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("policy", sorted(POLICY_ALIASES))
def test_learn_each_policy(algo: type[TD3], policy: str) -> None:
    env = env_for(policy)
    net_arch = [8]
    model = algo(policy, env, policy_kwargs=dict(net_arch=net_arch), **TINY)
    model.learn(96)
    expected = ParamTanhActor if "Param" in policy else ClassicTanhActor
    assert isinstance(model.actor, expected) and isinstance(model.actor_target, expected)
    obs = env.observation_space.sample()
    action, _ = model.predict(obs, deterministic=True)
    # predict is the actor's [-1, 1] output mapped affinely to the bounds: the final clip removes only rounding
    with th.no_grad():
        squashed = model.actor(model.policy.obs_to_tensor(obs)[0]).numpy()[0]
    low, high = env.action_space.low, env.action_space.high
    np.testing.assert_allclose(action, low + (squashed + 1.0) * 0.5 * (high - low), atol=1e-5)


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("policy", MLP_POLICIES)
def test_vec_env_and_dict_net_arch(algo: type[TD3], policy: str) -> None:
    env = make_vec_env("Pendulum-v1", n_envs=2, seed=0)
    model = algo(policy, env, policy_kwargs=dict(net_arch=dict(pi=[8], qf=[12])), **TINY)
    model.learn(96)
    assert model.actor.mu[0].out_features == 8 and model.critic.qf0[0].out_features == 12
    actions, _ = model.predict(env.reset(), deterministic=True)
    assert actions.shape == (2, 1)


@pytest.mark.parametrize("policy", ["CnnParamTanhPolicy", "CnnClassicTanhPolicy"])
def test_shared_features_extractor(policy: str) -> None:
    model = TD3(policy, env_for(policy), policy_kwargs=dict(net_arch=[8], share_features_extractor=True), **TINY)
    assert model.critic.features_extractor is model.actor.features_extractor
    before = [p.detach().clone() for p in model.actor.features_extractor.parameters()]
    head = [p.detach().clone() for p in model.actor.head.parameters()]
    model.learn(64)
    assert model.critic.features_extractor is model.actor.features_extractor
    # Shared: only the critic's loss trains the extractor (SB3 keeps it out of the actor's optimizer).
    assert any(not th.equal(b, p) for b, p in zip(before, model.actor.features_extractor.parameters()))
    assert any(not th.equal(b, p) for b, p in zip(head, model.actor.head.parameters()))


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("policy", ["MultiInputParamTanhPolicy", "MultiInputClassicTanhPolicy"])
def test_her(algo: type[TD3], policy: str) -> None:
    env = BitFlippingEnv(n_bits=4, continuous=True, max_steps=8)
    model = algo(
        policy,
        env,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs=dict(n_sampled_goal=2, goal_selection_strategy="future"),
        policy_kwargs=dict(net_arch=[8]),
        **TINY,
    )
    before = [p.detach().clone() for p in model.actor.parameters()]
    model.learn(96)
    assert isinstance(model.replay_buffer, HerReplayBuffer)
    # Training ran on HER samples: the actor moved, and a sampled batch relabels goals ("future").
    assert any(not th.equal(b, p) for b, p in zip(before, model.actor.parameters()))
    batch = model.replay_buffer.sample(256)
    stored_goals = {tuple(g) for g in model.replay_buffer.observations["desired_goal"][: model.replay_buffer.pos, 0]}
    sampled_goals = [tuple(g) for g in batch.observations["desired_goal"].numpy().astype(np.float32)]
    assert any(goal not in stored_goals for goal in sampled_goals)


@pytest.mark.parametrize("n_actions", [1, 2, 4, 6])
@pytest.mark.parametrize("net_arch", [[], [8], [16, 8], dict(pi=[5, 7], qf=[9])])
def test_parameter_counts_match(n_actions: int, net_arch: Any) -> None:
    obs_space = spaces.Box(-1, 1, (5,), np.float32)
    act_space = spaces.Box(-1, 1, (n_actions,), np.float32)

    def count(policy_class: type[TD3Policy], **kwargs: Any) -> int:
        policy = policy_class(obs_space, act_space, lr, net_arch=net_arch, **kwargs)
        return sum(p.numel() for p in policy.actor.parameters())

    param = count(ParamTanhPolicy)
    classic = count(sb3_paramact.ClassicTanhPolicy)
    mlp = count(TD3Policy)
    assert param == classic == mlp + 2 * (n_actions * n_actions + n_actions)
    pi_arch = net_arch["pi"] if isinstance(net_arch, dict) else net_arch
    hidden = pi_arch[-1] if pi_arch else 5
    assert count(ParamTanhPolicy, branch_from="features") == mlp + 2 * (hidden * n_actions + n_actions)


def test_trunk_initialised_like_mlp_policy_and_head_starts_as_tanh() -> None:
    obs_space = spaces.Box(-1, 1, (4,), np.float32)
    act_space = spaces.Box(-1, 1, (3,), np.float32)
    th.manual_seed(7)
    mlp = TD3Policy(obs_space, act_space, lr, net_arch=[16, 16])
    th.manual_seed(7)
    param = ParamTanhPolicy(obs_space, act_space, lr, net_arch=[16, 16])
    trunk = param.actor.mu.state_dict()
    reference = mlp.actor.mu.state_dict()
    assert trunk.keys() == reference.keys()
    for key in trunk:
        assert th.equal(trunk[key], reference[key]), key
    obs = th.randn(32, 4)
    assert th.allclose(param.actor(obs), mlp.actor(obs), atol=1e-6)
    for key, value in param.actor_target.state_dict().items():
        assert th.equal(value, param.actor.state_dict()[key]), key


@pytest.mark.parametrize("branch_from", ["pre_action", "features"])
def test_activation_parameters(branch_from: str) -> None:
    model = TD3(
        "ParamTanhPolicy",
        "LunarLanderContinuous-v3",
        policy_kwargs=dict(net_arch=[8], k_range=(0.5, 5.0), k_init=2.0, branch_from=branch_from),
        **TINY,
    )
    model.learn(64)
    obs = th.as_tensor(np.stack([model.observation_space.sample() for _ in range(10)]))
    k, x0 = model.actor.activation_parameters(obs)
    assert k.shape == x0.shape == (10, 2)
    assert th.all(k >= 0.5) and th.all(k <= 5.0)
    assert model.actor.head.branch_features == (2 if branch_from == "pre_action" else 8)


def test_gradients_reach_trunk_and_both_branches() -> None:
    model = DDPG("ParamTanhPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8]), **TINY)
    obs = th.randn(16, 3)
    model.actor(obs).pow(2).sum().backward()
    named = dict(model.actor.named_parameters())
    for name in ("mu.0.weight", "mu.2.weight", "head.branches.weight"):
        grad = named[name].grad
        assert grad is not None and grad.abs().sum() > 0, name


@pytest.mark.parametrize("policy", MLP_POLICIES)
@pytest.mark.parametrize("squash", ["tanh", "sigmoid"])
def test_actions_inside_asymmetric_bounds(policy: str, squash: str) -> None:
    env = BoundsEnv(low=[0.0, -2.0], high=[1.0, 5.0], obs_scale=1e6)
    kwargs: dict[str, Any] = dict(net_arch=[8])
    if policy == "ParamTanhPolicy":
        kwargs["squash"] = squash
    model = DDPG(policy, env, policy_kwargs=kwargs, **TINY)
    model.learn(96)  # BoundsEnv.step asserts that every action (with noise) is inside the bounds
    with th.no_grad():
        for p in model.actor.parameters():
            p.mul_(50.0)
    obs = np.stack([env.observation_space.sample() * 0 + s for s in (1e6, -1e6, 0.0, 3.0)]).astype(np.float32)
    actions, _ = model.predict(obs, deterministic=True)
    assert np.isfinite(actions).all()
    assert np.all(actions >= env.action_space.low) and np.all(actions <= env.action_space.high)


def test_aliases_registered_idempotently() -> None:
    sb3_paramact.register_policies()
    sb3_paramact.register_policies()
    for name, cls in POLICY_ALIASES.items():
        assert TD3.policy_aliases[name] is cls
        assert DDPG.policy_aliases[name] is cls
    assert TD3.policy_aliases["MlpPolicy"] is TD3Policy


def test_same_seed_same_actions() -> None:
    def train() -> np.ndarray:
        model = TD3("ParamTanhPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8]), **TINY)
        model.learn(128)
        obs = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, -3.0]], np.float32)
        return model.predict(obs, deterministic=True)[0]

    np.testing.assert_array_equal(train(), train())


class TestBadInput:
    obs_space = spaces.Box(-1, 1, (3,), np.float32)

    @pytest.mark.parametrize("policy", sorted(POLICY_ALIASES))
    def test_non_box_action_space(self, policy: str) -> None:
        with pytest.raises(TypeError, match=r"action_space must be a gymnasium\.spaces\.Box"):
            POLICY_ALIASES[policy](self.obs_space, spaces.Discrete(3), lr)

    @pytest.mark.parametrize("policy", MLP_POLICIES)
    def test_infinite_bounds(self, policy: str) -> None:
        box = spaces.Box(-np.inf, np.inf, (2,), np.float32)
        with pytest.raises(ValueError, match="action_space must have finite bounds"):
            POLICY_ALIASES[policy](self.obs_space, box, lr)

    def test_algorithm_rejects_discrete_before_policy(self) -> None:
        # SB3 itself asserts on the action space before any policy is built.
        with pytest.raises(AssertionError, match="action spaces"):
            TD3("ParamTanhPolicy", "CartPole-v1")

    @pytest.mark.parametrize(
        ("kwargs", "error", "match"),
        [
            (dict(k_range=(0.0, 25.0)), ValueError, "k_range"),
            (dict(k_range=(0.1, 25.0), k_init=50.0), ValueError, "k_init"),
            (dict(k_range=(0.1, float("inf"))), ValueError, "finite"),
            (dict(k_range="wide"), TypeError, "k_range"),
            (dict(branch_from="hidden"), ValueError, r"branch_from must be one of \('pre_action', 'features'\)"),
            (dict(squash="relu"), ValueError, r"squash must be one of \('tanh', 'sigmoid'\)"),
            (dict(weight_norm="yes"), TypeError, "weight_norm"),
        ],
    )
    @pytest.mark.parametrize("algo", ALGOS)
    def test_bad_head_options(self, algo: type[TD3], kwargs: dict, error: type[Exception], match: str) -> None:
        with pytest.raises(error, match=match):
            algo("ParamTanhPolicy", "Pendulum-v1", policy_kwargs=kwargs)

    def test_classic_rejects_param_options(self) -> None:
        with pytest.raises(TypeError, match="k_range"):
            TD3("ClassicTanhPolicy", "Pendulum-v1", policy_kwargs=dict(k_range=(0.1, 25.0)))


def _all_algos() -> list[type]:
    from stable_baselines3 import SAC

    try:
        from sb3_contrib import TQC
    except ImportError:
        return [TD3, DDPG, SAC]
    return [TD3, DDPG, SAC, TQC]


@pytest.mark.parametrize("algo", _all_algos(), ids=lambda algo: algo.__name__)
@pytest.mark.parametrize(
    "policy", ["ParamTanhPolicy", "ClassicTanhPolicy", "CnnParamTanhPolicy", "CnnClassicTanhPolicy"]
)
def test_dict_observations_need_the_multi_input_form(algo: type, policy: str) -> None:
    """The Mlp and Cnn forms refuse a Dict space when built, with SB3's own hint, as SB3 does for MlpPolicy."""
    env = SimpleMultiObsEnv(random_start=True, discrete_actions=False)
    multi_input = "MultiInput" + policy.removeprefix("Cnn")
    message = rf"You must use `{multi_input}` when working with dict observation space, not \w+"
    with pytest.raises(ValueError, match=message):
        algo(policy, env, policy_kwargs=dict(net_arch=[8]), buffer_size=100)
    policy_class = algo.policy_aliases[policy]  # built directly, as policy.load does
    with pytest.raises(ValueError, match=message):
        policy_class(env.observation_space, env.action_space, lr)
    # The MultiInput form, and a form given a features extractor that takes a Dict, build.
    algo(multi_input, env, policy_kwargs=dict(net_arch=[8]), buffer_size=100)
    kwargs = dict(net_arch=[8], features_extractor_class=CombinedExtractor)
    algo(policy, env, policy_kwargs=kwargs, buffer_size=100).predict(env.reset()[0])
