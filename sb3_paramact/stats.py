"""Statistics of a two-variant comparison: the paper's mean +- std and improvement, and what it lacks.

The unit of independence is the training seed: the interquartile mean, its bootstrap confidence interval,
the probability of improvement and the Welch t-test all take one score per seed (its mean test reward).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy import stats as scipy_stats


@dataclass(frozen=True)
class MeanStd:
    """Mean and (population) standard deviation of a sample, as the paper's tables report them."""

    mean: float
    std: float
    n: int

    @classmethod
    def of(cls, values: Sequence[float] | np.ndarray) -> MeanStd:
        array = np.asarray(values, dtype=np.float64)
        if array.size == 0:
            return cls(math.nan, math.nan, 0)
        return cls(float(array.mean()), float(array.std()), int(array.size))


def improvement_percent(new: float, baseline: float) -> float:
    """``100 * (new - baseline) / |baseline|``: the paper's "Improvement" (positive when ``new`` is higher)."""
    if baseline == 0:
        return math.nan
    return 100.0 * (new - baseline) / abs(baseline)


def welch_p_value(a: Sequence[float] | np.ndarray, b: Sequence[float] | np.ndarray) -> float:
    """Two-sided p-value of Welch's unequal-variance t-test; NaN with fewer than two values per side."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.size < 2 or b.size < 2:
        return math.nan
    if np.ptp(a) == 0 and np.ptp(b) == 0:
        return 1.0 if a[0] == b[0] else 0.0
    return float(scipy_stats.ttest_ind(a, b, equal_var=False).pvalue)


def t_interval(values: Sequence[float] | np.ndarray, confidence: float = 0.95) -> tuple[float, float, float]:
    """``(mean, low, high)``: the Student-t confidence interval of the mean (the interval is NaN for n < 2)."""
    array = np.asarray(values, np.float64)
    mean = float(array.mean())
    if array.size < 2:
        return mean, math.nan, math.nan
    half = float(scipy_stats.t.ppf(0.5 + confidence / 2, array.size - 1) * array.std(ddof=1) / math.sqrt(array.size))
    return mean, mean - half, mean + half


def iqm(values: Sequence[float] | np.ndarray) -> float:
    """Interquartile mean of all the values: the mean of the middle 50 %.

    The definition of rliable's ``aggregate_iqm`` (scipy's 25 % ``trim_mean``: ``int(n / 4)`` values cut
    from each end), in plain numpy: the bootstrap calls it thousands of times and scipy's per-call
    overhead made the report's statistics take seconds.
    """
    ordered = np.sort(np.asarray(values, np.float64), axis=None)
    cut = int(0.25 * ordered.size)
    return float(ordered[cut : ordered.size - cut].mean())


def improvement_probability(x: np.ndarray, y: np.ndarray) -> float:
    """``P(X > Y)`` averaged over tasks (columns), ties counting one half: rliable's definition, in numpy.

    Per task this is the Mann-Whitney U statistic of ``x`` divided by ``len(x) * len(y)``, and 0.5 when
    the two columns are equal, as in ``rliable.metrics.probability_of_improvement``.
    """
    per_task = []
    for task in range(x.shape[1]):
        a, b = x[:, task], y[:, task]
        if np.array_equal(a, b):
            per_task.append(0.5)
            continue
        greater = np.count_nonzero(a[:, None] > b[None, :])
        ties = np.count_nonzero(a[:, None] == b[None, :])
        per_task.append((greater + 0.5 * ties) / (a.size * b.size))
    return float(np.mean(per_task))


@contextmanager
def _seeded_global_numpy(seed: int) -> Iterator[None]:
    """Seed numpy's global generator for the block, then restore it.

    rliable's stratified bootstrap draws its resamples from ``np.random.choice`` (the global generator) and
    ignores its ``random_state`` argument for them, so this is what makes the intervals reproducible.
    """
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def iqm_interval(
    scores: Sequence[float] | np.ndarray, reps: int = 2000, confidence: float = 0.95, seed: int = 0
) -> tuple[float, float, float]:
    """``(iqm, low, high)`` with rliable's stratified percentile bootstrap over runs (one task).

    With fewer than two runs there is no spread to resample: the interval is ``(nan, nan)``.
    """
    from rliable import library

    matrix = np.asarray(scores, np.float64).reshape(-1, 1)
    if len(matrix) < 2:
        return iqm(matrix.ravel()), math.nan, math.nan
    with _seeded_global_numpy(seed):
        point, interval = library.get_interval_estimates(
            {"x": matrix},
            lambda s: np.array([iqm(s)]),
            reps=reps,
            confidence_interval_size=confidence,
        )
    low, high = np.ravel(interval["x"])
    return float(point["x"][0]), float(low), float(high)


def probability_of_improvement(
    x: Sequence[float] | np.ndarray, y: Sequence[float] | np.ndarray, reps: int = 2000, seed: int = 0
) -> tuple[float, float, float]:
    """``(P(X > Y), low, high)``: rliable's probability that a run of X beats a run of Y, with its 95 % CI.

    Ties count one half (the Mann-Whitney U statistic divided by ``len(x) * len(y)``). With fewer than two
    runs on either side the interval is ``(nan, nan)``: one draw gives a point, not an interval.
    """
    from rliable import library

    pair = [np.asarray(x, np.float64).reshape(-1, 1), np.asarray(y, np.float64).reshape(-1, 1)]
    if min(len(pair[0]), len(pair[1])) < 2:
        return improvement_probability(*pair), math.nan, math.nan
    with _seeded_global_numpy(seed):
        point, interval = library.get_interval_estimates({"p": pair}, improvement_probability, reps=reps)
    low, high = np.ravel(interval["p"])
    return float(point["p"]), float(low), float(high)


@dataclass(frozen=True)
class Comparison:
    """Everything the report says about one environment: ``new`` (param) against ``baseline`` (classic)."""

    episode_reward: dict[str, MeanStd]
    step_reward: dict[str, MeanStd]
    episode_improvement: float
    step_improvement: float
    seed_scores: dict[str, list[float]]
    iqm: dict[str, tuple[float, float, float]]
    probability_of_improvement: tuple[float, float, float]
    welch_p: float

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def compare_variants(
    episode_rewards: dict[str, np.ndarray],
    step_rewards: dict[str, np.ndarray],
    seed_scores: dict[str, np.ndarray],
    new: str = "param",
    baseline: str = "classic",
    reps: int = 2000,
) -> Comparison:
    """Compute the report's statistics.

    :param episode_rewards: Variant -> every test episode's reward (all seeds, trials and episodes)
    :param step_rewards: Variant -> every test episode's mean step reward (episode reward / length)
    :param seed_scores: Variant -> one score per training seed (mean test episode reward of its best model)
    :param new: The variant whose improvement is reported
    :param baseline: The variant it is compared with
    :param reps: Bootstrap repetitions
    """
    episode = {v: MeanStd.of(episode_rewards[v]) for v in (new, baseline)}
    step = {v: MeanStd.of(step_rewards[v]) for v in (new, baseline)}
    return Comparison(
        episode_reward=episode,
        step_reward=step,
        episode_improvement=improvement_percent(episode[new].mean, episode[baseline].mean),
        step_improvement=improvement_percent(step[new].mean, step[baseline].mean),
        seed_scores={v: [float(s) for s in seed_scores[v]] for v in (new, baseline)},
        iqm={v: iqm_interval(seed_scores[v], reps=reps) for v in (new, baseline)},
        probability_of_improvement=probability_of_improvement(seed_scores[new], seed_scores[baseline], reps=reps),
        welch_p=welch_p_value(seed_scores[new], seed_scores[baseline]),
    )
