"""Steps per second per seed: the stacked engine at N seeds against SB3 training one seed, on one core.

For each network size, SB3 trains one seed (``DDPG(...).learn``, or SAC's, TQC's, CrossQ's) and the engine
trains N seeds of the same setting (``StackedEngine.build(...).learn``), one after the other in this process,
one torch thread. The rates are end to end: environment steps, replay buffer, exploration, updates, SB3's
logging; no evaluation callbacks. Each figure is the median of ``--repeats`` runs, and the time inside the
stacked update is shown apart, to say where the time goes. The default setting is the paper's DDPG with the
ParamTanh head on LunarLanderContinuous-v3, batch 256.

The arithmetic limit: ``torch.utils.flop_counter`` counts the matrix-product FLOPs of one stacked update (per
seed), and one large ``mm`` measures what this core does per second at best (the fastest of 15); their ratio is
the most seed-updates per second any engine could reach here, and "of limit" is how far the engine's update is
from it. The ceiling adds what no engine batches, each seed's own environment step (SB3's ``DummyVecEnv`` and
``Monitor`` around the env, timed with the actions drawn beforehand): SB3's seconds per step over the limit's
update seconds plus that step, per seed-step, is the most any engine's ratio could be here. "needs" turns it
round: with the engine's measured time outside the update, the share of the limit at which its update would have
to run for the ratio to reach ``--target`` (4 by default); over 100 %, no update could.

    python benchmarks/stacked_seeds.py                                   # [64, 64] and [400, 300], N = 1, 8, 16, 32
    python benchmarks/stacked_seeds.py --nets 64,64 --seeds 1 16 --steps 600 --repeats 3
    python benchmarks/stacked_seeds.py --algo sac --nets 64,64 zoo       # zoo: the algorithm's rl-zoo3 size
    python benchmarks/stacked_seeds.py --nets 64,64 --collection both    # batched and per-model collection
"""

from __future__ import annotations

import argparse
import platform
import resource
import statistics
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from importlib import import_module
from typing import Any

import numpy as np
import torch as th
import yaml
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from torch.utils.flop_counter import FlopCounterMode

import sb3_paramact  # noqa: F401  (registers the policy names)
from sb3_paramact.stacked import StackedEngine
from sb3_paramact.stacked.allocator import keep_freed_memory
from sb3_paramact.stacked.groups import group_class
from sb3_paramact.stacked.update import StackedGroup
from sb3_paramact.zoo.registry import hyperparams_dir

# algorithm -> (module, class); the contrib ones need the ``contrib`` extra
ALGOS: dict[str, tuple[str, str]] = {
    "ddpg": ("stable_baselines3", "DDPG"),
    "td3": ("stable_baselines3", "TD3"),
    "sac": ("stable_baselines3", "SAC"),
    "tqc": ("sb3_contrib", "TQC"),
    "crossq": ("sb3_contrib", "CrossQ"),
}
NOISED = ("ddpg", "td3")
#: The clock of the rates: ``--clock wall`` (``time.perf_counter``) or ``cpu`` (this process's CPU time, which a
#: machine shared with other jobs disturbs less).
CLOCKS: dict[str, Callable[[], float]] = {"wall": time.perf_counter, "cpu": time.process_time}
_clock: list[Callable[[], float]] = [time.perf_counter]


def _now() -> float:
    """The time on the clock that ``--clock`` chose."""
    return _clock[0]()  # the algorithms that explore with action noise (Gaussian, std 0.25, as the paper)


def _zoo_net(algo: str, env: str) -> Any:
    """The ``net_arch`` of the package's rl-zoo3 entry of ``algo`` on ``env``, or None for the algorithm's default."""
    entries = yaml.safe_load((hyperparams_dir() / f"{algo}.yml").read_text())
    return (entries.get(env) or {}).get("policy_kwargs", {}).get("net_arch")


def _factory(args: argparse.Namespace, net: Any) -> Callable[[int], OffPolicyAlgorithm]:
    module, name = ALGOS[args.algo]
    algorithm = getattr(import_module(module), name)

    def make(seed: int) -> OffPolicyAlgorithm:
        import gymnasium as gym

        settings: dict[str, Any] = {"seed": seed, "learning_starts": args.warmup, "batch_size": 256}
        if args.algo in NOISED:
            actions = gym.make(args.env).action_space.shape[0]  # type: ignore[index]
            settings["action_noise"] = NormalActionNoise(np.zeros(actions), np.full(actions, 0.25))
        if net is not None:
            settings["policy_kwargs"] = {"net_arch": net}
        return algorithm(args.policy, args.env, **settings)

    return make


