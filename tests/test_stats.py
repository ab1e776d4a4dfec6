"""The comparison statistics against values computed by hand."""

import math

import numpy as np
import pytest

from sb3_paramact.stats import (
    MeanStd,
    compare_variants,
    improvement_percent,
    improvement_probability,
    iqm,
    iqm_interval,
    probability_of_improvement,
    t_interval,
    welch_p_value,
)


def test_mean_std_is_population_std() -> None:
    result = MeanStd.of([1.0, 2.0, 3.0, 4.0])
    assert result.mean == 2.5 and result.n == 4
    assert result.std == pytest.approx(math.sqrt(1.25))


def test_improvement_matches_paper_table() -> None:
    # The paper's Pendulum column: -268.39 vs -269.20 is a 0.30 % improvement.
    assert improvement_percent(-268.39, -269.20) == pytest.approx(0.30, abs=0.005)
    assert improvement_percent(140.69, 114.25) == pytest.approx(23.14, abs=0.01)
    assert math.isnan(improvement_percent(1.0, 0.0))


def test_iqm_by_hand() -> None:
    # 8 values: the middle 50 % are the 3rd to 6th smallest.
    values = [10.0, 1.0, 7.0, 3.0, 100.0, 5.0, -50.0, 6.0]
    assert iqm(values) == pytest.approx(np.mean([3.0, 5.0, 6.0, 7.0]))


def test_iqm_interval_contains_point_and_is_reproducible() -> None:
    scores = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]
    point, low, high = iqm_interval(scores, reps=500)
    assert point == pytest.approx(4.5)
    assert low <= point <= high and low >= 1.0 and high <= 8.0
    assert iqm_interval(scores, reps=500) == (point, low, high)


def test_probability_of_improvement_by_hand() -> None:
    # x beats y in 3 of the 4 pairs; one tie counts half: (x=2 vs y=2).
    x, y = [2.0, 3.0], [1.0, 2.0]
    point, low, high = probability_of_improvement(x, y, reps=200)
    assert point == pytest.approx((1 + 0.5 + 1 + 1) / 4)
    assert 0.0 <= low <= point <= high <= 1.0
    assert probability_of_improvement([5.0, 6.0], [1.0, 2.0], reps=200)[0] == 1.0


def test_one_seed_gives_a_point_and_no_interval() -> None:
    point, low, high = iqm_interval([45.8], reps=200)
    assert point == 45.8 and math.isnan(low) and math.isnan(high)
    p, low, high = probability_of_improvement([45.8], [-19.8, 3.0], reps=200)
    assert p == 1.0 and math.isnan(low) and math.isnan(high)
    p, low, high = probability_of_improvement([1.0, 2.0], [0.0, 3.0], reps=200)
    assert p == 0.5 and 0.0 <= low <= high <= 1.0


def test_welch_by_hand() -> None:
    a, b = np.array([1.0, 2.0, 3.0, 4.0]), np.array([2.0, 4.0, 6.0, 8.0, 10.0])
    va, vb = a.var(ddof=1) / a.size, b.var(ddof=1) / b.size
    t = (a.mean() - b.mean()) / math.sqrt(va + vb)
    dof = (va + vb) ** 2 / (va**2 / (a.size - 1) + vb**2 / (b.size - 1))
    from scipy import stats

    assert welch_p_value(a, b) == pytest.approx(2 * stats.t.sf(abs(t), dof))
    assert math.isnan(welch_p_value([1.0], [2.0, 3.0]))
    assert welch_p_value([1.0, 1.0], [1.0, 1.0]) == 1.0


def test_t_interval_by_hand() -> None:
    mean, low, high = t_interval([1.0, 2.0, 3.0])
    half = 4.302652729911275 * 1.0 / math.sqrt(3)  # t_{0.975, 2} * s / sqrt(n)
    assert (mean, low, high) == pytest.approx((2.0, 2.0 - half, 2.0 + half))


def test_compare_variants() -> None:
    episodes = {"param": np.array([-100.0, -120.0, -110.0, -130.0]), "classic": np.array([-150.0, -140.0, -160.0])}
    steps = {"param": episodes["param"] / 200, "classic": episodes["classic"] / 200}
    seeds = {"param": np.array([-110.0, -120.0]), "classic": np.array([-145.0, -155.0])}
    result = compare_variants(episodes, steps, seeds, reps=200)
    assert result.episode_reward["param"].mean == -115.0
    assert result.episode_improvement == pytest.approx(100 * (-115.0 + 150.0) / 150.0)
    assert result.step_improvement == pytest.approx(result.episode_improvement)
    assert result.probability_of_improvement[0] == 1.0
    assert result.seed_scores["classic"] == [-145.0, -155.0]
    assert set(result.to_dict()) >= {"episode_reward", "iqm", "welch_p"}


@pytest.mark.parametrize("runs", [1, 3, 5, 8, 10])
def test_numpy_statistics_equal_rliables_metrics(runs: int) -> None:
    from rliable import metrics

    rng = np.random.default_rng(runs)
    for tasks in (1, 3):
        x = rng.integers(0, 4, size=(runs, tasks)).astype(np.float64)  # small integers: many ties
        y = rng.integers(0, 4, size=(runs + 1, tasks)).astype(np.float64)
        assert iqm(x) == pytest.approx(metrics.aggregate_iqm(x), rel=1e-12)
        assert improvement_probability(x, y) == pytest.approx(metrics.probability_of_improvement(x, y), rel=1e-12)
        assert improvement_probability(x, x) == 0.5


def test_intervals_equal_those_of_rliables_own_metrics() -> None:
    from rliable import library, metrics

    x, y = np.array([3.0, -1.0, 4.5, 2.0, 2.0]), np.array([1.0, 2.0, 0.5, 2.0, -3.0])
    expected = []
    for func, data in (
        (lambda s: np.array([metrics.aggregate_iqm(s)]), {"x": x.reshape(-1, 1)}),
        (metrics.probability_of_improvement, {"x": [x.reshape(-1, 1), y.reshape(-1, 1)]}),
    ):
        np.random.seed(0)
        point, interval = library.get_interval_estimates(data, func, reps=300)
        expected.append((float(np.ravel(point["x"])[0]), *map(float, np.ravel(interval["x"]))))
    assert iqm_interval(x, reps=300) == pytest.approx(expected[0], rel=1e-12)
    assert probability_of_improvement(x, y, reps=300) == pytest.approx(expected[1], rel=1e-12)
