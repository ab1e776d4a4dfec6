"""Save and load, in this process and in a fresh one: same actions, same head options."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch as th
from stable_baselines3 import DDPG, TD3

from sb3_paramact import ClassicTanhPolicy, ParamTanhPolicy

OBS = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, -3.0], [-0.7, 0.7, 8.0]], np.float32)
CASES: list[tuple[str, dict[str, Any]]] = [
    ("ParamTanhPolicy", dict(net_arch=[8], k_range=(0.2, 10.0), k_init=2.0)),
    ("ParamTanhPolicy", dict(net_arch=[8], branch_from="features", squash="sigmoid", weight_norm=True)),
    ("ClassicTanhPolicy", dict(net_arch=[8], weight_norm=True)),
]
FRESH_MODEL = """
import json, sys
import numpy as np
from stable_baselines3 import {algo}
model = {algo}.load(sys.argv[1], device="cpu")
obs = np.array(json.loads(sys.argv[2]), np.float32)
actor = model.actor
out = dict(actions=model.predict(obs, deterministic=True)[0].tolist(), policy=type(model.policy).__name__)
out["k_range"] = list(getattr(actor, "k_range", []))
print(json.dumps(out))
"""
FRESH_POLICY = """
import json, sys
import numpy as np
from sb3_paramact import {policy}
policy = {policy}.load(sys.argv[1], device="cpu")
obs = np.array(json.loads(sys.argv[2]), np.float32)
print(json.dumps(dict(actions=policy.predict(obs, deterministic=True)[0].tolist())))
"""


def run_fresh(script: str, path: Path) -> dict[str, Any]:
    # No `import sb3_paramact` in the script: loading must import the policy's module by itself.
    result = subprocess.run(
        [sys.executable, "-c", script, str(path), json.dumps(OBS.tolist())],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(result.stdout.strip().splitlines()[-1])


def perturb(model: TD3) -> None:
    """Move every head parameter away from its initial value, so that a load that resets them shows."""
    with th.no_grad():
        for p in model.actor.head.parameters():
            p.add_(th.randn_like(p) * 0.3)


@pytest.mark.parametrize("algo", [TD3, DDPG])
@pytest.mark.parametrize(("policy", "kwargs"), CASES)
def test_model_save_load_fresh_process(tmp_path: Path, algo: type[TD3], policy: str, kwargs: dict) -> None:
    model = algo(policy, "Pendulum-v1", policy_kwargs=kwargs, learning_starts=32, batch_size=16, seed=1)
    model.learn(64)
    perturb(model)
    expected = model.predict(OBS, deterministic=True)[0]
    path = tmp_path / "model.zip"
    model.save(path)

    loaded = algo.load(path, device="cpu")
    np.testing.assert_array_equal(loaded.predict(OBS, deterministic=True)[0], expected)
    for key, value in model.policy.state_dict().items():
        assert th.equal(loaded.policy.state_dict()[key], value), key

    fresh = run_fresh(FRESH_MODEL.format(algo=algo.__name__), path)
    assert fresh["policy"] == policy
    np.testing.assert_array_equal(np.array(fresh["actions"], np.float32), expected)
    if "k_range" in kwargs:
        assert tuple(fresh["k_range"]) == kwargs["k_range"]
        assert loaded.actor.k_range == kwargs["k_range"]
        assert loaded.actor.k_init == kwargs["k_init"]
    for key in ("branch_from", "squash", "weight_norm"):
        if key in kwargs:
            assert getattr(loaded.actor, key) == kwargs[key]
            assert getattr(loaded.policy, key) == kwargs[key]


@pytest.mark.parametrize(("policy", "kwargs"), CASES)
def test_policy_save_load(tmp_path: Path, policy: str, kwargs: dict) -> None:
    model = TD3(policy, "Pendulum-v1", policy_kwargs=kwargs, seed=2)
    perturb(model)
    expected = model.predict(OBS, deterministic=True)[0]
    path = tmp_path / "policy.pth"
    model.policy.save(path)
    policy_class = {"ParamTanhPolicy": ParamTanhPolicy, "ClassicTanhPolicy": ClassicTanhPolicy}[policy]
    loaded = policy_class.load(path, device="cpu")
    np.testing.assert_array_equal(loaded.predict(OBS, deterministic=True)[0], expected)
    if "k_range" in kwargs:
        assert loaded.k_range == kwargs["k_range"] == loaded.actor.k_range
    fresh = run_fresh(FRESH_POLICY.format(policy=policy), path)
    np.testing.assert_array_equal(np.array(fresh["actions"], np.float32), expected)


def test_actor_save_load(tmp_path: Path) -> None:
    model = TD3("ParamTanhPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8], k_range=(0.3, 7.0)), seed=3)
    perturb(model)
    path = tmp_path / "actor.pth"
    model.actor.save(path)
    loaded = type(model.actor).load(path, device="cpu")
    assert loaded.k_range == (0.3, 7.0)
    obs = th.as_tensor(OBS)
    assert th.equal(loaded(obs), model.actor(obs))
