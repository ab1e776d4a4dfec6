"""The stacked engine's per-seed switch of numpy's global random state: the memory copy against numpy's own API.

:class:`~sb3_paramact.stacked.streams.SeedStreams` puts a seed's numpy and torch states in place around each
piece of that seed's work. This times one switch (restore, then keep) with the fast path (the generator's C state
copied as memory, see the module's docstring) and with numpy's ``get_state``/``set_state``, side by side, and
checks that both leave the same draws. The file imports only numpy, torch and the streams module, so it runs in
a virtual environment that holds just those (to check the fast path against another numpy version).

    python benchmarks/numpy_streams.py                    # 16 seeds, 2000 rounds, 5 repeats
    python benchmarks/numpy_streams.py --seeds 32 --rounds 500
"""

from __future__ import annotations

import argparse
import importlib.util
import platform
import statistics
import sys
import time
from pathlib import Path
from types import ModuleType

import numpy as np
import torch as th


def load_streams() -> ModuleType:
    """``sb3_paramact/stacked/streams.py`` by its path: the package's ``__init__`` would import SB3."""
    path = Path(__file__).resolve().parents[1] / "sb3_paramact" / "stacked" / "streams.py"
    spec = importlib.util.spec_from_file_location("streams", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["streams"] = module
    spec.loader.exec_module(module)
    return module


def draws(streams: ModuleType, fast: bool, seeds: int, rounds: int) -> tuple[float, list[float]]:
    """Seconds per switch over ``rounds`` x ``seeds`` switches, and what the seeds drew (one normal each)."""
    cls = streams.SeedStreams
    original = cls._fast_offsets
    if not fast:
        cls._fast_offsets = staticmethod(lambda rs: None)
    try:
        s = cls()
        for seed in range(seeds):
            np.random.seed(seed)
            th.manual_seed(seed)
            s.capture()
        drawn: list[float] = []
        start = time.perf_counter()
        for _ in range(rounds):
            for i in range(seeds):
                with s.active(i):
                    drawn.append(float(np.random.normal()))
        seconds = (time.perf_counter() - start) / (rounds * seeds)
    finally:
        cls._fast_offsets = original
    return seconds, drawn


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    parser.add_argument("--seeds", type=int, default=16)
    parser.add_argument("--rounds", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    th.set_num_threads(1)
    streams = load_streams()
    probe = streams._probe_gauss(streams._singleton())
    print(f"numpy {np.__version__}, torch {th.__version__}, {platform.machine()}, Python {platform.python_version()}")
    print(f"fast path available: {probe is not None} (Gaussian cache at offsets {probe})")
    times: dict[bool, list[float]] = {True: [], False: []}
    results: dict[bool, list[float]] = {}
    for _ in range(args.repeats):
        for fast in (True, False):  # alternating, so that drift hits both
            seconds, drawn = draws(streams, fast, args.seeds, args.rounds)
            times[fast].append(seconds)
            results[fast] = drawn
    same = results[True] == results[False]
    fast_us, api_us = (statistics.median(times[f]) * 1e6 for f in (True, False))
    print(f"{args.seeds} seeds x {args.rounds} rounds, median of {args.repeats} repeats")
    print("| path | microseconds per switch |\n|---|---|")
    print(f"| memory copy | {fast_us:.1f} |\n| get_state/set_state | {api_us:.1f} |")
    print(f"ratio (API / copy): {api_us / fast_us:.2f}x; the same draws: {same}")
    if not same:
        raise SystemExit("the two paths drew different numbers")


if __name__ == "__main__":
    main()
