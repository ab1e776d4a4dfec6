"""Episodes per second of the test protocol: SB3's ``evaluate_policy`` one episode at a time vs the batched evaluator.

Both evaluate the same models on the same reset seeds; the script also checks that they agree per
episode (the batched evaluator computes in float64, so rewards match to about 1e-6 relative, see
``sb3_paramact.common.evaluation``) and that the batched evaluator gives identical results at any batch size.

    python benchmarks/evaluation.py                       # Pendulum-v1, 100 episodes per model
    python benchmarks/evaluation.py --env-id LunarLanderContinuous-v3 --episodes 40
"""

from __future__ import annotations

import argparse
import os
import time

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import DDPG
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv

import sb3_paramact  # noqa: F401  (registers the policy names)
from sb3_paramact.common.evaluation import evaluate_episodes


def sequential_sb3(model: DDPG, env_id: str, seeds: list[int]) -> list[float]:
    """SB3's ``evaluate_policy``, one episode per seed, each reset with that seed."""
    env = DummyVecEnv([lambda: gym.make(env_id)])
    rewards = []
    for seed in seeds:
        env.seed(seed)
        episode_rewards, _ = evaluate_policy(model, env, n_eval_episodes=1, return_episode_rewards=True, warn=False)
        rewards.append(float(episode_rewards[0]))
    return rewards


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env-id", default="Pendulum-v1")
    parser.add_argument("--episodes", type=int, default=100, help="episodes per model and evaluator")
    parser.add_argument("--net-arch", default="400,300")
    parser.add_argument("--n-envs", type=int, default=20, help="episodes side by side in the batched evaluator")
    args = parser.parse_args()
    th.set_num_threads(1)
    net_arch = [int(x) for x in args.net_arch.split(",")]
    seeds = [1_000_000 + i for i in range(args.episodes)]
    print(f"{args.env_id}, {args.episodes} episodes per model, net_arch={net_arch}, 1 torch thread, "
          f"{os.cpu_count()} cores, load average {os.getloadavg()}")  # fmt: skip
    print(f"{'policy':18} {'SB3 evaluate_policy':>20} {'batched':>10} {'ratio':>7}  max |reward diff|  batch-invariant")
    for policy in ("MlpPolicy", "ClassicTanhPolicy", "ParamTanhPolicy"):
        model = DDPG(policy, args.env_id, policy_kwargs=dict(net_arch=net_arch), learning_starts=200, seed=0)
        model.learn(400)  # a few updates, so that the actor is not at its initialisation
        start = time.perf_counter()
        reference = sequential_sb3(model, args.env_id, seeds)
        sequential_eps = args.episodes / (time.perf_counter() - start)
        start = time.perf_counter()
        batched = evaluate_episodes(model, args.env_id, seeds, n_envs=args.n_envs)
        batched_eps = args.episodes / (time.perf_counter() - start)
        one_at_a_time = evaluate_episodes(model, args.env_id, seeds[:10], n_envs=1)
        invariant = all(
            a.reward == b.reward and np.array_equal(a.actions, b.actions) for a, b in zip(one_at_a_time, batched[:10])
        )
        diff = max(abs(a - b.reward) for a, b in zip(reference, batched))
        print(
            f"{policy:18} {sequential_eps:14.1f} ep/s {batched_eps:6.1f} ep/s {batched_eps / sequential_eps:6.2f}x"
            f"  {diff:16.2e}  {invariant}"
        )


if __name__ == "__main__":
    main()
