"""Shows a worn actuator (gain drifting down, then a weaker replacement) and head-only fine-tuning of a TD3 actor.

Run: ``python examples/actuator_wear.py`` (about a minute on one CPU core; the numbers are illustrative).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import TD3
from stable_baselines3.common.noise import NormalActionNoise

import sb3_paramact  # noqa: F401  (registers "ParamTanhPolicy")
from sb3_paramact.common.evaluation import evaluate_episodes
from sb3_paramact.common.wrappers import ActuatorResponseWrapper
from sb3_paramact.heads.freezing import freeze_trunk, trainable_parameter_counts


@dataclass
class Settings:
    """What the example runs."""

    env_id: str = "Pendulum-v1"
    """The task (one actuator: the torque)."""
    train_steps: int = 6000
    """Steps of training on the healthy actuator."""
    adapt_steps: int = 3000
    """Steps of head-only fine-tuning on the changed actuator."""
    net_arch: list[int] = field(default_factory=lambda: [64, 64])
    """Hidden layers of actor and critic."""
    wear_per_step: float = -1e-4
    """Drift of the gain per env step (wear)."""
    replaced_gain: float = 0.6
    """Gain of the (weaker) replacement actuator."""
    replace_at_step: int = 2000
    """Env step of the replacement."""
    test_seeds: tuple[int, ...] = (100, 101, 102, 103, 104)
    """Seeds of the deterministic test episodes."""
    seed: int = 0
    """Seed of training."""


def mean_reward(model: TD3, settings: Settings, **response: float) -> float:
    """Mean deterministic test reward with the given (constant) actuator response."""
    episodes = evaluate_episodes(
        model, settings.env_id, settings.test_seeds, wrapper=lambda env: ActuatorResponseWrapper(env, **response)
    )
    return float(np.mean([episode.reward for episode in episodes]))


def main(settings: Settings) -> dict[str, float]:
    th.set_num_threads(1)
    healthy = gym.make(settings.env_id)
    noise = NormalActionNoise(np.zeros(1), 0.25 * np.ones(1))
    model = TD3(
        "ParamTanhPolicy",
        healthy,
        policy_kwargs={"net_arch": settings.net_arch},
        learning_starts=min(1000, settings.train_steps // 2),
        action_noise=noise,
        seed=settings.seed,
    )
    model.learn(settings.train_steps)

    # The actuator wears (gain 1 -> 1 - 1e-4 per step), then is replaced by a weaker one.
    worn = ActuatorResponseWrapper(
        gym.make(settings.env_id),
        drift={"gain": settings.wear_per_step},
        change_at_step=settings.replace_at_step,
        change={"gain": settings.replaced_gain},
    )
    worn.reset(seed=settings.seed)
    for step in range(settings.replace_at_step + 1):
        if step % 500 == 0 or step == settings.replace_at_step:
            print(f"env step {step:5d}: gain {worn.parameters['gain'][0]:.3f}")
        _, _, terminated, truncated, _ = worn.step(worn.action_space.sample())
        if terminated or truncated:
            worn.reset()

    results = {
        "healthy": mean_reward(model, settings),
        "replaced, no adaptation": mean_reward(model, settings, gain=settings.replaced_gain),
    }
    # Head-only fine-tuning on the replacement: trunk frozen, k/x0 branches and critic train.
    model.set_env(ActuatorResponseWrapper(gym.make(settings.env_id), gain=settings.replaced_gain))
    model.replay_buffer.reset()  # its transitions came from the old actuator
    freeze_trunk(model)
    counts = trainable_parameter_counts(model)
    print(
        f"head-only fine-tuning trains {counts['actor_trainable']} of "
        f"{counts['actor_trainable'] + counts['actor_frozen']} actor parameters (and the critic)"
    )
    model.learn(settings.adapt_steps, reset_num_timesteps=False)
    results["replaced, head-only fine-tuned"] = mean_reward(model, settings, gain=settings.replaced_gain)
    for name, value in results.items():
        print(f"{name:32s} mean test reward {value:8.1f}")
    return results


if __name__ == "__main__":
    main(Settings())