class _UpdateClock:
    """Adds up the seconds spent in the stacked update's ``train`` (sampling, update, copy into the models)."""

    def __init__(self, group: type[StackedGroup]) -> None:
        self.seconds = 0.0
        self._group = group
        self._original: Any = group.train

    def __enter__(self) -> _UpdateClock:
        clock, original = self, self._original

        def timed(group: StackedGroup, *args: Any, **kwargs: Any) -> None:
            start = _now()
            original(group, *args, **kwargs)
            clock.seconds += _now() - start

        self._group.train = timed  # type: ignore[method-assign,assignment]
        return self

    def __exit__(self, *exc: object) -> None:
        self._group.train = self._original  # type: ignore[method-assign]


@contextmanager
def _counting(group: type[StackedGroup], counts: list[int]) -> Iterator[None]:
    """Count the FLOPs of each call of ``group.train`` into ``counts``."""
    original: Any = group.train

    def counted(self: StackedGroup, *args: Any, **kwargs: Any) -> None:
        with FlopCounterMode(display=False) as mode:
            original(self, *args, **kwargs)
        counts.append(mode.get_total_flops())

    group.train = counted  # type: ignore[method-assign]
    try:
        yield
    finally:
        group.train = original  # type: ignore[method-assign]


def update_flops(make: Callable[[int], OffPolicyAlgorithm], warmup: int, updates: int = 6) -> float:
    """The matrix-product FLOPs of one seed's update, averaged over ``updates`` gradient steps (a policy delay)."""
    group, counts = group_class(make(0)), list[int]()
    engine = StackedEngine.build(make, [0])
    with _counting(group, counts):
        engine.learn(warmup + updates)
    return sum(counts) / max(len(counts), 1)


def matmul_rate(size: int = 1024, repeats: int = 15) -> float:
    """FLOPs per second of one ``size`` x ``size`` float32 ``mm`` on this thread: the fastest of ``repeats``, since a
    limit is what the core does at best (a busy spell of the machine only slows a run down)."""
    a, b = th.randn(size, size), th.randn(size, size)
    th.mm(a, b)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        th.mm(a, b)
        times.append(time.perf_counter() - start)
    return 2 * size**3 / min(times)


