"""SAC, TQC and CrossQ with the stochastic ParamTanh and ClassicTanh actors: identity at init, density, training."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from sb3_contrib import TQC, CrossQ
from sb3_contrib.crossq.policies import Actor as CrossQActor
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.envs import FakeImageEnv, SimpleMultiObsEnv
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.torch_layers import CombinedExtractor
from stable_baselines3.sac.policies import Actor as SACActor
from stable_baselines3.sac.policies import SACPolicy
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from sb3_paramact.algorithms import policy_variant
from sb3_paramact.common.callbacks import ParamActivationCallback
from sb3_paramact.crossq.policies import CROSSQ_POLICY_ALIASES
from sb3_paramact.heads.freezing import freeze_trunk, is_trunk_frozen, trainable_parameter_counts, unfreeze
from sb3_paramact.heads.policy import has_param_head
from sb3_paramact.heads.stochastic import StochasticClassicHead, StochasticParamHead
from sb3_paramact.sac.policies import SAC_POLICY_ALIASES
from sb3_paramact.tqc.policies import TQC_POLICY_ALIASES
from sb3_paramact.zoo.building import build_model
from sb3_paramact.zoo.registry import load_hyperparams

ALGOS: list[type[OffPolicyAlgorithm]] = [SAC, TQC, CrossQ]
ALIASES = {SAC: SAC_POLICY_ALIASES, TQC: TQC_POLICY_ALIASES, CrossQ: CROSSQ_POLICY_ALIASES}
#: The SB3 actor each family's head actors extend (TQC's actor is the same network as SAC's: the package uses SAC's).
FAMILY_ACTOR = {SAC: SACActor, TQC: SACActor, CrossQ: CrossQActor}
TINY: dict[str, Any] = dict(learning_starts=64, batch_size=16, buffer_size=1_000, seed=0)
OBS = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, -3.0], [-0.7, 0.7, 8.0]], np.float32)


def lr(_: float) -> float:
    return 1e-3


def env_for(policy: str) -> gym.Env:
    if policy.startswith("Cnn"):
        return FakeImageEnv(screen_height=40, screen_width=40, n_channels=1, discrete=False)
    if policy.startswith("MultiInput"):
        return SimpleMultiObsEnv(random_start=True, discrete_actions=False)
    return gym.make("Pendulum-v1")


def perturb_head(actor: th.nn.Module, scale: float = 0.5, seed: int = 0) -> None:
    """Move the head's weights away from their initial values (k != 1, x0 != 0 from then on)."""
    generator = th.Generator().manual_seed(seed)
    with th.no_grad():
        for p in actor.head.parameters():  # type: ignore[union-attr,operator]
            p.add_(th.randn(p.shape, generator=generator) * scale)


# -- the policy at initialisation is SB3's ------------------------------------------------------------


