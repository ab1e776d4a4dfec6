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

import sb3_paramact  # registers the policy names
from sb3_paramact.heads.freezing import (
    freeze_head,
    freeze_trunk,
    frozen_part,
    head_parameters,
    is_head_frozen,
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


def adam_state(optimizer: th.optim.Optimizer, parameters: list[nn.Parameter]) -> list[list[float]]:
    """Adam's step count and moments of ``parameters``, as plain numbers to compare."""
    return [
        [float(v) for key in ("step", "exp_avg", "exp_avg_sq") for v in optimizer.state[p][key].reshape(-1)]
        for p in parameters
    ]


@pytest.mark.parametrize("algo", MODEL_LIST)
@pytest.mark.parametrize(("policy", "policy_kwargs"), POLICIES)
def test_head_only_fine_tuning_changes_the_head_only(algo: type[TD3], policy: str, policy_kwargs: dict) -> None:
    model = make_model(algo, policy, **policy_kwargs)
    model.learn(100)  # the actor and its target now differ
    freeze_trunk(model)
    assert is_trunk_frozen(model)

    trainable = [p for p in model.actor.parameters() if p.requires_grad]
    assert [id(p) for p in trainable] == [id(p) for p in head_parameters(model.actor)]
    # the optimizer keeps SB3's layout (so a saved file loads); a frozen parameter has no gradient to step on
    assert optimizer_parameter_ids(model.actor.optimizer) == [id(p) for p in model.actor.parameters()]
    assert all(p.grad is None for p in trunk_parameters(model.actor))
    # the target's trunk starts equal to the actor's
    for a, t in zip(trunk_parameters(model.actor), trunk_parameters(model.actor_target)):
        assert th.equal(a, t)
        assert not t.requires_grad

    trunk, head = snapshot(trunk_parameters(model.actor)), snapshot(head_parameters(model.actor))
    critic = snapshot(list(model.critic.parameters()))
    trunk_state = adam_state(model.actor.optimizer, trunk_parameters(model.actor))
    model.learn(150, reset_num_timesteps=False)

    for before, after in zip(trunk, trunk_parameters(model.actor)):
        assert th.equal(before, after), "a frozen trunk weight changed"
    assert adam_state(model.actor.optimizer, trunk_parameters(model.actor)) == trunk_state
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
    optimizer = model.actor.optimizer
    head_moments = adam_state(optimizer, head_parameters(model.actor))
    freeze_trunk(model)
    assert model.actor.optimizer is optimizer and isinstance(optimizer, th.optim.Adam)
    assert optimizer.param_groups[0]["lr"] == pytest.approx(3e-4)
    assert optimizer.param_groups[0]["weight_decay"] == 1e-3
    assert adam_state(optimizer, head_parameters(model.actor)) == head_moments
    # weight decay and momentum do not move a frozen weight either
    trunk, trunk_moments = snapshot(trunk_parameters(model.actor)), adam_state(optimizer, trunk_parameters(model.actor))
    model.learn(80, reset_num_timesteps=False)
    assert all(th.equal(b, a) for b, a in zip(trunk, trunk_parameters(model.actor)))
    assert adam_state(optimizer, trunk_parameters(model.actor)) == trunk_moments
    assert adam_state(optimizer, head_parameters(model.actor)) != head_moments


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
    with pytest.raises(TypeError, match="off-policy model"):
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

    critic_layout = optimizer_parameter_ids(model.critic.optimizer)
    freeze_trunk(model, freeze_shared_extractor=True)
    extractor = list(model.critic.features_extractor.parameters())
    assert not any(p.requires_grad for p in extractor)
    assert all(p.requires_grad for name, p in model.critic.named_parameters() if "features_extractor" not in name)
    assert optimizer_parameter_ids(model.critic.optimizer) == critic_layout
    before, critic = snapshot(extractor), snapshot([p for q in model.critic.q_networks for p in q.parameters()])
    model.learn(120)
    for b, a in zip(before, extractor):
        assert th.equal(b, a)
    assert any(not th.equal(b, a) for b, a in zip(critic, [p for q in model.critic.q_networks for p in q.parameters()]))
    unfreeze(model)
    assert all(p.requires_grad for p in model.critic.parameters())
    assert optimizer_parameter_ids(model.critic.optimizer) == critic_layout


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


DATA = Path(__file__).resolve().parent / "data"


@pytest.mark.parametrize("algo", MODEL_LIST)
@pytest.mark.parametrize("freeze", [freeze_trunk, freeze_head])
def test_a_model_saved_while_frozen_loads(algo: type[TD3], freeze: Any, tmp_path: Path) -> None:
    model = make_model(algo)
    model.learn(80)
    freeze(model)
    model.learn(40, reset_num_timesteps=False)
    model.save(tmp_path / "frozen.zip")
    loaded = algo.load(tmp_path / "frozen.zip", device="cpu")
    for a, b in zip(model.policy.state_dict().values(), loaded.policy.state_dict().values()):
        assert th.equal(a, b)
    for name in ("actor", "critic"):
        saved, restored = getattr(model, name).optimizer.state_dict(), getattr(loaded, name).optimizer.state_dict()
        assert saved["param_groups"] == restored["param_groups"]
        assert all(th.equal(saved["state"][i]["exp_avg"], restored["state"][i]["exp_avg"]) for i in saved["state"])
    # the flags are not in the file: the loaded model trains everything until frozen again
    assert frozen_part(loaded) is None
    freeze(loaded)
    assert frozen_part(loaded) == frozen_part(model)


def test_the_committed_file_saved_while_frozen_loads() -> None:
    """``tests/data/td3_frozen_trunk.zip``: TD3, ParamTanhPolicy, net_arch=[8], saved while ``freeze_trunk`` was on."""
    model = TD3.load(DATA / "td3_frozen_trunk.zip", env=gym.make("Pendulum-v1"), device="cpu")
    assert isinstance(model.actor, sb3_paramact.ParamTanhActor) and model.num_timesteps == 160
    held = optimizer_parameter_ids(model.actor.optimizer)
    assert held == [id(p) for p in model.actor.parameters()]
    assert len(model.actor.optimizer.state) == len(held)  # Adam's state came back for every parameter
    freeze_trunk(model)
    trunk = snapshot(trunk_parameters(model.actor))
    model.learn(60, reset_num_timesteps=False)
    assert all(th.equal(b, a) for b, a in zip(trunk, trunk_parameters(model.actor)))


@pytest.mark.parametrize("algo", MODEL_LIST)
def test_freeze_head_trains_the_trunk_only(algo: type[TD3]) -> None:
    model = make_model(algo)
    model.learn(80)
    freeze_head(model)
    assert is_head_frozen(model) and not is_trunk_frozen(model) and frozen_part(model) == "head"
    for a, t in zip(head_parameters(model.actor), head_parameters(model.actor_target)):
        assert th.equal(a, t)
    head, trunk = snapshot(head_parameters(model.actor)), snapshot(trunk_parameters(model.actor))
    model.learn(120, reset_num_timesteps=False)
    assert all(th.equal(b, a) for b, a in zip(head, head_parameters(model.actor))), "a frozen head weight changed"
    assert any(not th.equal(b, a) for b, a in zip(trunk, trunk_parameters(model.actor))), "the trunk did not train"
    unfreeze(model)
    assert frozen_part(model) is None and all(p.requires_grad for p in model.actor.parameters())


def test_sync_target_false_leaves_the_target_to_polyak_averaging() -> None:
    model = make_model(TD3)
    model.learn(120)
    target = snapshot(trunk_parameters(model.actor_target))
    freeze_trunk(model, sync_target=False)
    assert all(th.equal(b, a) for b, a in zip(target, trunk_parameters(model.actor_target)))
    assert any(not th.equal(a, t) for a, t in zip(trunk_parameters(model.actor), trunk_parameters(model.actor_target)))
