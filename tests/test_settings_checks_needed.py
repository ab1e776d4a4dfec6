"""Each value check of ``zoo.settings`` covers a value SB3 itself takes without a word when it builds the model.

SB3 checks few of its arguments at construction (``learning_rate``, ``train_freq``'s form, ``ent_coef``'s
string); the rest fail late, in the middle of training, or not at all. So ``validate_settings`` checks them
before any run starts. If SB3 starts refusing one of these values itself, its case here fails, and the
package's own check can go.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import pytest
from stable_baselines3 import SAC, TD3

from sb3_paramact.zoo.settings import validate_settings

#: (algorithm, setting, a bad value SB3 builds a model with)
TAKEN_BY_SB3: list[tuple[str, str, Any]] = [
    ("td3", "buffer_size", 0),
    ("td3", "learning_starts", -5),
    ("td3", "batch_size", 0),
    ("td3", "gradient_steps", 0),
    ("td3", "policy_delay", 0),
    ("td3", "gamma", 1.5),
    ("td3", "tau", 0.0),
    ("td3", "train_freq", 0),
    ("sac", "ent_coef", -1.0),
    ("sac", "use_sde", "yes"),
    ("sac", "target_update_interval", 0),
    ("sac", "sde_sample_freq", -3),
]


@pytest.mark.parametrize("algo, key, value", TAKEN_BY_SB3, ids=[f"{a}-{k}" for a, k, _ in TAKEN_BY_SB3])
def test_sb3_builds_the_model_and_the_package_refuses_the_value(algo: str, key: str, value: Any) -> None:
    klass = {"td3": TD3, "sac": SAC}[algo]
    klass("MlpPolicy", gym.make("Pendulum-v1"), policy_kwargs={"net_arch": [8]}, **{key: value})  # no error
    with pytest.raises(ValueError, match=rf"^{key} must be "):
        validate_settings(algo, {"policy": "MlpPolicy", key: value})
