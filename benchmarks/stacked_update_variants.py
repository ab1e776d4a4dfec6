"""The stacked TD3/DDPG update as the engine runs it, against three changes it does not make, side by side.

One process builds N seeds' models (the paper's DDPG with the ParamTanh head on LunarLanderContinuous-v3, batch
256, by default), fills their buffers with random steps, then times ``StackedTD3.train`` (one gradient step for
all N seeds: sampling, the update, the weights back into the models) under each variant, in alternating rounds:

- ``as is``: the engine's update;
- ``in-place ReLU``: a ReLU right after a linear layer overwrites the layer's output instead of a new tensor;
- ``fused Adam``: torch's fused Adam over the stacks instead of its foreach form (other rounding than SB3's Adam);
- ``both``: the two together;
- ``compiled``: the actor's and critic's stacked passes through ``torch.compile`` (inductor; needs a C++ compiler).

Each figure is the median of ``--rounds`` rounds of ``--updates`` updates, in this process's CPU seconds, and
the speed-up is the variant's over ``as is``. A variant that cannot run here is named with its error. The
variants change only how the update is computed, not its numbers beyond float32 rounding; none is in the engine.

    python benchmarks/stacked_update_variants.py
    python benchmarks/stacked_update_variants.py --algo td3 --seeds 16 32 --rounds 5
"""

from __future__ import annotations

import argparse
import contextlib
import platform
import statistics
import time
from collections.abc import Callable, Iterator
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import DDPG, TD3
from stable_baselines3.common.noise import NormalActionNoise
from torch import nn

import sb3_paramact  # noqa: F401  (registers the heads' policies)
from sb3_paramact.stacked import StackedEngine, StackedTD3, modules, update
from sb3_paramact.stacked.allocator import keep_freed_memory

ALGORITHMS = {"ddpg": DDPG, "td3": TD3}
VARIANTS = ("as is", "in-place ReLU", "fused Adam", "both", "compiled")


def _sequential_inplace_relu(
    module: nn.Module | list[tuple[str, nn.Module]], params: modules.Params, x: th.Tensor
) -> th.Tensor:
    """``modules.sequential`` with each ReLU that follows a linear layer applied in place on the layer's output."""
    layers = list(module.named_children()) if isinstance(module, nn.Module) else module
    after_linear = False
    for name, layer in layers:
        if isinstance(layer, nn.Linear):
            x, after_linear = modules.linear(modules._sub(params, name), x), True
            continue
        x = th.relu_(x) if after_linear and type(layer) is nn.ReLU else _ORIGINAL_SEQUENTIAL([(name, layer)], params, x)
        after_linear = False
    return x


_ORIGINAL_SEQUENTIAL = modules.sequential
_ORIGINAL_PASSES = (update.actor_forward, update.critic_forward)
_COMPILED: dict[str, Callable[..., Any]] = {}


def _set_fused(group: StackedTD3, fused: bool) -> None:
    for optimizer in (group.actor_optimizer, group.critic_optimizer):
        optimizer.param_groups[0]["fused"] = True if fused else None
        optimizer.param_groups[0]["foreach"] = not fused


@contextlib.contextmanager
def variant(name: str, group: StackedTD3) -> Iterator[None]:
    """Run the block with the update changed as ``name`` says, and put everything back after it."""
    if name in ("in-place ReLU", "both"):
        modules.sequential = _sequential_inplace_relu
    if name in ("fused Adam", "both"):
        _set_fused(group, True)
    if name == "compiled":
        if not _COMPILED:
            _COMPILED["actor"] = th.compile(_ORIGINAL_PASSES[0], dynamic=False)
            _COMPILED["critic"] = th.compile(_ORIGINAL_PASSES[1], dynamic=False)
        update.actor_forward, update.critic_forward = _COMPILED["actor"], _COMPILED["critic"]  # type: ignore[assignment]
    try:
        yield
    finally:
        modules.sequential = _ORIGINAL_SEQUENTIAL
        update.actor_forward, update.critic_forward = _ORIGINAL_PASSES
        _set_fused(group, False)


def _group(algo: str, env_id: str, net: list[int], n: int, batch: int) -> StackedTD3:
    space = gym.make(env_id).action_space
    if not isinstance(space, gym.spaces.Box):
        raise SystemExit(f"--env needs a Box action space (TD3/DDPG), {env_id} has {space}")
    actions = space.shape[0]

    def make(seed: int) -> Any:
        noise = NormalActionNoise(np.zeros(actions), np.full(actions, 0.25))
        return ALGORITHMS[algo](
            "ParamTanhPolicy", env_id, seed=seed, learning_starts=10**9, batch_size=batch, action_noise=noise,
            policy_kwargs={"net_arch": net},
        )  # fmt: skip

    engine = StackedEngine.build(make, range(n))
    engine.learn(max(400, batch))
    return StackedTD3(engine.models, engine.streams)  # type: ignore[arg-type]


def _time(group: StackedTD3, updates: int, batch: int) -> float:
    start = time.process_time()
    for _ in range(updates):
        group.train(1, batch)
    return (time.process_time() - start) / updates * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", choices=sorted(ALGORITHMS), default="ddpg")
    parser.add_argument("--env", default="LunarLanderContinuous-v3")
    parser.add_argument("--net", default="64,64", help="hidden layer sizes")
    parser.add_argument("--seeds", type=int, nargs="+", default=[16], help="N, seeds trained together")
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--updates", type=int, default=60, help="timed updates per round")
    parser.add_argument("--rounds", type=int, default=4, help="rounds, each running every variant once")
    args = parser.parse_args()
    for name, value in (("--updates", args.updates), ("--rounds", args.rounds), ("--batch", args.batch)):
        if value < 1:
            parser.error(f"{name} must be at least 1, got {value}")
    if any(n < 1 for n in args.seeds):
        parser.error(f"--seeds takes N >= 1, got {args.seeds}")
    net = [int(size) for size in args.net.split(",")]
    th.set_num_threads(1)
    keep_freed_memory()  # as the engine's learn sets it
    machine = platform.processor() or platform.machine()
    print(f"{machine}, torch {th.__version__}, one thread; {args.algo} ParamTanhPolicy on {args.env}, net {args.net}")
    print(f"batch {args.batch}; CPU ms per update of all N seeds, median of {args.rounds} rounds of {args.updates}")
    print(f"{'N':>3} {'variant':<14} {'ms per update':>13} {'speed-up':>8}  rounds")
    for n in args.seeds:
        group = _group(args.algo, args.env, net, n, args.batch)
        times: dict[str, list[float]] = {name: [] for name in VARIANTS}
        failed: dict[str, str] = {}
        for _ in range(args.rounds):
            for name in VARIANTS:
                if name in failed:
                    continue
                try:
                    with variant(name, group):
                        _time(group, 5, args.batch)  # warm-up (and the compilation, once)
                        times[name].append(_time(group, args.updates, args.batch))
                except Exception as error:  # a variant this machine cannot run is reported, not raised
                    failed[name] = f"{type(error).__name__}: {str(error).splitlines()[0][:100]}"
        base = statistics.median(times["as is"])
        for name in VARIANTS:
            if name in failed:
                print(f"{n:>3} {name:<14} not run here: {failed[name]}")
                continue
            ms = statistics.median(times[name])
            rounds = " ".join(f"{t:.2f}" for t in times[name])
            print(f"{n:>3} {name:<14} {ms:>13.2f} {base / ms:>8.2f}  {rounds}")
        group.close()


if __name__ == "__main__":
    main()