def sb3_and_ours(algo: type[OffPolicyAlgorithm], k_range: tuple[float, float], use_sde: bool) -> tuple[Any, Any]:
    obs_space = spaces.Box(-5, 5, (4,), np.float32)
    act_space = spaces.Box(-1, 1, (3,), np.float32)
    kwargs: dict[str, Any] = dict(net_arch=[16, 16], use_sde=use_sde)
    th.manual_seed(7)
    reference = algo.policy_aliases["MlpPolicy"](obs_space, act_space, lr, **kwargs)
    th.manual_seed(7)
    ours = ALIASES[algo]["ParamTanhPolicy"](obs_space, act_space, lr, k_range=k_range, **kwargs)
    return reference.actor, ours.actor


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("use_sde", [False, True])
def test_at_init_the_actor_is_sb3s(algo: type[OffPolicyAlgorithm], use_sde: bool) -> None:
    # (0.5, 1.5): k_init = 1 is the sigmoid's midpoint, so k is exactly 1.0 in float32.
    reference, ours = sb3_and_ours(algo, k_range=(0.5, 1.5), use_sde=use_sde)
    for key, value in reference.state_dict().items():
        assert th.equal(ours.state_dict()[key], value), key  # same trunk, mu, log_std, same initialisation
    obs = th.randn(256, 4) * 2
    k, x0 = ours.activation_parameters(obs)
    assert th.all(k == 1.0) and th.all(x0 == 0.0)
    drawn = []
    for actor in (reference, ours):
        th.manual_seed(1)
        if use_sde:
            actor.reset_noise(256)  # one exploration matrix per row
        actions, log_prob = actor.action_log_prob(obs)
        drawn.append((actions, log_prob, None if use_sde else actor.action_dist.gaussian_actions))
    (expected, expected_log_prob, u), (actions, log_prob, our_u) = drawn
    assert th.equal(actions, expected)  # same noise, same actions, bit for bit
    assert th.equal(ours(obs, deterministic=True), reference(obs, deterministic=True))
    if use_sde:
        # SB3's gSDE inverts the saturated action (atanh of tanh(u)), so compare where it is not saturated.
        inside = (actions.abs() < 0.99).all(dim=1)
        th.testing.assert_close(log_prob[inside], expected_log_prob[inside], rtol=1e-4, atol=1e-3)
        return
    # Ours is exact; SB3's uses log(1 - a^2 + 1e-6): the difference is exactly that epsilon's, per actuator.
    assert u is not None and our_u is not None and th.equal(our_u, u)
    exact = th.log(1 - th.tanh(u.double()) ** 2)
    sb3_term = th.log(1 - expected**2 + 1e-6)  # SB3's correction, on its float32 actions as SB3 computes it
    epsilon_gap = (sb3_term.double() - exact).sum(dim=1)
    th.testing.assert_close((log_prob - expected_log_prob).double(), epsilon_gap, rtol=1e-3, atol=2e-4)


@pytest.mark.parametrize("algo", ALGOS)
def test_at_init_with_the_default_k_range(algo: type[OffPolicyAlgorithm]) -> None:
    """With the default (0.1, 25) the nearest float32 to k = 1 is 1 - 6e-8: actions agree to float32 rounding."""
    reference, ours = sb3_and_ours(algo, k_range=(0.1, 25.0), use_sde=False)
    obs = th.randn(256, 4) * 2
    th.manual_seed(1)
    expected, _ = reference.action_log_prob(obs)
    th.manual_seed(1)
    actions, _ = ours.action_log_prob(obs)
    th.testing.assert_close(actions, expected, rtol=0, atol=2.5e-7)


# -- parameters, gradients -----------------------------------------------------------------------------


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("n_actions", [1, 2, 4])
@pytest.mark.parametrize("net_arch", [[], [8], [16, 8]])
@pytest.mark.parametrize("use_sde", [False, True])
def test_parameter_counts_match(
    algo: type[OffPolicyAlgorithm], n_actions: int, net_arch: list[int], use_sde: bool
) -> None:
    obs_space = spaces.Box(-1, 1, (5,), np.float32)
    act_space = spaces.Box(-1, 1, (n_actions,), np.float32)

    def count(name: str, **kwargs: Any) -> int:
        policy = algo.policy_aliases[name](obs_space, act_space, lr, net_arch=net_arch, use_sde=use_sde, **kwargs)
        return sum(p.numel() for p in policy.actor.parameters())

    mlp = count("MlpPolicy")
    assert count("ParamTanhPolicy") == count("ClassicTanhPolicy") == mlp + 2 * (n_actions * n_actions + n_actions)
    hidden = net_arch[-1] if net_arch else 5
    assert count("ParamTanhPolicy", branch_from="features") == mlp + 2 * (hidden * n_actions + n_actions)


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("branch_from", ["pre_action", "features"])
@pytest.mark.parametrize("use_sde", [False, True])
def test_gradients_reach_mu_sigma_k_and_x0(algo: type[OffPolicyAlgorithm], branch_from: str, use_sde: bool) -> None:
    policy = ALIASES[algo]["ParamTanhPolicy"](
        spaces.Box(-1, 1, (3,), np.float32),
        spaces.Box(-1, 1, (2,), np.float32),
        lr,
        net_arch=[8],
        use_sde=use_sde,
        branch_from=branch_from,
    )
    actor = policy.actor
    actions, log_prob = actor.action_log_prob(th.randn(32, 3))
    (actions.sum() + log_prob.sum()).backward()  # the two terms of SAC's actor loss
    named = dict(actor.named_parameters())
    sigma = "log_std" if use_sde else "log_std.weight"
    # the first linear layer of the trunk (CrossQ's trunk starts with a normalisation layer)
    first_layer = next(n for n, m in actor.latent_pi.named_modules() if isinstance(m, th.nn.Linear))
    for name in (f"latent_pi.{first_layer}.weight", "mu.0.weight" if use_sde else "mu.weight", sigma):
        grad = named[name].grad
        assert grad is not None and grad.abs().sum() > 0, name
    grad = actor.head.branches.weight.grad
    assert grad is not None
    assert grad[:2].abs().sum() > 0 and grad[2:].abs().sum() > 0  # the k branch and the x0 branch


