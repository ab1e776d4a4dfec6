"""``k_range`` at its limits: what the float32 head can represent, pairs of numbers only, validated once."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch as th
from stable_baselines3 import DDPG, TD3

from sb3_paramact.heads.layers import K_MAX_LIMIT, ParamTanh, check_k_range


@pytest.mark.parametrize(
    ("k_range", "error", "match"),
    [
        ((0.1, 1e39), ValueError, r"k_range must lie within \[1.175e-38, 10000\]"),
        ((0.1, K_MAX_LIMIT * 1.01), ValueError, r"k_max <= 10000"),
        ((1e-40, 25.0), ValueError, "smallest normal float32"),
        ("29", TypeError, "k_range must be a pair of numbers"),
        (b"29", TypeError, "k_range must be a pair of numbers"),
        (("0.1", "25"), TypeError, "k_range must be a pair of numbers"),
        ((True, 25.0), TypeError, "k_range must be a pair of numbers"),
        ({0.1: 0, 25.0: 1}, TypeError, "k_range must be a pair of numbers"),
    ],
)
def test_bad_k_range_is_refused_with_the_allowed_values(k_range: Any, error: type[Exception], match: str) -> None:
    with pytest.raises(error, match=match):
        ParamTanh(2, k_range=k_range)
    with pytest.raises(error, match=match):
        TD3("ParamTanhPolicy", "Pendulum-v1", policy_kwargs={"net_arch": [8], "k_range": k_range})


@pytest.mark.parametrize("k_range", [(0.1, 25.0), [0.1, 25.0], np.array([0.1, 25.0]), (np.float32(0.1), 25)])
def test_pairs_of_numbers_are_accepted(k_range: Any) -> None:
    assert check_k_range(k_range, 1.0) == pytest.approx((0.1, 25.0))


def test_the_largest_allowed_slope_gives_finite_actions_and_gradients_for_extreme_inputs() -> None:
    head = ParamTanh(2, k_range=(1e-30, K_MAX_LIMIT), k_init=5e3)
    with th.no_grad():
        for param in head.branches.parameters():
            param.normal_(0.0, 10.0)
    # k * (x - x0) reaches 1e4 * 1e31 here: far past tanh's saturation, still finite in float32
    x = th.tensor([[1e30, -1e30], [1e-3, 0.0], [0.0, 0.0], [-1e-30, 1e-30]], requires_grad=True)
    out = head(x)
    out.sum().backward()
    assert th.isfinite(out).all() and th.all(out.abs() <= 1.0)
    assert x.grad is not None and th.isfinite(x.grad).all()
    assert all(p.grad is not None and th.isfinite(p.grad).all() for p in head.parameters())


@pytest.mark.parametrize("algo", [TD3, DDPG])
def test_largest_allowed_slope_trains_without_nan(algo: type[TD3]) -> None:
    model = algo(
        "ParamTanhPolicy",
        "Pendulum-v1",
        policy_kwargs={"net_arch": [8], "k_range": (0.1, K_MAX_LIMIT)},
        learning_starts=20,
        batch_size=16,
        seed=0,
        device="cpu",
    )
    model.learn(60)
    obs = np.random.default_rng(0).normal(0.0, 1e6, size=(32, 3)).astype(np.float32)
    actions, _ = model.predict(obs, deterministic=True)
    assert np.isfinite(actions).all()
    assert all(th.isfinite(p).all() for p in model.policy.parameters())
