"""The head taken apart: ``learned="slope"`` (x0 fixed at 0) and ``"shift"`` (k fixed at k_init)."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import SAC, TD3

import sb3_paramact  # noqa: F401  registers the policy names
from sb3_paramact.heads.layers import ParamTanh
from sb3_paramact.heads.options import LEARNED, HeadOptions


def _head(learned: str, k_init: float = 2.0) -> ParamTanh:
    return ParamTanh(3, options=HeadOptions(k_init=k_init, learned=learned))


@pytest.mark.parametrize("learned", LEARNED)
def test_every_form_is_tanh_of_k_init_x_at_initialisation_with_the_same_parameters(learned: str) -> None:
    head = _head(learned)
    x = th.randn(64, 3) * 3
    assert th.allclose(head(x), th.tanh(2.0 * x), atol=1e-6)
    shapes = {name: tuple(p.shape) for name, p in head.named_parameters()}
    assert shapes == {name: tuple(p.shape) for name, p in _head("both").named_parameters()}


@pytest.mark.parametrize("learned", ["slope", "shift"])
def test_the_fixed_part_stays_fixed_while_the_other_learns(learned: str) -> None:
    th.manual_seed(0)
    head = _head(learned)
    optimizer = th.optim.Adam(head.parameters(), lr=0.05)
    x, target = th.randn(256, 3), th.rand(256, 3) * 1.6 - 0.8
    before = head.branches.weight.detach().clone()
    for _ in range(30):
        optimizer.zero_grad()
        ((head(x) - target) ** 2).mean().backward()
        optimizer.step()
    k, x0 = head.activation_parameters(th.randn(100, 3))
    fixed_rows, learned_rows = (slice(3, 6), slice(0, 3)) if learned == "slope" else (slice(0, 3), slice(3, 6))
    assert th.equal(head.branches.weight[fixed_rows], before[fixed_rows])  # no gradient reached them
    assert not th.equal(head.branches.weight[learned_rows], before[learned_rows])
    if learned == "slope":
        assert th.equal(x0, th.zeros_like(x0)) and k.std() > 0
    else:
        assert th.equal(k, th.full_like(k, 2.0)) and x0.std() > 0


def test_bad_values_are_refused_naming_the_choices() -> None:
    with pytest.raises(ValueError, match=r"learned must be one of \('both', 'slope', 'shift'\), got 'k'"):
        HeadOptions(learned="k")
    with pytest.raises(ValueError, match="learned='slope' needs the parameterised head"):
        HeadOptions(parameterised=False, learned="slope")
    with pytest.raises(ValueError, match="learned must be one of"):
        TD3("ParamTanhPolicy", "Pendulum-v1", policy_kwargs={"learned": "x0"})


@pytest.mark.parametrize("algo", [TD3, SAC])
def test_a_model_saves_loads_and_exports_with_its_form(algo: type, tmp_path: Path) -> None:
    model = algo(
        "ParamTanhPolicy", "Pendulum-v1", learning_starts=50, policy_kwargs={"net_arch": [16], "learned": "shift"}
    )
    model.learn(120)
    k, _ = model.actor.activation_parameters(th.randn(5, 3))
    assert th.equal(k, th.ones_like(k))  # k_init's default
    model.save(tmp_path / "m.zip")
    loaded = algo.load(tmp_path / "m.zip", device="cpu")
    assert loaded.policy.learned == "shift" and "learned='shift'" in repr(loaded.actor)
    obs = np.stack([gym.make("Pendulum-v1").observation_space.sample() for _ in range(4)])
    assert np.array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    pytest.importorskip("onnxruntime")
    from sb3_paramact.export.writers import export_onnx

    export_onnx(loaded, tmp_path / "m.onnx", activation_params=True)  # checked against the model by default
    assert (tmp_path / "m.onnx").stat().st_size > 0


def test_the_full_head_keeps_its_saved_settings() -> None:
    """``learned`` is saved only when set, so files and run ids of the paper's head are as before."""
    model = TD3("ParamTanhPolicy", "Pendulum-v1", policy_kwargs={"net_arch": [8]})
    assert "learned" not in model.policy._get_constructor_parameters()
    assert "learned" not in HeadOptions().policy_kwargs()
