"""Train DDPG with the parameterised tanh head, save and reload it, and print the learned k and x0.

python examples/quickstart.py                       # Pendulum-v1, 10000 steps
python examples/quickstart.py --env-id LunarLanderContinuous-v3 --steps 50000 --algo td3
"""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import DDPG, TD3
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

import sb3_paramact  # noqa: F401  (registers "ParamTanhPolicy" and the other policy names)
from sb3_paramact.heads.policy import has_param_head


@dataclass
class Settings:
    """What to train."""

    env_id: str = "Pendulum-v1"
    """Any gymnasium environment with a Box action space."""
    algo: str = "ddpg"
    """``ddpg`` or ``td3``."""
    policy: str = "ParamTanhPolicy"
    """``ParamTanhPolicy`` or the parameter-matched baseline ``ClassicTanhPolicy``."""
    steps: int = 10_000
    """Training steps."""
    net_arch: tuple[int, ...] = (64, 64)
    """Hidden layers of actor and critic."""
    k_range: tuple[float, float] = (0.1, 25.0)
    """Bounds of the learned slope k."""
    learning_starts: int = 1_000
    """Random steps before training."""
    seed: int = 0
    """Seed of the run."""
    save_path: str = "quickstart_model"
    """Where the model is saved (``.zip`` is added)."""


def main(settings: Settings) -> None:
    algo = {"ddpg": DDPG, "td3": TD3}[settings.algo]
    model = algo(
        settings.policy,
        settings.env_id,
        policy_kwargs=dict(net_arch=list(settings.net_arch), **_head_kwargs(settings)),
        learning_starts=settings.learning_starts,
        seed=settings.seed,
    )
    model.learn(settings.steps, progress_bar=False)
    model.save(settings.save_path)

    loaded = algo.load(settings.save_path, device="cpu")
    env = Monitor(gym.make(settings.env_id))
    mean, std = evaluate_policy(loaded, env, n_eval_episodes=5, deterministic=True)
    print(f"{settings.policy} on {settings.env_id}: evaluation reward {mean:.1f} +- {std:.1f} over 5 episodes")

    if has_param_head(loaded.actor):
        obs, _ = env.reset(seed=1)
        with th.no_grad():
            k, x0 = loaded.actor.activation_parameters(loaded.policy.obs_to_tensor(obs)[0])
        print(f"learned k  at the start state: {np.round(k.numpy()[0], 3)} (range {loaded.actor.k_range})")
        print(f"learned x0 at the start state: {np.round(x0.numpy()[0], 3)}")
    print(f"saved to {Path(settings.save_path).with_suffix('.zip')}")


def _head_kwargs(settings: Settings) -> dict:
    return {"k_range": settings.k_range} if settings.policy.endswith("ParamTanhPolicy") else {}


def parse_args() -> Settings:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    for field in dataclasses.fields(Settings):
        default = getattr(Settings, field.name)
        flag = f"--{field.name.replace('_', '-')}"
        if isinstance(default, tuple):
            nargs: int | str = 2 if field.name == "k_range" else "+"
            parser.add_argument(flag, type=type(default[0]), nargs=nargs, default=default)
        else:
            parser.add_argument(flag, type=type(default), default=default)
    args = vars(parser.parse_args())
    return Settings(**{key: tuple(value) if isinstance(value, list) else value for key, value in args.items()})


if __name__ == "__main__":
    main(parse_args())
