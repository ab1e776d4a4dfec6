"""Training throughput of DDPG with and without ``ParamActivationCallback`` (default settings), side by side.

Runs the two variants interleaved (the order alternates between repeats, so a change in machine load
hits both), each a fresh model with the same seed writing TensorBoard logs, and prints steps per
second, the ratio with/without, and the share of the run spent inside the callback.

    python benchmarks/callback_overhead.py                 # defaults: Pendulum-v1, 10000 steps, 3 repeats
    python benchmarks/callback_overhead.py --steps 20000 --repeats 5
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import tempfile
import time
from dataclasses import dataclass

import torch as th
from stable_baselines3 import DDPG

import sb3_paramact  # noqa: F401  (registers the policy names)
from sb3_paramact.common.callbacks import ParamActivationCallback


@dataclass
class Settings:
    """What to train and how often."""

    env_id: str = "Pendulum-v1"
    """Environment to train on."""
    policy: str = "ParamTanhPolicy"
    """Policy name (``ClassicTanhPolicy`` measures the smoothness-only mode)."""
    steps: int = 10_000
    """Training steps per run; with the default ``figure_freq`` this includes one smoothness episode and figure."""
    repeats: int = 3
    """Pairs of runs (one with, one without the callback)."""
    seed: int = 0
    """Seed of every model."""
    log_freq: int | None = None
    """Callback ``log_freq``; None keeps the callback's default."""
    figure_freq: int | None = None
    """Callback ``figure_freq``; None keeps the callback's default."""


class TimedCallback(ParamActivationCallback):
    """The callback, also adding up the wall time spent in its ``_on_step``."""

    seconds = 0.0

    def _on_step(self) -> bool:
        start = time.perf_counter()
        result = super()._on_step()
        self.seconds += time.perf_counter() - start
        return result


def run_once(settings: Settings, with_callback: bool, log_dir: str) -> tuple[float, float]:
    """Train one model; return (steps per second, fraction of the learn() time spent in the callback)."""
    model = DDPG(
        settings.policy,
        settings.env_id,
        policy_kwargs=dict(net_arch=[64, 64]),
        seed=settings.seed,
        tensorboard_log=log_dir,
        device="cpu",
    )
    kwargs = {k: v for k, v in (("log_freq", settings.log_freq), ("figure_freq", settings.figure_freq)) if v}
    callback = TimedCallback(**kwargs) if with_callback else None
    start = time.perf_counter()
    model.learn(settings.steps, callback=callback)
    seconds = time.perf_counter() - start
    return settings.steps / seconds, (callback.seconds / seconds if callback else 0.0)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    for field in dataclasses.fields(Settings):
        default = field.default
        kind = int if field.name not in ("env_id", "policy") else str
        parser.add_argument(f"--{field.name.replace('_', '-')}", type=kind, default=default)
    settings = Settings(**vars(parser.parse_args(argv)))
    th.set_num_threads(1)
    defaults = ParamActivationCallback()
    print(
        f"{settings.env_id}, DDPG {settings.policy} net_arch=[64, 64], {settings.steps} steps per run, one torch "
        f"thread; callback log_freq={settings.log_freq or defaults.log_freq}, "
        f"figure_freq={settings.figure_freq or defaults.figure_freq}"
    )
    print(f"{'repeat':>6} {'callback':>8} {'steps/s':>9} {'in callback':>12}")
    rates: dict[bool, list[float]] = {False: [], True: []}
    shares: list[float] = []
    with tempfile.TemporaryDirectory() as log_dir:
        for repeat in range(settings.repeats):
            for with_callback in (False, True) if repeat % 2 == 0 else (True, False):
                rate, share = run_once(settings, with_callback, log_dir)
                rates[with_callback].append(rate)
                if with_callback:
                    shares.append(share)
                shown = f"{share:.2%}" if with_callback else "-"
                print(f"{repeat:>6} {'yes' if with_callback else 'no':>8} {rate:>9.1f} {shown:>12}", flush=True)
    paired = [w / wo for w, wo in zip(rates[True], rates[False])]
    median_ratio = statistics.median(rates[True]) / statistics.median(rates[False])
    print(f"median steps/s: without {statistics.median(rates[False]):.1f}, with {statistics.median(rates[True]):.1f}")
    print(f"ratio with/without: median {median_ratio:.3f} (per pair: min {min(paired):.3f}, max {max(paired):.3f})")
    print(f"time inside the callback: median {statistics.median(shares):.2%} of learn() (max {max(shares):.2%})")


if __name__ == "__main__":
    main()
