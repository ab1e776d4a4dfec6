"""Where an actor head's cost goes: each part of a TD3/DDPG actor update timed alone, per policy.

For MlpPolicy, ClassicTanhPolicy, ParamTanhPolicy and the Floor head of ``throughput.py`` (one parameter
tensor, one op), on a batch of 256 observations with one torch thread, this times:

- ``actor fwd+bwd``: the actor's forward pass with gradients and its backward pass,
- ``target fwd``: the target actor's forward pass without gradients (done on every gradient step),
- ``Adam step``: the actor optimizer's step (SB3's default Adam, the per-tensor loop on CPU),
- ``soft update``: SB3's ``polyak_update`` of the target actor's parameters.

Each figure is the best of 7 rounds of ``--calls`` calls, in microseconds per call; the extra columns
subtract MlpPolicy's figure. The sum of the extras per actor update is about what a head adds to a DDPG
gradient step (TD3 does the actor parts every second step).

    python benchmarks/head_breakdown.py
    python benchmarks/head_breakdown.py --env LunarLanderContinuous-v3 --net 400,300
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from typing import Any

import torch as th
from stable_baselines3 import TD3
from stable_baselines3.common.utils import polyak_update
from throughput import FloorPolicy

import sb3_paramact  # noqa: F401  (registers the policy aliases)

POLICIES: dict[str, Any] = {
    "Mlp": "MlpPolicy",
    "Classic": "ClassicTanhPolicy",
    "ParamTanh": "ParamTanhPolicy",
    "Floor": FloorPolicy,
}
PARTS = ("actor fwd+bwd", "target fwd", "Adam step", "soft update")


def best_microseconds(call: Callable[[], object], calls: int, rounds: int = 7) -> float:
    """Microseconds per call of the fastest of ``rounds`` rounds of ``calls`` calls."""
    best = float("inf")
    for _ in range(rounds):
        start = time.perf_counter()
        for _ in range(calls):
            call()
        best = min(best, (time.perf_counter() - start) / calls)
    return best * 1e6


def parts(policy: Any, env_id: str, net_arch: list[int], calls: int) -> dict[str, float]:
    """The four parts of an actor update for one policy, in microseconds per call."""
    model = TD3(policy, env_id, policy_kwargs=dict(net_arch=net_arch), seed=0, device="cpu")
    actor, target = model.actor, model.actor_target
    obs = th.randn(256, *model.observation_space.shape)  # type: ignore[misc]

    def forward_backward() -> None:
        actor.optimizer.zero_grad()
        actor(obs).sum().backward()

    def target_forward() -> None:
        with th.no_grad():
            target(obs)

    forward_backward()  # gradients exist, so that the Adam step has work to do
    return {
        "actor fwd+bwd": best_microseconds(forward_backward, calls),
        "target fwd": best_microseconds(target_forward, calls),
        "Adam step": best_microseconds(actor.optimizer.step, calls),
        "soft update": best_microseconds(lambda: polyak_update(actor.parameters(), target.parameters(), 0.005), calls),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Pendulum-v1")
    parser.add_argument("--net", default="64,64", help="comma-separated hidden sizes")
    parser.add_argument("--calls", type=int, default=300)
    args = parser.parse_args()
    th.set_num_threads(1)
    net_arch = [int(x) for x in args.net.split(",")]
    results = {name: parts(policy, args.env, net_arch, args.calls) for name, policy in POLICIES.items()}
    print(f"{args.env}, net_arch={net_arch}, batch 256, 1 torch thread; microseconds per call (extra over Mlp)")
    print(f"{'part':15} " + " ".join(f"{name:>20}" for name in POLICIES))
    for part in PARTS:
        base = results["Mlp"][part]
        cells = " ".join(f"{results[n][part]:8.1f} ({results[n][part] - base:+7.1f})" for n in POLICIES)
        print(f"{part:15} {cells}")
    totals = {n: sum(results[n][p] - results["Mlp"][p] for p in PARTS) for n in POLICIES}
    print("extra per actor update: " + ", ".join(f"{n} {totals[n]:+.0f} us" for n in POLICIES if n != "Mlp"))


if __name__ == "__main__":
    main()