def env_step_seconds(model: OffPolicyAlgorithm, steps: int = 2000) -> float:
    """Seconds per step of one model's own environment (``model.env``: SB3's ``DummyVecEnv`` and ``Monitor``), with
    actions drawn beforehand, so that only the step is timed (median of five runs of ``steps // 5``)."""
    env = model.get_env()
    assert env is not None
    env.reset()
    space = env.action_space
    chunk = max(steps // 5, 1)
    times = []
    for _ in range(5):
        actions = [np.array([space.sample()]) for _ in range(chunk)]
        start = _now()
        for action in actions:
            env.step(action)  # DummyVecEnv resets an ended episode itself, as in learn
        times.append((_now() - start) / chunk)
    env.close()
    return statistics.median(times)


def updates_per_step(model: OffPolicyAlgorithm, steps: int, warmup: int) -> float:
    """The gradient steps per environment step of a run of ``steps`` steps, ``warmup`` of them random."""
    frequency = model.train_freq.frequency  # type: ignore[union-attr]
    return (steps - warmup) // frequency * model.gradient_steps / steps


def least_seconds_per_step(model: OffPolicyAlgorithm, steps: int, warmup: int, limit: float, env_s: float) -> float:
    """The seconds per seed-step below which no engine goes here: ``limit`` seed-updates per second for the
    updates that ``steps`` steps with ``warmup`` of them random make, and ``env_s`` per environment step."""
    return updates_per_step(model, steps, warmup) / limit + env_s


def needed_share_of_limit(target: float, base: float, outside_s: float, updates: float, limit: float) -> float:
    """The share of the arithmetic limit at which the update must run for the engine's ratio to reach ``target``,
    with the rest of its work at ``outside_s`` seconds per seed-step; inf where that rest alone is too slow.

    :param base: SB3's steps per second
    :param updates: Gradient steps per environment step (:func:`updates_per_step`)
    :param limit: The arithmetic limit, seed-updates per second
    """
    left = 1 / (target * base) - outside_s  # seconds per seed-step left for the update
    return updates / (limit * left) if left > 0 else float("inf")


def _faults() -> int:
    """Minor page faults of this process so far (pages the kernel mapped in on first touch)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt


def _sb3_rate(make: Callable[[int], OffPolicyAlgorithm], steps: int) -> tuple[float, float]:
    model = make(0)
    faults, start = _faults(), _now()
    model.learn(steps)
    return steps / (_now() - start), (_faults() - faults) / steps


def _engine_rate(
    make: Callable[[int], OffPolicyAlgorithm], steps: int, n: int, tune: bool, batched: bool = True
) -> tuple[float, float, float, float]:
    """The engine's seed-steps per second, its share of time in the update, faults per step, update seconds.

    :param batched: The engine's ``batched_collection`` (False: SB3's per-model code after the stacked pass)
    """
    engine = StackedEngine.build(make, range(n), tune_allocator=tune, batched_collection=batched)
    with _UpdateClock(group_class(engine.models[0])) as clock:
        faults, start = _faults(), _now()
        engine.learn(steps)
        seconds = _now() - start
    return steps * n / seconds, clock.seconds / seconds, (_faults() - faults) / steps, clock.seconds


def _nets(args: argparse.Namespace) -> list[tuple[str, str, Any]]:
    """Each ``--nets`` entry as (its text, its label, the ``net_arch`` it gives; None for the algorithm's default)."""
    nets: list[tuple[str, str, Any]] = []
    for text in args.nets:
        if text == "zoo":
            net = _zoo_net(args.algo, args.env)
            nets.append((text, f"zoo: {net if net is not None else 'the algorithm default'}", net))
        else:
            nets.append((text, text, [int(size) for size in text.split(",")]))
    return nets


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", choices=sorted(ALGOS), default="ddpg")
    parser.add_argument("--policy", default="ParamTanhPolicy", help="ParamTanhPolicy, ClassicTanhPolicy or MlpPolicy")
    parser.add_argument("--env", default="LunarLanderContinuous-v3")
    parser.add_argument(
        "--nets",
        nargs="+",
        default=["64,64", "400,300"],
        help="hidden layer sizes, e.g. 64,64; zoo: the package's rl-zoo3 entry of --algo on --env (or the "
        "algorithm's default where it sets none)",
    )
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
    parser.add_argument(
        "--collection",
        choices=["batched", "per-model", "both"],
        default="batched",
        help="the engine's collection: batched (its default, batched_collection=True), per-model (SB3's per-model "
        "code after the stacked pass, batched_collection=False), or both, one after the other in each repeat",
    )
    parser.add_argument(
        "--clock",
        choices=sorted(CLOCKS),
        default="wall",
        help="wall: elapsed seconds; cpu: this process's CPU seconds (steadier where other jobs share the cores)",
    )
    parser.add_argument(
        "--target", type=float, default=4.0, help="the ratio that the needs column is worked out for (default 4)"
    )
    return parser


#: The engine's ``batched_collection`` for each ``--collection``.
COLLECTIONS: dict[str, tuple[bool, ...]] = {"batched": (True,), "per-model": (False,), "both": (True, False)}


@dataclass(frozen=True)
class Bounds:
    """What limits one network's rows: the seconds per seed-step no engine goes below, the gradient steps per
    environment step, the arithmetic limit (seed-updates per second) and the ratio asked for (``--target``)."""

    floor_s: float
    updates: float
    limit: float
    target: float


def _share(share: float) -> str:
    return "none" if share == float("inf") else f"{share:.0%}"


def _row(
    text: str, n: int, label: str, base: float, bounds: Bounds, runs: list[tuple[float, float, float, float]]
) -> float:
    """Print one table row from the engine's ``runs`` (rate, update share, of limit, faults) and SB3's median rate
    ``base``; returns the engine's median rate. "outside ms": milliseconds per seed-step outside the update
    (collection, mostly), the median over the runs; "needs": the share of the limit at which the update would
    have to run, with that outside time, for the ratio to reach the target."""
    ours = statistics.median(run[0] for run in runs)
    outside = statistics.median((1 - run[1]) / run[0] for run in runs)
    needs = needed_share_of_limit(bounds.target, base, outside, bounds.updates, bounds.limit)
    print(
        f"{text:>9} {n:>3} {label:>10} {base:>12.1f} {ours:>20.1f} {ours / n:>9.1f} {ours / base:>6.2f} "
        f"{1 / (base * bounds.floor_s):>8.2f} {statistics.median(run[1] for run in runs):>9.0%} "
        f"{outside * 1e3:>11.3f} {statistics.median(run[2] for run in runs):>8.0%} {_share(needs):>6} "
        f"{statistics.median(run[3] for run in runs):>13.1f}"
    )
    return ours


def main() -> None:
    parser = _parser()
    args = parser.parse_args()
    if args.target <= 0:
        parser.error(f"--target must be above 0, got {args.target}")
    if args.steps <= args.warmup:
        parser.error(f"--steps ({args.steps}) must exceed --warmup ({args.warmup})")
    bad = [text for text in args.nets if text != "zoo" and not all(p.isdigit() for p in text.split(","))]
    if bad:
        parser.error(f"--nets takes sizes such as 64,64 or zoo; got {bad}")
    th.set_num_threads(1)
    _clock[0] = CLOCKS[args.clock]
    tune = args.allocator == "tuned"
    if tune and not keep_freed_memory():
        print("the C library is not glibc: --allocator tuned changes nothing here")
    rate = matmul_rate()
    print(
        f"{platform.processor() or platform.machine()}, torch {th.__version__}, one thread; {args.algo} {args.policy}"
    )
    print(
        f"{args.env}, batch 256, {args.steps} steps per seed of which {args.warmup} warm-up, median of {args.repeats}; "
        f"allocator: {args.allocator}; clock: {args.clock}; one 1024x1024 mm: {rate / 1e9:.1f} GFLOP/s"
    )
    print("SB3: one seed's steps per second. Engine: seed-steps per second (N seeds x steps / seconds), and")
    print("each seed's own steps per second; ratio: the engine's seed-steps per second over SB3's steps per second.")
    print("outside ms: the engine's milliseconds per seed-step outside the update (collection, mostly).")
    print("of limit: the engine's seed-updates per second inside the update over the arithmetic limit (see --help).")
    print("ceiling: the most any engine's ratio could be here, from the limit and the env's own step (see --help).")
    print(
        f"needs: the share of the limit the update would need, with this outside time, for a ratio of {args.target:g} "
        "(over 100 %: none can; none: the outside time alone is too slow)."
    )
    print("faults: minor page faults per step (SB3: per step of its seed; engine: per step of all N seeds together).")
    collections = COLLECTIONS[args.collection]
    for text, label, net in _nets(args):
        make = _factory(args, net)
        flops = update_flops(make, args.warmup)
        limit = rate / flops
        model = make(0)  # one model's env and train settings
        env_s = env_step_seconds(model)
        floor_s = least_seconds_per_step(model, args.steps, args.warmup, limit, env_s)
        bounds = Bounds(floor_s, updates_per_step(model, args.steps, args.warmup), limit, args.target)
        print(f"{label}: {flops / 1e6:.2f} MFLOP of matrix products per seed-update; limit {limit:.0f} seed-updates/s")
        print(
            f"{'':>9} the env's own step: {env_s * 1e3:.3f} ms; "
            f"no engine goes below {floor_s * 1e3:.3f} ms per seed-step"
        )
        print(
            f"{'net':>9} {'N':>3} {'collection':>10} {'SB3 steps/s':>12} {'engine seed-steps/s':>20} {'per seed':>9} "
            f"{'ratio':>6} {'ceiling':>8} {'in update':>10} {'outside ms':>11} {'of limit':>9} {'needs':>6} "
            f"{'engine faults':>13}"
        )
        for n in args.seeds:
            sb3, sb3_faults = [], []
            runs: dict[bool, list[tuple[float, float, float, float]]] = {flag: [] for flag in collections}
            for _ in range(args.repeats):  # side by side: SB3 then the engine (each collection), in each repeat
                steps_per_second, faults = _sb3_rate(make, args.steps)
                sb3.append(steps_per_second)
                sb3_faults.append(faults)
                for flag in collections:
                    engine_rate, in_update, faults, update_seconds = _engine_rate(make, args.steps, n, tune, flag)
                    of_limit = n * (args.steps - args.warmup) / update_seconds / limit
                    runs[flag].append((engine_rate, in_update, of_limit, faults))
            base = statistics.median(sb3)
            rates = {
                flag: _row(text, n, "batched" if flag else "per-model", base, bounds, runs[flag])
                for flag in collections
            }
            gain = f"; batched over per-model: {rates[True] / rates[False]:.2f}x" if len(rates) == 2 else ""
            print(f"{'':>14}SB3 faults per step: {statistics.median(sb3_faults):.1f}{gain}")


if __name__ == "__main__":
    main()
