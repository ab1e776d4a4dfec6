"""The comparison statistics against values computed by hand."""

import itertools
import math

import numpy as np
import pytest

from sb3_paramact.experiments.stats import (
    BootstrapInterval,
    MeanStd,
    compare_variants,
    detectable_difference,
    format_decimals,
    holm,
    improvement_percent,
    improvement_probability,
    iqm,
    iqm_interval,
    paired_detectable_difference,
    paired_seeds_needed,
    pooled_sd_interval,
    probability_of_improvement,
    sd_interval,
    seeds_needed,
    stable_decimals,
    t_interval,
    welch_interval,
    welch_p_value,
    welch_se_df,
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
    point, low, high, _ = iqm_interval(scores, reps=500)
    assert point == pytest.approx(4.5)
    assert low <= point <= high and low >= 1.0 and high <= 8.0
    assert iqm_interval(scores, reps=500) == (point, low, high, _)


def test_probability_of_improvement_by_hand() -> None:
    # x beats y in 3 of the 4 pairs; one tie counts half: (x=2 vs y=2).
    x, y = [2.0, 3.0], [1.0, 2.0]
    point, low, high, _ = probability_of_improvement(x, y, reps=200)
    assert point == pytest.approx((1 + 0.5 + 1 + 1) / 4)
    assert 0.0 <= low <= point <= high <= 1.0
    assert probability_of_improvement([5.0, 6.0], [1.0, 2.0], reps=200)[0] == 1.0


def test_one_seed_gives_a_point_and_no_interval() -> None:
    point, low, high, _ = iqm_interval([45.8], reps=200)
    assert point == 45.8 and math.isnan(low) and math.isnan(high)
    p, low, high, _ = probability_of_improvement([45.8], [-19.8, 3.0], reps=200)
    assert p == 1.0 and math.isnan(low) and math.isnan(high)
    p, low, high, _ = probability_of_improvement([1.0, 2.0], [0.0, 3.0], reps=200)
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


def test_the_enumerated_bootstrap_is_the_distribution_of_every_resample() -> None:
    # 4 values: all 4**4 index tuples are equally likely; their IQMs are the bootstrap distribution.
    scores = np.array([3.0, -1.0, 4.5, 2.0])
    values = np.sort([iqm(scores[list(i)]) for i in itertools.product(range(4), repeat=4)])
    point, low, high, error = iqm_interval(scores)
    assert (point, error) == (iqm(scores), 0.0)
    assert low == values[math.ceil(0.025 * values.size) - 1] and high == values[math.ceil(0.975 * values.size) - 1]
    x, y = np.array([2.0, 0.0, 1.0]), np.array([1.0, -1.0, 0.5])
    draws = [
        improvement_probability(x[list(i)].reshape(-1, 1), y[list(j)].reshape(-1, 1))
        for i in itertools.product(range(3), repeat=3)
        for j in itertools.product(range(3), repeat=3)
    ]
    ordered = np.sort(draws)
    assert probability_of_improvement(x, y)[1:] == (
        ordered[math.ceil(0.025 * ordered.size) - 1],
        ordered[math.ceil(0.975 * ordered.size) - 1],
        0.0,
    )


def test_the_monte_carlo_bootstrap_agrees_with_the_enumerated_one_within_its_error() -> None:
    scores = np.array([191.8, 130.1, 156.7, 186.0, 132.9])
    exact = iqm_interval(scores)
    sampled = iqm_interval(scores, reps=50_000, seed=3)
    assert abs(sampled.low - exact.low) <= sampled.error and abs(sampled.high - exact.high) <= sampled.error


def test_printed_bootstrap_ends_move_at_most_one_in_their_last_digit_between_bootstrap_seeds() -> None:
    rng = np.random.default_rng(7)
    for n in (9, 12, 20):  # beyond enumeration: Monte-Carlo bootstraps
        a, b = rng.normal(150.0, 30.0, n), rng.normal(140.0, 30.0, n)
        for kind in ("iqm", "p"):
            first = iqm_interval(a) if kind == "iqm" else probability_of_improvement(a, b)
            decimals = stable_decimals(first, 2)
            assert decimals >= 0  # errors here are below 1 (IQM) and 0.01 (P): at least whole numbers
            for seed in (1, 2, 3, 4):
                again = iqm_interval(a, seed=seed) if kind == "iqm" else probability_of_improvement(a, b, seed=seed)
                assert abs(again.low - first.low) <= first.error and abs(again.high - first.high) <= first.error
                for end, end_again in zip(first[1:3], again[1:3]):
                    units = abs(round(end_again, decimals) - round(end, decimals)) * 10**decimals
                    assert units <= 1 + 1e-6, (kind, n, seed, end, end_again, decimals)


def test_stable_decimals_keep_the_digits_the_monte_carlo_error_moves_by_at_most_one() -> None:
    assert stable_decimals(BootstrapInterval(1.0, 0.5, 2.0, 0.0), 2) == 2
    assert stable_decimals(BootstrapInterval(1.0, 0.456, 2.0, 0.004), 2) == 2  # 0.452..0.460: 0.45 or 0.46
    assert stable_decimals(BootstrapInterval(1.0, 0.456, 2.0, 0.01 + 1e-17), 2) == 2  # one unit, float noise
    assert stable_decimals(BootstrapInterval(1.0, 0.46, 2.0, 0.02), 2) == 1  # 0.44..0.48: 0.4 or 0.5
    assert stable_decimals(BootstrapInterval(1.0, 158.6, 170.0, 0.5), 2) == 0  # 158.1..159.1: 158 or 159
    assert stable_decimals(BootstrapInterval(1.0, 158.6, 170.0, 3.0), 2) == -1  # 155.6..161.6: 160
    assert format_decimals(158.6, -1) == "160" and format_decimals(0.456, 2) == "0.46"
    assert stable_decimals(BootstrapInterval(1.0, math.nan, math.nan, math.nan), 4) == 4
    assert stable_decimals(BootstrapInterval(1.0, 0.0, 1.0, math.inf), 2) == -10


def test_an_end_near_a_rounding_boundary_keeps_the_interval_digits_and_the_exact_point() -> None:
    # LunarLander's P(param better) at 15 seeds per variant: the low end 0.347 lies within its error of
    # 0.345 and 0.35, which once collapsed the printed interval to "1 [0, 1]".
    interval = BootstrapInterval(0.56, 0.3466666666666667, 0.7733333333333333, 0.004444444444444473)
    decimals = stable_decimals(interval, 2)
    assert decimals == 2
    assert [format_decimals(v, decimals) for v in interval[:3]] == ["0.56", "0.35", "0.77"]


def test_welch_interval_by_hand() -> None:
    from scipy import stats

    a, b = np.array([1.0, 2.0, 3.0, 4.0]), np.array([2.0, 4.0, 6.0, 8.0, 10.0])
    se, df = welch_se_df(a, b)
    assert se == pytest.approx(math.sqrt(a.var(ddof=1) / 4 + b.var(ddof=1) / 5))
    difference, low, high = welch_interval(a, b)
    half = stats.t.ppf(0.975, df) * se
    assert (difference, low, high) == pytest.approx((-3.5, -3.5 - half, -3.5 + half))
    # The interval and the Welch test agree: the 1 - p interval has zero at its end.
    p = welch_p_value(a, b)
    assert welch_interval(a, b, 1 - p)[2] == pytest.approx(0.0, abs=1e-9)


def test_detectable_difference_is_exact_for_the_t_statistic() -> None:
    # At the detectable difference a simulated Welch test of these sds and counts has 80 % power.
    a, b = np.array([220.3, 154.0, 191.1, 128.2, 155.3]), np.array([191.8, 130.1, 156.7, 186.0, 132.9])
    detectable = detectable_difference(a, b)
    se, df = welch_se_df(a, b)
    assert detectable / se > 1.96 + 0.8416  # larger than the normal approximation
    from scipy import stats

    critical = stats.t.ppf(0.975, df)
    t = stats.nct.rvs(df, detectable / se, size=200_000, random_state=0)
    assert np.mean(np.abs(t) > critical) == pytest.approx(0.8, abs=0.005)
    assert math.isnan(detectable_difference([1.0], [1.0, 2.0]))


def test_seeds_needed_is_the_smallest_count_with_the_power() -> None:
    from scipy import stats

    def power(n: int, sd: float, difference: float) -> float:
        critical = stats.t.ppf(0.975, 2 * n - 2)
        return float(stats.nct.sf(critical, 2 * n - 2, difference / (sd * math.sqrt(2 / n))))

    for sd, difference in ((32.6, 26.4), (41.1, 42.3), (1.0, 3.0)):
        n = seeds_needed(sd, difference)
        assert power(n, sd, difference) >= 0.8 > power(n - 1, sd, difference) - 1e-3
    assert seeds_needed(10.0, -20.0) == seeds_needed(10.0, 20.0)
    assert seeds_needed(100.0, 1e-6) > 1e16  # at once, not by counting


def test_the_paired_detectable_difference_is_exact_for_the_paired_t_statistic() -> None:
    # At the detectable difference a simulated paired t test of these differences has 80 % power.
    from scipy import stats

    a, b = np.array([0.013, 0.011, 0.016, 0.012, 0.014, 0.010]), np.array([0.012, 0.012, 0.013, 0.011, 0.015, 0.011])
    detectable = paired_detectable_difference(a, b)
    se = np.std(a - b, ddof=1) / math.sqrt(a.size)
    t = stats.nct.rvs(a.size - 1, detectable / se, size=200_000, random_state=0)
    assert np.mean(np.abs(t) > stats.t.ppf(0.975, a.size - 1)) == pytest.approx(0.8, abs=0.005)
    assert paired_detectable_difference(a, np.append(b, 9.0)) == detectable  # the shorter side sets the pairs
    assert paired_detectable_difference([1.0, 2.0], [0.0, 2.5]) > 0  # one degree of freedom
    assert math.isnan(paired_detectable_difference([1.0], [1.0, 2.0]))


def test_paired_seeds_needed_is_the_smallest_count_of_pairs_with_the_power() -> None:
    from scipy import stats

    def power(n: int, sd: float, difference: float) -> float:
        critical = stats.t.ppf(0.975, n - 1)
        return float(stats.nct.sf(critical, n - 1, difference / (sd / math.sqrt(n))))

    for sd, difference in ((0.0032, 0.0025), (41.1, 42.3), (1.0, 3.0)):
        n = paired_seeds_needed(sd, difference)
        assert power(n, sd, difference) >= 0.8 > power(n - 1, sd, difference) - 1e-3
    assert paired_seeds_needed(10.0, -20.0) == paired_seeds_needed(10.0, 20.0)
    assert paired_seeds_needed(1.0, 1.0) < seeds_needed(math.sqrt(2), 1.0)  # half the variance of a difference


def test_sd_interval_is_the_chi_square_interval() -> None:
    from scipy import stats

    values = np.array([1.0, 3.0, 2.0, 6.0, 4.0])
    sd, low, high = sd_interval(values)
    assert sd == pytest.approx(np.std(values, ddof=1))
    assert low == pytest.approx(sd * math.sqrt(4 / stats.chi2.ppf(0.975, 4)))
    assert high == pytest.approx(sd * math.sqrt(4 / stats.chi2.ppf(0.025, 4)))
    assert all(math.isnan(x) for x in sd_interval([1.0]))


def test_pooled_sd_interval_is_the_chi_square_interval() -> None:
    from scipy import stats

    a, b = np.array([1.0, 3.0, 2.0, 6.0]), np.array([0.0, 4.0, 2.0])
    sd, low, high = pooled_sd_interval(a, b)
    assert sd**2 == pytest.approx((3 * a.var(ddof=1) + 2 * b.var(ddof=1)) / 5)
    assert low**2 == pytest.approx(5 * sd**2 / stats.chi2.ppf(0.975, 5))
    assert high**2 == pytest.approx(5 * sd**2 / stats.chi2.ppf(0.025, 5))


def test_holm_by_hand() -> None:
    # Sorted 0.01, 0.03, 0.04: times 3, 2, 1, made monotone; NaN is left out of the family.
    assert holm([0.04, 0.01, math.nan, 0.03]) == pytest.approx([0.06, 0.03, math.nan, 0.06], nan_ok=True)
    assert holm([0.5, 0.9]) == [1.0, 1.0]
