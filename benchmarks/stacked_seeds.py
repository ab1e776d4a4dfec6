"""Steps per second per seed: the stacked engine at N seeds against SB3 training one seed, on one core.

For each network size, SB3 trains one seed (``DDPG(...).learn``) and the engine trains N seeds of the same
setting (``StackedEngine.build(...).learn``), one after the other in this process, one torch thread. The
rates are end to end: environment steps, replay buffer, exploration noise, updates, SB3's logging; no
evaluation callbacks. Each figure is the median of ``--repeats`` runs, and the time inside the stacked update
is shown apart, to say where the time goes. The default setting is the paper's DDPG with the ParamTanh head
on LunarLanderContinuous-v3, batch 256.

    python benchmarks/stacked_seeds.py                                   # [64, 64] and [400, 300], N = 1, 8, 16, 32
    python benchmarks/stacked_seeds.py --nets 64,64 --seeds 1 16 --steps 600 --repeats 3
"""

from __future__ import annotations

import argparse
import platform
import resource
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch as th
from stable_baselines3 import DDPG, TD3
from stable_baselines3.common.noise import NormalActionNoise

import sb3_paramact  # noqa: F401  (registers the policy names)
from sb3_paramact.stacked import StackedEngine, StackedTD3
from sb3_paramact.stacked.allocator import keep_freed_memory

ALGOS: dict[str, type[TD3]] = {"ddpg": DDPG, "td3": TD3}


def _factory(args: argparse.Namespace, net: list[int]) -> Callable[[int], TD3]:
    def make(seed: int) -> TD3:
        import gymnasium as gym

        actions = gym.make(args.env).action_space.shape[0]  # type: ignore[index]
        noise = NormalActionNoise(np.zeros(actions), np.full(actions, 0.25))
        return ALGOS[args.algo](
            args.policy,
            args.env,
            seed=seed,
            learning_starts=args.warmup,
            batch_size=256,
            action_noise=noise,
            policy_kwargs={"net_arch": net},
        )

    return make


class _UpdateClock:
    """Adds up the seconds spent in :meth:`StackedTD3.train` (sampling, update, copy into the models)."""

    def __init__(self) -> None:
        self.seconds = 0.0
        self._original: Any = StackedTD3.train

    def __enter__(self) -> _UpdateClock:
        clock, original = self, self._original

        def timed(group: StackedTD3, *args: Any, **kwargs: Any) -> None:
            start = time.perf_counter()
            original(group, *args, **kwargs)
            clock.seconds += time.perf_counter() - start

        StackedTD3.train = timed  # type: ignore[method-assign,assignment]
        return self

    def __exit__(self, *exc: object) -> None:
        StackedTD3.train = self._original  # type: ignore[method-assign]


def _faults() -> int:
    """Minor page faults of this process so far (pages the kernel mapped in on first touch)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt


def _sb3_rate(make: Callable[[int], TD3], steps: int) -> tuple[float, float]:
    model = make(0)
    faults, start = _faults(), time.perf_counter()
    model.learn(steps)
    return steps / (time.perf_counter() - start), (_faults() - faults) / steps


def _engine_rate(make: Callable[[int], TD3], steps: int, n: int, tune: bool) -> tuple[float, float, float]:
    engine = StackedEngine.build(make, range(n), tune_allocator=tune)
    with _UpdateClock() as clock:
        faults, start = _faults(), time.perf_counter()
        engine.learn(steps)
        seconds = time.perf_counter() - start
    return steps * n / seconds, clock.seconds / seconds, (_faults() - faults) / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", choices=sorted(ALGOS), default="ddpg")
    parser.add_argument("--policy", default="ParamTanhPolicy", help="ParamTanhPolicy, ClassicTanhPolicy or MlpPolicy")
    parser.add_argument("--env", default="LunarLanderContinuous-v3")
    parser.add_argument("--nets", nargs="+", default=["64,64", "400,300"], help="hidden layer sizes, e.g. 64,64")
    parser.add_argument("--seeds", nargs="+", type=int, default=[1, 8, 16, 32], help="N, seeds trained together")
    parser.add_argument("--steps", type=int, default=800, help="environment steps per seed (warm-up included)")
    parser.add_argument("--warmup", type=int, default=300, help="random steps before the first update")
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument(
        "--allocator",
        choices=["tuned", "default"],
        default="tuned",
        help="tuned: glibc's malloc keeps freed memory (the engine's default), set before the first run, so that SB3 "
        "runs with it too; default: the C library's own settings for both (the engine with tune_allocator=False)",
    )
    args = parser.parse_args()
    if args.steps <= args.warmup:
        parser.error(f"--steps ({args.steps}) must exceed --warmup ({args.warmup})")
    th.set_num_threads(1)
    tune = args.allocator == "tuned"
    if tune and not keep_freed_memory():
        print("the C library is not glibc: --allocator tuned changes nothing here")
    print(
        f"{platform.processor() or platform.machine()}, torch {th.__version__}, one thread; {args.algo} {args.policy}"
    )
    print(
        f"{args.env}, batch 256, {args.steps} steps per seed of which {args.warmup} warm-up, median of {args.repeats}; "
        f"allocator: {args.allocator}"
    )
    print("SB3: one seed's steps per second. Engine: seed-steps per second (N seeds x steps / seconds), and")
    print("each seed's own steps per second; ratio: the engine's seed-steps per second over SB3's steps per second.")
    print("faults: minor page faults per step (SB3: per step of its seed; engine: per step of all N seeds together).")
    print(
        f"{'net':>9} {'N':>3} {'SB3 steps/s':>12} {'engine seed-steps/s':>20} {'per seed':>9} {'ratio':>6} "
        f"{'in update':>10} {'SB3 faults':>10} {'engine faults':>13}"
    )
    for net_text in args.nets:
        net = [int(size) for size in net_text.split(",")]
        make = _factory(args, net)
        for n in args.seeds:
            sb3, engine, share, sb3_faults, engine_faults = [], [], [], [], []
            for _ in range(args.repeats):  # side by side: SB3 then the engine, in each repeat
                rate, faults = _sb3_rate(make, args.steps)
                sb3.append(rate)
                sb3_faults.append(faults)
                rate, in_update, faults = _engine_rate(make, args.steps, n, tune)
                engine.append(rate)
                share.append(in_update)
                engine_faults.append(faults)
            base, ours = statistics.median(sb3), statistics.median(engine)
            print(
                f"{net_text:>9} {n:>3} {base:>12.1f} {ours:>20.1f} {ours / n:>9.1f} {ours / base:>6.2f} "
                f"{statistics.median(share):>9.0%} {statistics.median(sb3_faults):>10.1f} "
                f"{statistics.median(engine_faults):>13.1f}"
            )


if __name__ == "__main__":
    main()
