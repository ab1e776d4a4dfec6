"""The heads' parameter layout is versioned: files saved by every release keep loading with the same actions.

Layout 1 (commit 633e957) packed each head into one tensor; layout 2 uses ``nn.Linear``. A layout-1 file
loads with its weights and its optimizer state converted.
"""

from __future__ import annotations

import copy
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import DDPG, SAC, TD3
from stable_baselines3.common.save_util import load_from_zip_file

import sb3_paramact  # noqa: F401
from sb3_paramact.heads.layers import ClassicTanh, ParamTanh
from sb3_paramact.heads.layout import upgrade_optimizer_state
from tests.oracle import PlainParamTanh

DATA = Path(__file__).parent / "data"
MODELS = {"td3_ParamTanhPolicy": TD3, "td3_ParamTanhPolicy_features": TD3, "ddpg_ClassicTanhPolicy": DDPG}
SAVED = [(version, name) for version in (1, 2) for name in sorted(MODELS)]


@pytest.mark.parametrize(("version", "name"), SAVED)
def test_a_saved_model_of_every_layout_loads_with_the_same_actions(version: int, name: str) -> None:
    expected = np.load(DATA / f"layout_v{version}_actions.npz")
    model = MODELS[name].load(DATA / f"layout_v{version}_{name}.zip", device="cpu")
    actions, _ = model.predict(expected["obs"], deterministic=True)
    np.testing.assert_allclose(actions, expected[f"layout_v{version}_{name}"], atol=1e-6)


def _layout_1_packed(head: th.nn.Module) -> th.Tensor:
    """What layout 1 stored for ``head``, rebuilt by hand from its ``nn.Linear`` layers."""
    if isinstance(head, ParamTanh):
        return th.cat([head.branches.weight.t(), head.branches.bias[None]])
    assert isinstance(head, ClassicTanh)
    return th.stack([th.cat([layer.weight.t(), layer.bias[None]]) for layer in (head.hidden, head.output)])


@pytest.mark.parametrize("name", sorted(MODELS))
def test_a_layout_1_optimizer_state_is_converted_tensor_by_tensor(name: str) -> None:
    _, saved, _ = load_from_zip_file(DATA / f"layout_v1_{name}.zip", device="cpu")
    model = MODELS[name].load(DATA / f"layout_v1_{name}.zip", device="cpu")
    old, new = saved["actor.optimizer"]["state"], model.actor.optimizer.state_dict()["state"]
    trunk = len(old) - 1  # layout 1: the trunk's tensors, then the head's one packed tensor
    assert len(new) == trunk + len(model.actor.head.state_dict())
    for i in range(trunk):
        assert th.equal(new[i]["exp_avg"], old[i]["exp_avg"]) and th.equal(new[i]["step"], old[i]["step"])
    # rebuild the packed moments from the converted ones: they must be the saved ones exactly
    moments = copy.deepcopy(model.actor.head)
    for key in ("exp_avg", "exp_avg_sq"):
        with th.no_grad():
            for j, param in enumerate(moments.parameters()):
                param.copy_(new[trunk + j][key])
        assert th.equal(_layout_1_packed(moments), old[trunk][key]), key
    assert all(th.equal(new[trunk + j]["step"], old[trunk]["step"]) for j in range(len(new) - trunk))


@pytest.mark.parametrize("name", sorted(MODELS))
def test_a_layout_1_model_resumes_training(name: str) -> None:
    model = MODELS[name].load(DATA / f"layout_v1_{name}.zip", env=gym.make("Pendulum-v1"), device="cpu")
    before = [p.detach().clone() for p in model.actor.head.parameters()]
    model.learn(40, reset_num_timesteps=False)
    assert any(not th.equal(b, p) for b, p in zip(before, model.actor.head.parameters(), strict=True))


def test_the_layout_version_is_in_the_state_dict() -> None:
    for head in (ParamTanh(2), ClassicTanh(2)):
        state = th.nn.Sequential(head).state_dict()
        assert state._metadata["0"]["version"] == 2  # type: ignore[attr-defined]


@pytest.mark.parametrize("head", [ParamTanh(3, branch_features=5, k_range=(0.5, 4.0), k_init=2.0), ClassicTanh(3)])
def test_a_layout_1_state_dict_loads_into_the_head(head: th.nn.Module) -> None:
    with th.no_grad():
        for param in head.parameters():
            param.normal_()
    target = (
        ParamTanh(3, branch_features=5, k_range=(0.5, 4.0), k_init=2.0)
        if isinstance(head, ParamTanh)
        else ClassicTanh(3)
    )
    target.load_state_dict({"packed": _layout_1_packed(head)})
    x, b = th.randn(7, 3), th.randn(7, 5)
    args = (x, b) if isinstance(head, ParamTanh) else (x,)
    assert th.equal(target(*args), head(*args))


def test_two_nn_linear_branches_load_into_the_head() -> None:
    source = ParamTanh(3, branch_features=5, k_range=(0.5, 4.0), k_init=2.0)
    with th.no_grad():
        source.branches.weight.normal_()
    target = ParamTanh(3, branch_features=5, k_range=(0.5, 4.0), k_init=2.0)
    target.load_state_dict(PlainParamTanh(source).state_dict())
    assert th.equal(target.branches.weight, source.branches.weight)
    assert th.equal(target.branches.bias, source.branches.bias)


def test_the_optimizer_state_of_the_current_layout_is_left_alone() -> None:
    model = SAC("ParamTanhPolicy", "Pendulum-v1", policy_kwargs={"net_arch": [8]}, learning_starts=10, batch_size=8)
    model.learn(20)
    state = model.actor.optimizer.state_dict()
    assert upgrade_optimizer_state(state, model.actor.optimizer, model.actor) is None
    model.actor.optimizer.load_state_dict(state)
