"""Tests of head-only fine-tuning: what is frozen stays bit-identical, the head trains, optimizers match."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import pytest
import torch as th
from stable_baselines3 import DDPG, TD3
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

import sb3_paramact  # noqa: F401  (registers the policy names)
from sb3_paramact.finetune import (
    freeze_trunk,
    head_parameters,
    is_trunk_frozen,
    trainable_parameter_counts,
    trunk_parameters,
    unfreeze,
)

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
MODEL_LIST = [TD3, DDPG]
POLICIES = [
    ("ParamTanhPolicy", {}),
    ("ParamTanhPolicy", {"branch_from": "features"}),
    ("ClassicTanhPolicy", {}),
]


def make_model(algo: type[TD3], policy: str = "ParamTanhPolicy", **policy_kwargs: Any) -> TD3:
    return algo(
        policy,
        "Pendulum-v1",
        policy_kwargs={"net_arch": [8], **policy_kwargs},
        learning_starts=50,
        batch_size=32,
        seed=0,
        device="cpu",
    )


def snapshot(parameters: list[nn.Parameter]) -> list[th.Tensor]:
    return [p.detach().clone() for p in parameters]


def optimizer_parameter_ids(optimizer: th.optim.Optimizer) -> list[int]:
    return [id(p) for group in optimizer.param_groups for p in group["params"]]


@pytest.mark.parametrize("algo", MODEL_LIST)
@pytest.mark.parametrize(("policy", "policy_kwargs"), POLICIES)
def test_head_only_fine_tuning_changes_the_head_only(algo: type[TD3], policy: str, policy_kwargs: dict) -> None:
    model = make_model(algo, policy, **policy_kwargs)
    model.learn(100)  # the actor and its target now differ
    freeze_trunk(model)
    assert is_trunk_frozen(model)

    trainable = [p for p in model.actor.parameters() if p.requires_grad]
    assert [id(p) for p in trainable] == [id(p) for p in head_parameters(model.actor)]
    assert optimizer_parameter_ids(model.actor.optimizer) == [id(p) for p in trainable]
    # the target's trunk starts equal to the actor's
    for a, t in zip(trunk_parameters(model.actor), trunk_parameters(model.actor_target)):
        assert th.equal(a, t)
        assert not t.requires_grad

    trunk, head = snapshot(trunk_parameters(model.actor)), snapshot(head_parameters(model.actor))
    critic = snapshot(list(model.critic.parameters()))
    model.learn(150, reset_num_timesteps=False)

    for before, after in zip(trunk, trunk_parameters(model.actor)):
        assert th.equal(before, after), "a frozen trunk weight changed"
    assert any(not th.equal(b, a) for b, a in zip(head, head_parameters(model.actor))), "the head did not train"
    assert any(not th.equal(b, a) for b, a in zip(critic, model.critic.parameters())), "the critic did not train"
    # Polyak averaging of equal tensors only adds float32 rounding to the target's trunk
    for a, t in zip(trunk_parameters(model.actor), trunk_parameters(model.actor_target)):
        assert th.allclose(a, t, rtol=1e-4, atol=1e-6)


def test_parameter_counts_match_between_the_param_and_classic_heads() -> None:
    counts = {}
    for policy in ("ParamTanhPolicy", "ClassicTanhPolicy"):
        model = make_model(TD3, policy)
        total = trainable_parameter_counts(model)
        freeze_trunk(model)
        counts[policy] = trainable_parameter_counts(model)
        n = 1  # Pendulum has one actuator: two (n, n) layers with biases
        assert counts[policy]["actor_trainable"] == counts[policy]["actor_optimizer"] == 2 * (n * n + n)
        assert counts[policy]["actor_head"] == 2 * (n * n + n)
        assert counts[policy]["actor_frozen"] == total["actor_trainable"] - 2 * (n * n + n)
        assert counts[policy]["critic_trainable"] == counts[policy]["critic_optimizer"] == total["critic_trainable"]
        assert counts[policy]["critic_frozen"] == 0
    assert counts["ParamTanhPolicy"] == counts["ClassicTanhPolicy"]


def test_optimizer_keeps_state_and_settings_of_the_head() -> None:
    model = TD3(
        "ParamTanhPolicy",
        "Pendulum-v1",
        policy_kwargs={"net_arch": [8], "optimizer_kwargs": {"weight_decay": 1e-3}},
        learning_rate=3e-4,
        learning_starts=50,
        batch_size=32,
        seed=0,
    )
    model.learn(120)
    old = model.actor.optimizer
    moments = {id(p): old.state[p]["exp_avg"].clone() for p in head_parameters(model.actor)}
    freeze_trunk(model)
    new = model.actor.optimizer
    assert new is not old and isinstance(new, th.optim.Adam)
    assert new.param_groups[0]["lr"] == pytest.approx(3e-4)
    assert new.param_groups[0]["weight_decay"] == 1e-3
    for p in head_parameters(model.actor):
        assert th.equal(new.state[p]["exp_avg"], moments[id(p)])


@pytest.mark.parametrize("algo", MODEL_LIST)
def test_unfreeze_restores_full_training_and_save_load(algo: type[TD3], tmp_path: Path) -> None:
    model = make_model(algo)
    freeze_trunk(model)
    unfreeze(model)
    assert not is_trunk_frozen(model)
    assert optimizer_parameter_ids(model.actor.optimizer) == [id(p) for p in model.actor.parameters()]
    assert all(p.requires_grad for p in model.actor_target.parameters())
    trunk = snapshot(trunk_parameters(model.actor))
    model.learn(150)
    assert any(not th.equal(b, a) for b, a in zip(trunk, trunk_parameters(model.actor)))
    model.save(tmp_path / "model.zip")
    loaded = algo.load(tmp_path / "model.zip", device="cpu")
    for a, b in zip(model.actor.parameters(), loaded.actor.parameters()):
        assert th.equal(a, b)


def test_plain_sb3_actor_is_rejected() -> None:
    with pytest.raises(TypeError, match="ParamTanhPolicy or ClassicTanhPolicy"):
        freeze_trunk(make_model(TD3, "MlpPolicy"))
    with pytest.raises(TypeError, match="TD3 or DDPG"):
        freeze_trunk("model")  # type: ignore[arg-type]


class TinyExtractor(BaseFeaturesExtractor):
    """A features extractor with parameters, to see what sharing it with the critic means."""

    def __init__(self, observation_space: gym.Space, features_dim: int = 4) -> None:
        super().__init__(observation_space, features_dim)
        self.linear = nn.Linear(int(observation_space.shape[0]), features_dim)  # type: ignore[index]

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return th.relu(self.linear(observations))


def test_shared_features_extractor_must_be_frozen_explicitly() -> None:
    # the default FlattenExtractor has no parameters: sharing it changes nothing
    freeze_trunk(make_model(TD3, share_features_extractor=True))

    model = make_model(TD3, features_extractor_class=TinyExtractor, share_features_extractor=True)
    assert model.actor.features_extractor is model.critic.features_extractor
    with pytest.raises(ValueError, match="freeze_shared_extractor=True"):
        freeze_trunk(model)

    freeze_trunk(model, freeze_shared_extractor=True)
    extractor = list(model.critic.features_extractor.parameters())
    assert set(optimizer_parameter_ids(model.critic.optimizer)) == {
        id(p) for p in model.critic.parameters() if p.requires_grad
    }
    assert not set(optimizer_parameter_ids(model.critic.optimizer)) & {id(p) for p in extractor}
    before = snapshot(extractor)
    model.learn(120)
    for b, a in zip(before, extractor):
        assert th.equal(b, a)
    unfreeze(model)
    assert set(optimizer_parameter_ids(model.critic.optimizer)) == {id(p) for p in model.critic.parameters()}


def test_actuator_wear_example_runs(capsys: pytest.CaptureFixture[str]) -> None:
    spec = importlib.util.spec_from_file_location("actuator_wear", EXAMPLES / "actuator_wear.py")
    assert spec is not None and spec.loader is not None
    example = importlib.util.module_from_spec(spec)
    sys.modules["actuator_wear"] = example  # dataclasses look their module up
    spec.loader.exec_module(example)
    settings = example.Settings(train_steps=200, adapt_steps=100, net_arch=[8], replace_at_step=40, test_seeds=(1,))
    results = example.main(settings)
    assert set(results) == {"healthy", "replaced, no adaptation", "replaced, head-only fine-tuned"}
    output = capsys.readouterr().out
    assert "env step    40: gain 0.600" in output and "env step     0: gain 1.000" in output
    assert "trains 4 of" in output