# -- density of the whole actor, with gSDE ------------------------------------------------------------


@pytest.mark.parametrize("squash", ["tanh", "sigmoid"])
def test_gsde_log_prob_is_the_density_of_the_samples(squash: str) -> None:
    policy = SAC_POLICY_ALIASES["ParamTanhPolicy"](
        spaces.Box(-1, 1, (3,), np.float32),
        spaces.Box(-1, 1, (1,), np.float32),
        lr,
        net_arch=[8],
        use_sde=True,
        log_std_init=0.0,
        squash=squash,
    )
    actor = policy.actor
    perturb_head(actor, scale=0.4)
    obs = th.tensor([[0.3, -0.8, 0.5]])
    k, x0 = actor.activation_parameters(obs)
    assert abs(k.item() - 1.0) > 0.05 and abs(x0.item()) > 0.05
    n = 2_000_000
    th.manual_seed(0)
    with th.no_grad():
        actor.reset_noise(n)  # one exploration matrix per sample: draws from the marginal density
        actions = actor(obs.expand(n, -1))
        n_bins, per_bin = 20, 200
        grid = (th.arange(n_bins * per_bin, dtype=th.float64) + 0.5) / (n_bins * per_bin) * 2 - 1
        mean, log_std, kwargs = actor.get_action_dist_params(obs.expand(len(grid), -1))
        actor.action_dist.proba_distribution(mean, log_std, **kwargs)
        mass = (actor.action_dist.log_prob(grid.float()[:, None]).double().exp() * 2 / len(grid)).view(n_bins, -1)
    expected = mass.sum(dim=1)
    assert expected.sum().item() == pytest.approx(1.0, abs=2e-3)
    index = ((actions[:, 0].double() + 1) / 2 * n_bins).long().clamp(0, n_bins - 1)
    observed = th.bincount(index, minlength=n_bins).double() / n
    heavy = expected > 0.02
    assert heavy.sum() >= 8
    assert (((observed - expected).abs() / expected)[heavy]).max().item() < 0.02
    assert (observed.cumsum(0) - expected.cumsum(0)).abs().max().item() < 3e-3


