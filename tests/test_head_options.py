"""One head-options type, validated once per model on every algorithm, shared by every family's policies."""

from __future__ import annotations

import dataclasses
from typing import Any

import pytest
from sb3_contrib import TQC, CrossQ
from stable_baselines3 import DDPG, SAC, TD3

import sb3_paramact.heads.options
from sb3_paramact import CAPSSAC, CAPSTD3, HeadOptions
from sb3_paramact.sac.policies import StochasticParamTanhActor
from sb3_paramact.td3.policies import ClassicTanhActor

ALGOS = [DDPG, TD3, SAC, TQC, CrossQ, CAPSTD3, CAPSSAC]
PARAM = {"k_range": [0.2, 9], "k_init": 2, "branch_from": "features", "squash": "sigmoid", "weight_norm": True}


def _counting(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    calls: list[Any] = []
    original = sb3_paramact.heads.options.check_k_range

    def counting(k_range: Any, k_init: float) -> tuple[float, float]:
        calls.append(k_range)
        return original(k_range, k_init)

    monkeypatch.setattr(sb3_paramact.heads.options, "check_k_range", counting)
    return calls


@pytest.mark.parametrize("algo", ALGOS, ids=lambda a: a.__name__)
def test_the_head_options_are_validated_once_per_model(algo: type, monkeypatch: pytest.MonkeyPatch) -> None:
    calls = _counting(monkeypatch)
    kwargs = {"net_arch": [8], **PARAM}
    model = algo("ParamTanhPolicy", "Pendulum-v1", policy_kwargs=kwargs, buffer_size=100, device="cpu")
    assert len(calls) == 1  # the policy's HeadOptions; the actor, its target and their heads take it as it is
    options = model.policy.head_options
    assert options == HeadOptions(**PARAM) and options.k_range == (0.2, 9.0) and options.k_init == 2.0
    assert model.actor.head_options is options and model.actor.head.k_max == 9.0
    if hasattr(model, "actor_target"):
        assert model.actor_target.head_options is options
    saved = model.policy._get_constructor_parameters()
    assert {key: saved[key] for key in PARAM} == {**PARAM, "k_range": (0.2, 9.0), "k_init": 2.0}
    assert model.policy.k_range == model.actor.k_range == (0.2, 9.0)


@pytest.mark.parametrize("algo", ALGOS, ids=lambda a: a.__name__)
def test_a_classic_head_has_only_weight_norm(algo: type) -> None:
    model = algo("ClassicTanhPolicy", "Pendulum-v1", policy_kwargs={"weight_norm": True}, buffer_size=100, device="cpu")
    assert model.policy.head_options == HeadOptions.classic(True) and model.actor.weight_norm is True
    assert not hasattr(model.actor, "k_range") and not hasattr(model.policy, "squash")
    assert model.policy._get_constructor_parameters()["weight_norm"] is True
    with pytest.raises(TypeError, match="k_range"):
        algo("ClassicTanhPolicy", "Pendulum-v1", policy_kwargs={"k_range": [0.2, 9]}, buffer_size=100)


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"k_range": (5, 1)}, ValueError, "0 < k_min < k_init < k_max"),
        ({"k_range": "0.1,25"}, TypeError, "pair of numbers"),
        ({"branch_from": "hidden"}, ValueError, r"branch_from must be one of \('pre_action', 'features'\)"),
        ({"squash": "relu"}, ValueError, r"squash must be one of \('tanh', 'sigmoid'\)"),
        ({"weight_norm": 1}, TypeError, "weight_norm must be True or False"),
    ],
)
def test_bad_options_are_named_when_made(kwargs: dict[str, Any], error: type[Exception], match: str) -> None:
    with pytest.raises(error, match=match):
        HeadOptions(**kwargs)
    with pytest.raises(error, match=match):
        SAC("ParamTanhPolicy", "Pendulum-v1", policy_kwargs=kwargs, buffer_size=100)


def test_options_are_frozen_and_an_actor_refuses_the_other_kind() -> None:
    options = HeadOptions()
    with pytest.raises(dataclasses.FrozenInstanceError):
        options.k_init = 3.0  # type: ignore[misc]
    assert options.policy_kwargs() == {
        "k_range": (0.1, 25.0), "k_init": 1.0, "branch_from": "pre_action", "squash": "tanh", "weight_norm": False
    }  # fmt: skip
    assert (
        HeadOptions.classic().policy_kwargs() == {"weight_norm": False} and HeadOptions.classic().variant == "classic"
    )
    td3 = TD3("ClassicTanhPolicy", "Pendulum-v1", buffer_size=100).policy
    with pytest.raises(TypeError, match="needs a classic HeadOptions"):
        ClassicTanhActor(**td3._update_features_extractor(td3.actor_kwargs), head_options=options)
    sac = SAC("MlpPolicy", "Pendulum-v1", buffer_size=100).policy
    with pytest.raises(TypeError, match="needs a parameterised HeadOptions"):
        StochasticParamTanhActor(**sac._update_features_extractor(sac.actor_kwargs), head_options=HeadOptions.classic())
