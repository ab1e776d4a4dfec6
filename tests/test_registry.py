"""The hyperparameter registry: the YAML files, the loader, and the model and callback builders."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import yaml
from stable_baselines3 import DDPG, TD3
from stable_baselines3.common.callbacks import ProgressBarCallback, StopTrainingOnMaxEpisodes
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise
from torch import nn

from sb3_paramact import ClassicTanhPolicy, ParamTanhPolicy
from sb3_paramact.caps import CAPSDDPG, CAPSTD3
from sb3_paramact.common.callbacks import ParamActivationCallback
from sb3_paramact.heads.options import HEAD_VARIANTS
from sb3_paramact.zoo.building import build_callbacks, build_model
from sb3_paramact.zoo.registry import hyperparams_dir, hyperparams_file, known_envs, load_hyperparams
from sb3_paramact.zoo.settings import KNOWN_ALGOS, parse_policy_kwargs

PAPER_ENVS = ["Pendulum-v1", "LunarLanderContinuous-v3", "BipedalWalker-v3"]
BUDGETS = {"Pendulum-v1": 20_000, "LunarLanderContinuous-v3": 300_000, "BipedalWalker-v3": 1_000_000}
ACTUATORS = {
    "Pendulum-v1": ["torque"],
    "LunarLanderContinuous-v3": ["main_engine", "lateral_engine"],
    "BipedalWalker-v3": ["hip1", "knee1", "hip2", "knee2"],
}
POLICIES = {"param": ParamTanhPolicy, "classic": ClassicTanhPolicy}
ALGOS = {"ddpg": DDPG, "td3": TD3, "caps_ddpg": CAPSDDPG, "caps_td3": CAPSTD3}
# The paper's settings are those of the deterministic algorithms; SAC/TQC's (rl-zoo3's) are in test_sac_policies.
PAPER_ALGOS = tuple(ALGOS)
TINY = {"policy_kwargs": {"net_arch": [8]}, "learning_starts": 16, "buffer_size": 500, "batch_size": 16}
CALLBACK = "sb3_paramact.callbacks.ParamActivationCallback"


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    th.set_num_threads(1)


def test_files_are_packaged_together() -> None:
    folder = hyperparams_dir()
    assert sorted(p.name for p in folder.glob("*.yml")) == [
        "caps_ddpg.yml",
        "caps_td3.yml",
        "crossq.yml",
        "ddpg.yml",
        "sac.yml",
        "td3.yml",
        "tqc.yml",
    ]
    for algo in KNOWN_ALGOS:
        assert hyperparams_file(algo) == folder / f"{algo}.yml"
        assert known_envs(algo) == PAPER_ENVS


@pytest.mark.parametrize("algo", PAPER_ALGOS)
def test_yaml_is_plain_and_exponents_are_floats(algo: str) -> None:
    text = hyperparams_file(algo).read_text(encoding="utf-8")
    raw = yaml.safe_load(text)  # raises on any python-object tag
    assert "!!python" not in text
    for env_id in PAPER_ENVS:
        entry = raw[env_id]
        # Plain ``1e6`` would be read as the string "1e6"; the files must say ``!!float 1e6``.
        assert not any(isinstance(value, str) and value[:1].isdigit() for value in entry.values()), entry
        assert isinstance(entry["buffer_size"], int)
        assert entry["n_timesteps"] == BUDGETS[env_id]


@pytest.mark.parametrize("algo", PAPER_ALGOS)
@pytest.mark.parametrize("env_id", PAPER_ENVS)
def test_paper_settings(algo: str, env_id: str) -> None:
    settings = load_hyperparams(algo, env_id)
    assert settings["policy"] == "ParamTanhPolicy"
    assert settings["n_timesteps"] == BUDGETS[env_id] and isinstance(settings["n_timesteps"], int)
    assert settings["learning_rate"] == pytest.approx(1e-3)
    assert settings["gamma"] == pytest.approx(0.99)
    assert settings["tau"] == pytest.approx(0.005)
    assert settings["buffer_size"] == 1_000_000
    assert (settings["noise_type"], settings["noise_std"]) == ("normal", 0.25)
    assert settings["policy_kwargs"] == {"net_arch": [400, 300], "optimizer_kwargs": {"betas": [0.9, 0.999]}}
    [callback] = settings["callback"]
    assert list(callback) == [CALLBACK]
    names = callback[CALLBACK]["actuator_names"]
    assert names == ACTUATORS[env_id]
    env = gym.make(env_id)
    assert env.action_space.shape == (len(names),)
    env.close()


@pytest.mark.parametrize("algo", KNOWN_ALGOS)
@pytest.mark.parametrize("env_id", PAPER_ENVS)
def test_variants_differ_only_in_policy(algo: str, env_id: str) -> None:
    param = load_hyperparams(algo, env_id, "param")
    classic = load_hyperparams(algo, env_id, "classic")
    assert (param.pop("policy"), classic.pop("policy")) == (HEAD_VARIANTS["param"], HEAD_VARIANTS["classic"])
    assert param == classic


def test_returns_a_fresh_copy() -> None:
    first = load_hyperparams("td3", "Pendulum-v1")
    first["policy_kwargs"]["net_arch"].append(7)
    first["callback"][0][CALLBACK]["actuator_names"][0] = "changed"
    first["gamma"] = 0.5
    second = load_hyperparams("td3", "Pendulum-v1")
    assert second["policy_kwargs"]["net_arch"] == [400, 300]
    assert second["callback"][0][CALLBACK]["actuator_names"] == ["torque"]
    assert second["gamma"] == pytest.approx(0.99)


def test_overrides_replace_values_as_zoo_params_do() -> None:
    overrides: dict[str, Any] = {
        "n_timesteps": 300,
        "learning_starts": 50,
        "policy_kwargs": "dict(net_arch=[8], activation_fn=nn.Tanh, k_init=2.0)",
        "train_freq": [1, "episode"],
        "noise_type": "ornstein-uhlenbeck",
    }
    settings = load_hyperparams("ddpg", "LunarLanderContinuous-v3", overrides=overrides)
    assert settings["n_timesteps"] == 300
    assert settings["learning_starts"] == 50
    assert settings["policy_kwargs"] == {"net_arch": [8], "activation_fn": nn.Tanh, "k_init": 2.0}
    assert settings["train_freq"] == [1, "episode"]
    assert settings["noise_type"] == "ornstein-uhlenbeck" and settings["noise_std"] == 0.25
    assert overrides["policy_kwargs"].startswith("dict(")  # the caller's dict is not modified
    assert load_hyperparams("td3", "Pendulum-v1", overrides={"policy_delay": 3})["policy_delay"] == 3
    assert load_hyperparams("ddpg", "Pendulum-v1", overrides={"noise_type": None})["noise_type"] is None


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ("ppo", "Pendulum-v1"),
            r"algo must be one of \('ddpg', 'td3', 'sac', 'tqc', 'crossq', 'caps_ddpg', 'caps_td3'\), got 'ppo'",
        ),
        (("ddpg", "Pendulum-v0"), r"env_id must be one of \['Pendulum-v1', 'LunarLanderContinuous-v3', 'Bipedal"),
        (("ddpg", "Pendulum-v1", "sigmoid"), r"variant must be one of \['classic', 'param'\], got 'sigmoid'"),
    ],
)
def test_unknown_algo_env_variant(args: tuple[str, ...], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        load_hyperparams(*args)


@pytest.mark.parametrize(
    ("algo", "overrides", "message"),
    [
        ("ddpg", {"learning_rat": 1e-3}, r"unknown override key\(s\) \['learning_rat'\] for ddpg; allowed: .*'gamma'"),
        ("ddpg", {"policy_delay": 2}, r"unknown override key\(s\) \['policy_delay'\] for ddpg"),
        ("td3", {"policy": "MlpPolicy"}, r"choose it with variant="),
        ("td3", {"seed": 1}, r"'seed' is not a setting of td3: pass seed to build_model"),
        ("td3", {"action_noise": None}, r"use noise_type and noise_std"),
        ("td3", {"gamma": 1.5}, r"gamma must be a number in \(0, 1\], got 1.5"),
        ("td3", {"tau": 0}, r"tau must be a number in \(0, 1\]"),
        ("td3", {"buffer_size": 2.5}, r"buffer_size must be an int >= 1, got 2.5"),
        ("td3", {"learning_starts": -1}, r"learning_starts must be an int >= 0"),
        ("td3", {"gradient_steps": 0}, r"gradient_steps must be an int >= 1 or -1"),
        ("td3", {"learning_rate": -1e-3}, r"learning_rate must be a positive number"),
        ("td3", {"train_freq": [1, "epoch"]}, r"train_freq must be a positive int or \[n, 'step' \| 'episode'\]"),
        ("td3", {"noise_type": "uniform"}, r"noise_type must be one of \('normal', 'ornstein-uhlenbeck'\)"),
        ("td3", {"noise_std": "big"}, r"needs noise_std, a number >= 0"),
        ("td3", {"n_timesteps": 10.5}, r"n_timesteps must be a positive whole number"),
        ("td3", {"callback": [{"a.B": 1}]}, r"callback must be a dotted class path or a list"),
        ("td3", {"policy_kwargs": {"net_arch": [8], "k_int": 1.0}}, r"policy_kwargs \['k_int'\] are not accepted"),
    ],
)
def test_bad_overrides(algo: str, overrides: dict[str, Any], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        load_hyperparams(algo, "Pendulum-v1", overrides=overrides)


def test_head_options_are_rejected_for_the_classic_variant() -> None:
    overrides = {"policy_kwargs": {"net_arch": [8], "k_init": 2.0}}
    assert load_hyperparams("td3", "Pendulum-v1", "param", overrides)["policy_kwargs"]["k_init"] == 2.0
    with pytest.raises(ValueError, match=r"policy_kwargs \['k_init'\] are not accepted by ClassicTanhPolicy"):
        load_hyperparams("td3", "Pendulum-v1", "classic", overrides)


def test_policy_kwargs_strings_are_parsed_not_evaluated(tmp_path: Path) -> None:
    parsed = parse_policy_kwargs("dict(net_arch=dict(pi=[64], qf=[64, 64]), activation_fn=nn.Tanh, k_range=(0.5, -2))")
    assert parsed == {"net_arch": {"pi": [64], "qf": [64, 64]}, "activation_fn": nn.Tanh, "k_range": (0.5, -2)}
    assert parse_policy_kwargs("{'optimizer_class': th.optim.AdamW}") == {"optimizer_class": th.optim.AdamW}
    marker = tmp_path / "ran"
    for text in (
        f"dict(x=__import__('pathlib').Path({str(marker)!r}).touch())",
        "dict(x=nn.__class__)",
        "dict(x=nn._reduction)",
        "dict(x=nn.functional.relu)",  # a function, not a class
        "dict(**other)",
    ):
        with pytest.raises(ValueError, match="is not allowed"):
            parse_policy_kwargs(text)
    assert not marker.exists()
    with pytest.raises(ValueError, match="must describe a mapping"):
        parse_policy_kwargs("[1, 2]")
    with pytest.raises(ValueError, match="not a valid expression"):
        parse_policy_kwargs("dict(net_arch=[8]")


@pytest.mark.parametrize("algo", PAPER_ALGOS)
@pytest.mark.parametrize("variant", sorted(HEAD_VARIANTS))
def test_build_model_applies_the_settings(algo: str, variant: str) -> None:
    settings = load_hyperparams(algo, "Pendulum-v1", variant, TINY)
    model = build_model(algo, "Pendulum-v1", settings, seed=0)
    assert type(model) is ALGOS[algo]
    assert type(model.policy) is POLICIES[variant]
    assert (model.gamma, model.tau, model.learning_rate) == (0.99, 0.005, 1e-3)
    assert (model.buffer_size, model.learning_starts, model.batch_size) == (500, 16, 16)
    assert model.policy.actor.optimizer.defaults["betas"] == (0.9, 0.999)
    assert model.policy.critic.optimizer.defaults["lr"] == pytest.approx(1e-3)
    assert isinstance(model.action_noise, NormalActionNoise)
    np.testing.assert_allclose(model.action_noise._sigma, [0.25])
    assert model.policy.actor.mu[0].out_features == 8
    model.learn(48)
    assert model.num_timesteps == 48


def test_build_model_sizes_the_noise_to_the_env() -> None:
    env = gym.make("LunarLanderContinuous-v3")
    settings = load_hyperparams(
        "td3", "LunarLanderContinuous-v3", "classic", {**TINY, "noise_type": "ornstein-uhlenbeck"}
    )
    model = build_model("td3", env, settings, seed=1)
    assert isinstance(model.action_noise, OrnsteinUhlenbeckActionNoise)
    assert model.action_noise._sigma.shape == (2,)
    assert model.policy_delay == 2  # TD3's own default is kept


def test_build_model_keys() -> None:
    settings = {"policy": "sb3_paramact.td3.policies.ParamTanhPolicy", "policy_kwargs": "dict(net_arch=[8])"}
    # Zoo-only keys are ignored; settings need no n_timesteps here.
    model = build_model("ddpg", "Pendulum-v1", {**settings, "n_envs": 1, "normalize": False, "callback": None})
    assert type(model.policy) is ParamTanhPolicy and model.action_noise is None
    schedule = build_model("ddpg", "Pendulum-v1", {**settings, "learning_rate": "lin_1e-3"}).lr_schedule
    assert schedule(1.0) == pytest.approx(1e-3) and schedule(0.5) == pytest.approx(5e-4)
    with pytest.raises(ValueError, match=r"unknown setting\(s\) \['policy_dely'\] for td3"):
        build_model("td3", "Pendulum-v1", {**settings, "policy_dely": 2})
    with pytest.raises(ValueError, match="must contain 'policy'"):
        build_model("td3", "Pendulum-v1", {"gamma": 0.9})
    with pytest.raises(ValueError, match=r"policy must be one of .*ParamTanhPolicy"):
        build_model("td3", "Pendulum-v1", {"policy": "ParamTanh"})


def test_build_callbacks_from_the_registry() -> None:
    [callback] = build_callbacks(load_hyperparams("ddpg", "BipedalWalker-v3"))
    assert isinstance(callback, ParamActivationCallback)
    assert callback.actuator_names == ["hip1", "knee1", "hip2", "knee2"]
    assert (callback.log_freq, callback.figure_freq) == (10_000, 100_000)


def test_build_callbacks_forms() -> None:
    assert build_callbacks({}) == [] and build_callbacks({"callback": None}) == []
    [single] = build_callbacks({"callback": "stable_baselines3.common.callbacks.ProgressBarCallback"})
    assert isinstance(single, ProgressBarCallback)
    entry = [
        {"stable_baselines3.common.callbacks.StopTrainingOnMaxEpisodes": {"max_episodes": 3}},
        "stable_baselines3.common.callbacks.ProgressBarCallback",
    ]
    stop, bar = build_callbacks({"callback": entry})
    assert isinstance(stop, StopTrainingOnMaxEpisodes) and stop.max_episodes == 3
    assert isinstance(bar, ProgressBarCallback)
    with pytest.raises(ValueError, match=r"callback 'sb3_paramact\.nothing\.Here' cannot be imported"):
        build_callbacks({"callback": "sb3_paramact.nothing.Here"})
    with pytest.raises(TypeError, match="is not a stable_baselines3 BaseCallback"):
        build_callbacks({"callback": "sb3_paramact.td3.policies.ParamTanhPolicy"})
    with pytest.raises(ValueError, match="callback must be a dotted class path"):
        build_callbacks({"callback": [{"a.B": {}, "c.D": {}}]})