# -- training -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("policy", sorted(SAC_POLICY_ALIASES))
def test_learn_each_policy(algo: type[OffPolicyAlgorithm], policy: str) -> None:
    env = env_for(policy)
    if policy not in ALIASES[algo]:  # CrossQ's MultiInput forms: none (see test_crossq_refuses_dict_observations)
        with pytest.raises(ValueError, match=f"Policy {policy} unknown"):
            algo(policy, env)
        return
    model = algo(policy, env, policy_kwargs=dict(net_arch=[8]), **TINY)
    head = [p.detach().clone() for p in model.actor.head.parameters()]
    model.learn(200)
    expected = StochasticParamHead if "Param" in policy else StochasticClassicHead
    assert isinstance(model.actor, expected) and isinstance(model.actor, FAMILY_ACTOR[algo])
    assert type(model.policy) is ALIASES[algo][policy]
    assert any(not th.equal(a, b) for a, b in zip(head, model.actor.head.parameters()))  # the head learned
    assert model.ent_coef_optimizer is not None  # 'auto': the temperature learned on the exact log-prob
    assert 0 < th.exp(model.log_ent_coef.detach()).item() < 1.0  # type: ignore[union-attr]
    obs = env.observation_space.sample()
    action, _ = model.predict(obs, deterministic=True)
    # the deterministic action is the actor's [-1, 1] mode mapped affinely to the bounds (the clip: rounding only)
    with th.no_grad():
        squashed = model.actor(model.policy.obs_to_tensor(obs)[0], deterministic=True).numpy()[0]
    low, high = env.action_space.low, env.action_space.high
    np.testing.assert_allclose(action, low + (squashed + 1.0) * 0.5 * (high - low), atol=1e-5)


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("policy", ["ParamTanhPolicy", "ClassicTanhPolicy"])
def test_learn_with_gsde(algo: type[OffPolicyAlgorithm], policy: str) -> None:
    kwargs = dict(net_arch=[8], log_std_init=-2.0, use_expln=True)
    model = algo(policy, "Pendulum-v1", use_sde=True, sde_sample_freq=4, policy_kwargs=kwargs, **TINY)
    model.learn(200)
    assert model.actor.use_sde and model.actor.get_std().shape == (8, 1)
    actions, log_prob = model.actor.action_log_prob(th.as_tensor(OBS))
    assert th.isfinite(log_prob).all() and actions.abs().max() <= 1


@pytest.mark.parametrize("algo", ALGOS)
def test_sigmoid_and_features_branch_train(algo: type[OffPolicyAlgorithm]) -> None:
    kwargs = dict(net_arch=[8], squash="sigmoid", branch_from="features", weight_norm=True, k_range=(0.2, 5.0))
    model = algo("ParamTanhPolicy", "Pendulum-v1", policy_kwargs=kwargs, **TINY)
    model.learn(200)
    k, _ = model.actor.activation_parameters(th.as_tensor(OBS))
    assert th.all(k > 0.2) and th.all(k < 5.0) and model.actor.head.branch_features == 8


# -- saving -------------------------------------------------------------------------------------------

FRESH_MODEL = """
import json, sys
import numpy as np
from {module} import {algo}
model = {algo}.load(sys.argv[1], device="cpu")
obs = np.array(json.loads(sys.argv[2]), np.float32)
actor = model.actor
out = dict(actions=model.predict(obs, deterministic=True)[0].tolist(), policy=type(model.policy).__name__)
out["k_range"] = list(getattr(actor, "k_range", []))
out["squash"] = getattr(actor, "squash", None)
print(json.dumps(out))
"""
SAVE_CASES: list[tuple[str, dict[str, Any]]] = [
    ("ParamTanhPolicy", dict(net_arch=[8], k_range=(0.2, 10.0), k_init=2.0, squash="sigmoid", branch_from="features")),
    ("ClassicTanhPolicy", dict(net_arch=[8], weight_norm=True)),
]


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize(("policy", "kwargs"), SAVE_CASES)
def test_save_load_fresh_process(tmp_path: Path, algo: type[OffPolicyAlgorithm], policy: str, kwargs: dict) -> None:
    model = algo(policy, "Pendulum-v1", policy_kwargs=kwargs, **TINY)
    model.learn(80)
    perturb_head(model.actor)
    expected = model.predict(OBS, deterministic=True)[0]
    path = tmp_path / "model.zip"
    model.save(path)
    loaded = algo.load(path, device="cpu")
    np.testing.assert_array_equal(loaded.predict(OBS, deterministic=True)[0], expected)
    for key, value in model.policy.state_dict().items():
        assert th.equal(loaded.policy.state_dict()[key], value), key
    # No `import sb3_paramact` in the script: loading must import the policy's module by itself.
    script = FRESH_MODEL.format(module=algo.__module__.split(".")[0], algo=algo.__name__)
    result = subprocess.run(
        [sys.executable, "-c", script, str(path), json.dumps(OBS.tolist())], capture_output=True, text=True, check=True
    )
    fresh = json.loads(result.stdout.strip().splitlines()[-1])
    assert fresh["policy"] == ALIASES[algo][policy].__name__
    np.testing.assert_array_equal(np.array(fresh["actions"], np.float32), expected)
    if policy == "ParamTanhPolicy":
        assert (fresh["k_range"], fresh["squash"]) == ([0.2, 10.0], "sigmoid")


