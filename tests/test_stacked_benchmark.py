"""The arithmetic that ``benchmarks/stacked_seeds.py`` prints beside its measurements: the floor and the needs."""

import importlib.util
import math
import sys
from pathlib import Path
from types import ModuleType

import pytest

BENCHMARK = Path(__file__).resolve().parents[1] / "benchmarks" / "stacked_seeds.py"


@pytest.fixture(scope="module")
def bench() -> ModuleType:
    spec = importlib.util.spec_from_file_location("stacked_seeds_benchmark", BENCHMARK)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclass looks its module up by name
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize(
    ("base", "outside_s", "updates", "limit", "target"),
    [(562.5, 0.303e-3, 0.625, 3650.0, 4.0), (435.0, 0.355e-3, 0.625, 3168.0, 4.0), (200.0, 1e-3, 1.0, 900.0, 2.5)],
)
def test_an_update_at_the_needed_share_of_the_limit_gives_the_target_ratio(
    bench: ModuleType, base: float, outside_s: float, updates: float, limit: float, target: float
) -> None:
    share = bench.needed_share_of_limit(target, base, outside_s, updates, limit)
    assert share > 0
    seconds_per_seed_step = outside_s + updates / (limit * share)  # the update at that share of the limit
    assert 1 / (base * seconds_per_seed_step) == pytest.approx(target, rel=1e-12)


def test_the_needs_are_none_where_the_time_outside_the_update_alone_is_too_slow(bench: ModuleType) -> None:
    # 4x SB3's 500 steps/s leaves 0.5 ms per seed-step: 0.5 ms outside the update leaves nothing for it
    assert math.isinf(bench.needed_share_of_limit(4.0, 500.0, 0.5e-3, 0.625, 3650.0))
    assert math.isinf(bench.needed_share_of_limit(4.0, 500.0, 0.6e-3, 0.625, 3650.0))
    assert bench._share(math.inf) == "none" and bench._share(1.11) == "111%"


def test_the_floor_counts_the_updates_a_run_makes(bench: ModuleType) -> None:
    class Model:
        train_freq = type("Freq", (), {"frequency": 2})()
        gradient_steps = 3

    # 800 steps, 300 random: 250 rollouts of 2 steps, 3 updates each, over 800 steps
    assert bench.updates_per_step(Model(), 800, 300) == pytest.approx(750 / 800)
    floor = bench.least_seconds_per_step(Model(), 800, 300, 1000.0, 1e-4)
    assert floor == pytest.approx(750 / 800 / 1000.0 + 1e-4)
