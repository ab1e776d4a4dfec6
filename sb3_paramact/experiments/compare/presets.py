"""Named grids for ``sb3-paramact compare``: ``quick`` (minutes, one task) and ``paper`` (the full protocol)."""

from __future__ import annotations

from sb3_paramact.experiments.common.presets import Preset

PAPER_ENVS: tuple[str, ...] = ("Pendulum-v1", "LunarLanderContinuous-v3", "BipedalWalker-v3")

PRESETS: dict[str, Preset] = {
    "quick": Preset(
        envs=("Pendulum-v1",),
        algo="ddpg",
        seeds=(0, 1, 2, 3, 4),
        n_timesteps=20_000,
        eval_freq=1_000,
        overrides={
            "learning_starts": 1_000,
            "policy_kwargs": {"net_arch": [64, 64], "optimizer_kwargs": {"betas": [0.9, 0.999]}},
        },
        description="Pendulum-v1, DDPG, 5 seeds x 2 variants, 2e4 steps at net_arch=[64, 64]: minutes on 2 cores",
    ),
    "paper-lite": Preset(
        envs=("LunarLanderContinuous-v3", "BipedalWalker-v3"),
        algo="ddpg",
        seeds=(0, 1, 2, 3, 4),
        eval_episodes=10,
        overrides={"policy_kwargs": {"net_arch": [64, 64], "optimizer_kwargs": {"betas": [0.9, 0.999]}}},
        env_overrides={
            "LunarLanderContinuous-v3": {"n_timesteps": 200_000},
            "BipedalWalker-v3": {"n_timesteps": 800_000},
        },
        description="the paper's LunarLander and BipedalWalker claims at a budget that fits 2 cores: DDPG, 5 "
        "seeds x 2 variants, net_arch=[64, 64], 2e5 and 8e5 steps (the project's protocol, modelled on the paper's); "
        "measured "
        "about 1000 s per LunarLander run and 3800 s per BipedalWalker run on a free core: about 13 core-hours",
    ),
    "paper-lite-regime": Preset(
        envs=("LunarLanderContinuous-v3",),
        algo="ddpg",
        seeds=(0, 1, 2, 3, 4),
        eval_episodes=10,
        n_timesteps=200_000,
        train_episode_steps=200,
        overrides={"policy_kwargs": {"net_arch": [64, 64], "optimizer_kwargs": {"betas": [0.9, 0.999]}}},
        description="paper-lite's LunarLander in the paper's training regime: training episodes cut at 200 steps "
        "(a time limit, not a terminal state), test episodes unchanged (500 steps); DDPG, net_arch=[64, 64], 2e5 steps",
    ),
    "paper": Preset(
        envs=PAPER_ENVS,
        algo="ddpg",
        seeds=(0, 1, 2, 3, 4),
        eval_episodes=10,
        description="the paper's three tasks, DDPG, 5 seeds x 2 variants, the registry's full budgets and "
        "net_arch=[400, 300]: tens of core-hours (use --workers or --backend ray)",
    ),
}