def test_policy_save_load(tmp_path: Path) -> None:
    model = SAC("ParamTanhPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8], k_init=3.0), **TINY)
    perturb_head(model.actor)
    model.policy.save(tmp_path / "policy.pth")
    loaded = SAC_POLICY_ALIASES["ParamTanhPolicy"].load(tmp_path / "policy.pth", device="cpu")
    assert loaded.actor.k_init == 3.0
    np.testing.assert_array_equal(loaded.predict(OBS, deterministic=True)[0], model.predict(OBS, deterministic=True)[0])


# -- integration: TensorBoard callback, head-only fine-tuning, registry, import without sb3-contrib -----


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("policy", ["ParamTanhPolicy", "ClassicTanhPolicy"])
def test_tensorboard_callback(tmp_path: Path, algo: type[OffPolicyAlgorithm], policy: str) -> None:
    model = algo(policy, "Pendulum-v1", policy_kwargs=dict(net_arch=[8]), tensorboard_log=str(tmp_path), **TINY)
    assert has_param_head(model.actor) == (policy == "ParamTanhPolicy")
    callback = ParamActivationCallback(log_freq=50, figure_freq=200, actuator_names=["torque"], max_episode_steps=20)
    model.learn(200, callback=callback)
    [log_dir] = tmp_path.glob(f"{algo.__name__}_*")
    accumulator = EventAccumulator(str(log_dir), size_guidance={"scalars": 0, "histograms": 0, "images": 0})
    accumulator.Reload()
    scalars = set(accumulator.Tags()["scalars"])
    assert "paramact/smoothness/caps_sm" in scalars
    if policy == "ClassicTanhPolicy":
        assert not [tag for tag in scalars if tag.startswith("paramact/k_")]
        return
    # log_freq=50 from the first non-empty buffer: records at 50, 100, 150, 200
    assert [event.step for event in accumulator.Scalars("paramact/k_mean/torque")] == [50, 100, 150, 200]
    assert 0.1 <= accumulator.Scalars("paramact/k_mean/torque")[-1].value <= 25.0
    assert "paramact/k/torque" in accumulator.Tags()["histograms"]
    assert "paramact/curves" in accumulator.Tags()["images"]


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("policy", ["ParamTanhPolicy", "ClassicTanhPolicy"])
def test_freeze_trunk(algo: type[OffPolicyAlgorithm], policy: str) -> None:
    model = algo(policy, "Pendulum-v1", policy_kwargs=dict(net_arch=[8]), **TINY)
    model.learn(100)
    freeze_trunk(model)
    assert is_trunk_frozen(model)
    head = {name for name, _ in model.actor.named_parameters() if name.startswith("head.")}
    frozen = {name: p.detach().clone() for name, p in model.actor.named_parameters() if name not in head}
    assert "log_std.weight" in frozen  # sigma is part of the trunk
    head_before = [p.detach().clone() for p in model.actor.head.parameters()]
    counts = trainable_parameter_counts(model)
    assert counts["actor_trainable"] == counts["actor_head"] == counts["actor_optimizer"] == 2 * (1 + 1)
    model.learn(100, reset_num_timesteps=False)
    for name, p in model.actor.named_parameters():
        if name in frozen:
            assert th.equal(p, frozen[name]), name
    assert any(not th.equal(a, b) for a, b in zip(head_before, model.actor.head.parameters()))
    unfreeze(model)
    assert not is_trunk_frozen(model)
    assert trainable_parameter_counts(model)["actor_optimizer"] == sum(p.numel() for p in model.actor.parameters())


@pytest.mark.parametrize("algo", ["sac", "tqc"])
def test_registry_entries(algo: str) -> None:
    settings = load_hyperparams(algo, "BipedalWalker-v3", "param")
    # rl-zoo3's tuned BipedalWalker entry: gSDE with expln, lr 7.3e-4, gamma 0.98.
    assert (settings["use_sde"], settings["ent_coef"], settings["gamma"], settings["train_freq"]) == (
        True,
        "auto",
        0.98,
        64,
    )
    assert settings["policy_kwargs"] == {"log_std_init": -3, "net_arch": [400, 300], "use_expln": True}
    lunar = load_hyperparams(algo, "LunarLanderContinuous-v3", "classic")
    assert (lunar["policy"], lunar["learning_rate"], lunar["n_timesteps"]) == (
        "ClassicTanhPolicy",
        "lin_7.3e-4",
        500_000,
    )
    tiny = dict(learning_starts=16, buffer_size=200, batch_size=16, policy_kwargs=dict(net_arch=[8], use_expln=True))
    model = build_model(algo, "BipedalWalker-v3", load_hyperparams(algo, "BipedalWalker-v3", "param", tiny), seed=0)
    assert type(model.policy) is ALIASES[{"sac": SAC, "tqc": TQC}[algo]]["ParamTanhPolicy"]
    assert model.use_sde and model.lr_schedule(1.0) == pytest.approx(7.3e-4)
    model.learn(80)


def test_crossq_frozen_trunk_keeps_its_normalisation_statistics() -> None:
    """CrossQ trains its actor's Batch Renorm layers in training mode: a frozen trunk must not move them."""
    model = CrossQ("ParamTanhPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8]), policy_delay=1, **TINY)
    model.learn(100)

    def trunk_state() -> dict[str, th.Tensor]:
        return {k: v.clone() for k, v in model.actor.state_dict().items() if not k.startswith("head.")}

    assert any(k.endswith("ra_mean") for k in trunk_state())
    before = trunk_state()
    model.learn(50, reset_num_timesteps=False)  # trainable: the running statistics move
    moved = trunk_state()
    assert not th.equal(moved["latent_pi.0.ra_mean"], before["latent_pi.0.ra_mean"])
    freeze_trunk(model)
    head = [p.detach().clone() for p in model.actor.head.parameters()]
    model.learn(100, reset_num_timesteps=False)
    for key, value in trunk_state().items():
        assert th.equal(value, moved[key]), key  # weights, running statistics and the step counter
    assert any(not th.equal(a, b) for a, b in zip(head, model.actor.head.parameters()))
    unfreeze(model)
    model.learn(50, reset_num_timesteps=False)
    assert not th.equal(trunk_state()["latent_pi.0.ra_mean"], moved["latent_pi.0.ra_mean"])


def test_crossq_registry_entries() -> None:
    settings = load_hyperparams("crossq", "Pendulum-v1", "param")
    # rl-zoo3's own crossq.yml Pendulum entry (policy_delay 2, net_arch [256, 256]); CrossQ's defaults otherwise.
    assert (settings["policy"], settings["policy_delay"], settings["n_timesteps"]) == ("ParamTanhPolicy", 2, 20_000)
    assert settings["policy_kwargs"] == {"net_arch": [256, 256]}
    walker = load_hyperparams("crossq", "BipedalWalker-v3", "classic")
    assert walker["policy_kwargs"] == {"net_arch": {"pi": [256, 256], "qf": [1024, 1024]}}
    tiny = dict(learning_starts=16, buffer_size=200, batch_size=16, policy_kwargs=dict(net_arch=[8]))
    model = build_model("crossq", "Pendulum-v1", load_hyperparams("crossq", "Pendulum-v1", "classic", tiny), seed=0)
    assert type(model.policy) is CROSSQ_POLICY_ALIASES["ClassicTanhPolicy"] and model.policy_delay == 2
    model.learn(80)


@pytest.mark.parametrize(
    ("override", "match"),
    [
        ({"ent_coef": "automatic"}, r"ent_coef must be a positive number, 'auto' or 'auto_<initial value>'"),
        ({"ent_coef": -0.1}, "ent_coef must be"),
        ({"use_sde": "yes"}, "use_sde must be true or false"),
        ({"policy_kwargs": {"k_int": 1.0}}, r"policy_kwargs \['k_int'\] are not accepted by ParamTanhSACPolicy"),
        ({"noise_type": "normal", "noise_std": -1}, "noise_std"),
    ],
)
def test_registry_rejects_bad_sac_settings(override: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        load_hyperparams("sac", "Pendulum-v1", overrides=override)


def test_import_without_sb3_contrib() -> None:
    script = (
        "import sys; sys.modules['sb3_contrib'] = None\n"
        "import sb3_paramact\n"
        "from stable_baselines3 import SAC\n"
        "from sb3_paramact.zoo.registry import KNOWN_ALGOS\n"
        "print(SAC.policy_aliases['ParamTanhPolicy'].__name__, ' '.join(KNOWN_ALGOS))\n"
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    assert result.stdout.split() == ["ParamTanhSACPolicy", "ddpg", "td3", "sac", "caps_ddpg", "caps_td3"]


# -- bad input ----------------------------------------------------------------------------------------


class TestBadInput:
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
    def test_bad_head_options(
        self, algo: type[OffPolicyAlgorithm], kwargs: dict, error: type[Exception], match: str
    ) -> None:
        with pytest.raises(error, match=match):
            algo("ParamTanhPolicy", "Pendulum-v1", policy_kwargs=kwargs)

    @pytest.mark.parametrize("algo", ALGOS)
    def test_classic_rejects_param_options(self, algo: type[OffPolicyAlgorithm]) -> None:
        with pytest.raises(TypeError, match="k_range"):
            algo("ClassicTanhPolicy", "Pendulum-v1", policy_kwargs=dict(k_range=(0.1, 25.0)))

    @pytest.mark.parametrize("policy", sorted(SAC_POLICY_ALIASES))
    def test_non_box_and_infinite_action_spaces(self, policy: str) -> None:
        obs_space = spaces.Box(-1, 1, (3,), np.float32)
        with pytest.raises(TypeError, match=r"action_space must be a gymnasium\.spaces\.Box"):
            SAC_POLICY_ALIASES[policy](obs_space, spaces.Discrete(3), lr)
        with pytest.raises(ValueError, match="action_space must have finite bounds"):
            SAC_POLICY_ALIASES[policy](obs_space, spaces.Box(-np.inf, np.inf, (2,), np.float32), lr)

    @pytest.mark.parametrize("policy", ["ParamTanhPolicy", "ClassicTanhPolicy"])
    def test_crossq_refuses_dict_observations(self, policy: str) -> None:
        env = SimpleMultiObsEnv(random_start=True, discrete_actions=False)
        kwargs = dict(features_extractor_class=CombinedExtractor)  # even with an extractor that reads a Dict
        with pytest.raises(ValueError, match="CrossQ cannot train on a Dict observation space"):
            CrossQ(policy, env, policy_kwargs=kwargs)

    def test_get_std_without_gsde(self) -> None:
        model = SAC("ParamTanhPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8]))
        with pytest.raises(RuntimeError, match="only available when using gSDE"):
            model.actor.get_std()
        with pytest.raises(RuntimeError, match="only available when using gSDE"):
            model.actor.reset_noise()


def test_aliases_registered_on_both() -> None:
    for algo in ALGOS:
        for name, cls in ALIASES[algo].items():
            assert algo.policy_aliases[name] is cls
        assert algo.policy_aliases["MlpPolicy"] is not None
    assert SAC.policy_aliases["MlpPolicy"] is SACPolicy


@pytest.mark.parametrize("algo", ALGOS)
def test_policy_variant(algo: type[OffPolicyAlgorithm]) -> None:
    for name, policy_class in ALIASES[algo].items():
        model = algo(name, env_for(name), policy_kwargs=dict(net_arch=[8]), buffer_size=100)
        assert policy_variant(model.policy) == ("param" if "Param" in name else "classic"), policy_class
    with pytest.raises(ValueError, match="neither a ParamTanhPolicy nor a ClassicTanhPolicy"):
        policy_variant(algo("MlpPolicy", "Pendulum-v1", buffer_size=100).policy)
    assert policy_variant(TD3("CnnParamTanhPolicy", env_for("Cnn"), buffer_size=100).policy) == "param"
