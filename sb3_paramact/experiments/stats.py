"""Statistics of a two-variant comparison: the paper's mean +- std and improvement, and what it lacks.

The unit of independence is the training seed: the interquartile mean, its bootstrap confidence interval,
the probability of improvement and the Welch t-test all take one score per seed (its mean test reward).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from functools import lru_cache
from itertools import combinations_with_replacement
from typing import Any, NamedTuple

import numpy as np
from scipy import stats as scipy_stats
from scipy.optimize import brentq
from scipy.special import gammaln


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


def welch_se_df(new: Sequence[float] | np.ndarray, base: Sequence[float] | np.ndarray) -> tuple[float, float]:
    """``(se, df)``: the standard error of ``mean(new) - mean(base)`` and its Welch-Satterthwaite degrees of freedom.

    Both are NaN with fewer than two values per side; ``df`` is NaN when both samples are constant.
    """
    a, b = np.asarray(new, np.float64), np.asarray(base, np.float64)
    if a.size < 2 or b.size < 2:
        return math.nan, math.nan
    va, vb = a.var(ddof=1) / a.size, b.var(ddof=1) / b.size
    if va + vb == 0:
        return 0.0, math.nan
    return math.sqrt(va + vb), (va + vb) ** 2 / (va**2 / (a.size - 1) + vb**2 / (b.size - 1))


def welch_interval(
    new: Sequence[float] | np.ndarray, base: Sequence[float] | np.ndarray, confidence: float = 0.95
) -> tuple[float, float, float]:
    """``(difference, low, high)``: ``mean(new) - mean(base)`` with its Welch t confidence interval."""
    difference = float(np.mean(new) - np.mean(base))
    se, df = welch_se_df(new, base)
    if math.isnan(df):
        return (difference, difference, difference) if se == 0 else (difference, math.nan, math.nan)
    half = float(scipy_stats.t.ppf(0.5 + confidence / 2, df)) * se
    return difference, difference - half, difference + half


def t_test_power(noncentrality: float, df: float, level: float = 0.05) -> float:
    """Power of a two-sided t-test at ``level`` with ``df`` degrees of freedom, exactly (noncentral t)."""
    critical = scipy_stats.t.ppf(1 - level / 2, df)
    upper = scipy_stats.nct.sf(critical, df, noncentrality)
    lower = scipy_stats.nct.cdf(-critical, df, noncentrality)  # NaN far in the tail, where it is 0
    return float(upper + (0.0 if math.isnan(lower) else lower))


def detectable_difference(
    new: Sequence[float] | np.ndarray, base: Sequence[float] | np.ndarray, level: float = 0.05, power: float = 0.8
) -> float:
    """The smallest difference of means a two-sided Welch test of these seeds detects with ``power`` at ``level``.

    Exact for the t statistic: the noncentrality at which the noncentral t with the seeds' Welch degrees
    of freedom reaches ``power``, times the difference's standard error (the sample sds taken as the truth).
    NaN with fewer than two values per side.
    """
    se, df = welch_se_df(new, base)
    if math.isnan(df):
        return math.nan
    noncentrality = brentq(lambda nc: t_test_power(nc, df, level) - power, 0.0, 50.0)
    return float(noncentrality * se)


def seeds_needed(sd: float, difference: float, level: float = 0.05, power: float = 0.8) -> int:
    """Seeds per variant for a two-sided Welch test at ``level`` to detect ``difference`` with ``power``.

    Exact for equal seed counts and equal sds ``sd`` (the Welch degrees of freedom are then ``2 n - 2``).
    """
    if sd <= 0 or difference == 0 or math.isnan(sd):
        return 2 if sd == 0 else 0
    z = scipy_stats.norm.isf(level / 2) + scipy_stats.norm.ppf(power)
    n = max(2, math.floor(2 * (z * sd / difference) ** 2))  # the normal approximation, never above the exact count
    if n > 1_000_000:
        return n
    while t_test_power(abs(difference) / (sd * math.sqrt(2 / n)), 2 * n - 2, level) < power:
        n += 1
    return n


def paired_detectable_difference(
    new: Sequence[float] | np.ndarray, base: Sequence[float] | np.ndarray, level: float = 0.05, power: float = 0.8
) -> float:
    """The smallest mean difference a two-sided paired t test of these pairs detects with ``power`` at ``level``.

    Seed ``i`` of ``new`` pairs with seed ``i`` of ``base`` (the shorter side sets the pairs). Exact for the t
    statistic: the noncentrality at which the noncentral t with ``n - 1`` degrees of freedom reaches ``power``,
    times the standard error of the mean difference (the differences' sd taken as the truth). NaN below two pairs.
    """
    n = min(len(new), len(base))
    if n < 2:
        return math.nan
    differences = np.subtract(np.asarray(new, np.float64)[:n], np.asarray(base, np.float64)[:n])
    se = float(differences.std(ddof=1)) / math.sqrt(n)
    high = 50.0
    while t_test_power(high, n - 1, level) < power:  # one degree of freedom needs a far larger noncentrality
        high *= 2
    noncentrality = brentq(lambda nc: t_test_power(nc, n - 1, level) - power, 0.0, high)
    return float(noncentrality * se)


def paired_seeds_needed(sd: float, difference: float, level: float = 0.05, power: float = 0.8) -> int:
    """Pairs of seeds for a two-sided paired t test at ``level`` to detect ``difference`` with ``power``, exactly,
    when the per-pair differences have sd ``sd``."""
    if sd <= 0 or difference == 0 or math.isnan(sd):
        return 2 if sd == 0 else 0
    z = scipy_stats.norm.isf(level / 2) + scipy_stats.norm.ppf(power)
    n = max(2, math.floor((z * sd / difference) ** 2))  # the normal approximation, never above the exact count
    if n > 1_000_000:
        return n
    while t_test_power(abs(difference) / (sd / math.sqrt(n)), n - 1, level) < power:
        n += 1
    return n


def sd_interval(values: Sequence[float] | np.ndarray, confidence: float = 0.95) -> tuple[float, float, float]:
    """``(sd, low, high)``: the sample standard deviation with its chi-square interval (NaN below two values)."""
    array = np.asarray(values, np.float64)
    if array.size < 2:
        return math.nan, math.nan, math.nan
    sd, df, tail = float(array.std(ddof=1)), array.size - 1, (1 - confidence) / 2
    return (
        sd,
        sd * math.sqrt(df / scipy_stats.chi2.ppf(1 - tail, df)),
        sd * math.sqrt(df / scipy_stats.chi2.ppf(tail, df)),
    )


def pooled_sd_interval(
    new: Sequence[float] | np.ndarray, base: Sequence[float] | np.ndarray, confidence: float = 0.95
) -> tuple[float, float, float]:
    """``(sd, low, high)``: the pooled standard deviation of two samples with its chi-square interval."""
    a, b = np.asarray(new, np.float64), np.asarray(base, np.float64)
    df = a.size + b.size - 2
    if a.size < 2 or b.size < 2:
        return math.nan, math.nan, math.nan
    sd = math.sqrt(((a.size - 1) * a.var(ddof=1) + (b.size - 1) * b.var(ddof=1)) / df)
    tail = (1 - confidence) / 2
    low = sd * math.sqrt(df / scipy_stats.chi2.ppf(1 - tail, df))
    high = sd * math.sqrt(df / scipy_stats.chi2.ppf(tail, df))
    return sd, low, high


def holm(p_values: Sequence[float]) -> list[float]:
    """Holm's step-down adjusted p-values (family-wise error); NaN entries stay NaN and do not count."""
    order = sorted((p, i) for i, p in enumerate(p_values) if not math.isnan(p))
    adjusted = [math.nan] * len(p_values)
    running = 0.0
    for rank, (p, i) in enumerate(order):
        running = max(running, min(1.0, (len(order) - rank) * p))
        adjusted[i] = running
    return adjusted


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


#: The bootstrap's fixed seed: a rebuilt report draws the same resamples.
BOOTSTRAP_SEED = 0
#: Monte-Carlo bootstrap repetitions where the bootstrap is not enumerated (rliable's own default).
BOOTSTRAP_REPS = 50_000
#: Bootstrap distributions with at most this many distinct resamples are enumerated exactly (no
#: Monte-Carlo error): up to 8 seeds for an IQM, 5 a side for a probability of improvement.
EXACT_RESAMPLES = 20_000
#: Binomial standard deviations of rank either side of an end over which its Monte-Carlo error is taken.
_RANK_SDS = 3.0


class BootstrapInterval(NamedTuple):
    """A statistic, its percentile-bootstrap interval, and the Monte-Carlo error of the interval's ends.

    ``error`` bounds how far an end moves when the bootstrap is drawn again with another seed (the larger
    half-range of the order statistics three binomial standard deviations of rank either side of each end;
    0 for an enumerated bootstrap); :func:`stable_decimals` turns it into the digits worth printing.
    """

    point: float
    low: float
    high: float
    error: float


#: A statistic of resamples: one ``(k, n_i)`` array of counts (how often each value is drawn) per sample,
#: to ``k`` values.
Statistic = Callable[..., np.ndarray]


@lru_cache(maxsize=16)
def _compositions(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Every count vector of a resample of ``n`` values with replacement, and its probability."""
    rows = np.array([np.bincount(c, minlength=n) for c in combinations_with_replacement(range(n), n)])
    log_weight = gammaln(n + 1) - gammaln(rows + 1).sum(axis=1) - n * math.log(n)
    return rows, np.exp(log_weight)


def _quantile(values: np.ndarray, weights: np.ndarray, q: float) -> float:
    """The ``q`` quantile (inverse of the cumulative distribution) of a weighted discrete distribution."""
    order = np.argsort(values, kind="stable")
    cumulative = np.cumsum(weights[order])
    return float(values[order][min(np.searchsorted(cumulative, q * cumulative[-1] * (1 - 1e-12)), values.size - 1)])


def _exact_bootstrap(statistic: Statistic, sizes: Sequence[int], confidence: float) -> tuple[float, float, float]:
    parts = [_compositions(n) for n in sizes]
    if len(parts) == 1:
        values, weights = statistic(parts[0][0]), parts[0][1]
    else:
        (ca, wa), (cb, wb) = parts
        values = statistic(np.repeat(ca, len(cb), axis=0), np.tile(cb, (len(ca), 1)))
        weights = np.outer(wa, wb).ravel()
    tails = ((1 - confidence) / 2, (1 + confidence) / 2)
    return _quantile(values, weights, tails[0]), _quantile(values, weights, tails[1]), 0.0


def _bootstrap(
    statistic: Statistic, sizes: Sequence[int], reps: int | None, confidence: float, seed: int
) -> tuple[float, float, float]:
    """``(low, high, error)`` of the percentile bootstrap of ``statistic``, each sample resampled on its own.

    :param sizes: The samples' sizes
    :param reps: Monte-Carlo repetitions; None: the exact distribution where it has at most
        :data:`EXACT_RESAMPLES` resamples, else :data:`BOOTSTRAP_REPS`
    """
    if reps is None and math.prod(math.comb(2 * n - 1, n) for n in sizes) <= EXACT_RESAMPLES:
        return _exact_bootstrap(statistic, sizes, confidence)
    count = reps or BOOTSTRAP_REPS
    rng = np.random.default_rng(seed)
    values = np.sort(statistic(*[_counts(rng.integers(0, n, size=(count, n))) for n in sizes]))
    ends, errors = [], []
    for q in ((1 - confidence) / 2, (1 + confidence) / 2):
        ends.append(float(np.percentile(values, 100 * q)))
        rank, spread = q * (count - 1), _RANK_SDS * math.sqrt(count * q * (1 - q))
        below = values[max(0, math.floor(rank - spread))]
        above = values[min(count - 1, math.ceil(rank + spread))]
        errors.append(float(max(ends[-1] - below, above - ends[-1])))
    return ends[0], ends[1], max(errors)


def _counts(indices: np.ndarray) -> np.ndarray:
    """How often each of the ``n`` values is drawn in each row of ``(reps, n)`` resample indices."""
    reps, n = indices.shape
    return np.bincount((indices + n * np.arange(reps)[:, None]).ravel(), minlength=reps * n).reshape(reps, n)


def _iqm_of_counts(array: np.ndarray) -> Statistic:
    ordered = np.sort(array)
    cut = int(0.25 * array.size)

    def statistic(counts: np.ndarray) -> np.ndarray:
        # Each row's counts sum to n, so repeating the value indices by their counts sorts every resample.
        indices = np.repeat(np.tile(np.arange(array.size), len(counts)), counts.ravel()).reshape(counts.shape)
        return np.asarray(ordered[indices[:, cut : array.size - cut]].mean(axis=1))

    return statistic


def iqm_interval(
    scores: Sequence[float] | np.ndarray,
    reps: int | None = None,
    confidence: float = 0.95,
    seed: int = BOOTSTRAP_SEED,
) -> BootstrapInterval:
    """The IQM of the runs with its percentile-bootstrap interval over runs (rliable's stratified bootstrap
    for one task, vectorised in numpy).

    With fewer than two runs there is no spread to resample: the interval is ``(nan, nan)``.
    """
    array = np.asarray(scores, np.float64).ravel()
    if array.size < 2:
        return BootstrapInterval(iqm(array), math.nan, math.nan, math.nan)
    return BootstrapInterval(iqm(array), *_bootstrap(_iqm_of_counts(array), [array.size], reps, confidence, seed))


def _improvement_of_counts(a: np.ndarray, b: np.ndarray) -> Statistic:
    beats = np.greater(a[:, None], b[None, :]) + 0.5 * np.equal(a[:, None], b[None, :])

    def statistic(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.asarray(((x @ beats) * y).sum(axis=1) / (a.size * b.size))

    return statistic


def probability_of_improvement(
    x: Sequence[float] | np.ndarray,
    y: Sequence[float] | np.ndarray,
    reps: int | None = None,
    seed: int = BOOTSTRAP_SEED,
) -> BootstrapInterval:
    """``P(X > Y)`` (rliable's probability that a run of X beats a run of Y) with its 95 % bootstrap interval.

    Ties count one half (the Mann-Whitney U statistic divided by ``len(x) * len(y)``); runs of X and of Y are
    resampled independently. With fewer than two runs on either side the interval is ``(nan, nan)``: one
    draw gives a point, not an interval.
    """
    a, b = np.asarray(x, np.float64).ravel(), np.asarray(y, np.float64).ravel()
    point = improvement_probability(a.reshape(-1, 1), b.reshape(-1, 1))
    if min(a.size, b.size) < 2:
        return BootstrapInterval(point, math.nan, math.nan, math.nan)
    return BootstrapInterval(point, *_bootstrap(_improvement_of_counts(a, b), [a.size, b.size], reps, 0.95, seed))


def stable_decimals(interval: BootstrapInterval, most: int) -> int:
    """Decimals (at most ``most``; negative: tens, hundreds, ...) whose last digit the interval's Monte-Carlo
    error moves by at most one.

    The most decimals at which ``error`` is no more than one unit of the last one. Another bootstrap seed
    moves an end by less than its ``error`` (almost always), so the end printed at these decimals changes by
    at most one in its last digit; the point (exact, not Monte-Carlo) is printed at the same decimals.
    """
    if math.isnan(interval.error):
        return most
    decimals = most
    while decimals > -10 and interval.error > 10.0**-decimals * (1.0 + 1e-9):
        decimals -= 1
    return decimals


def format_decimals(value: float, decimals: int) -> str:
    """``value`` rounded to ``decimals`` (negative: to tens, hundreds, ...); ``n/a`` for NaN."""
    if value is None or math.isnan(value):
        return "n/a"
    return f"{round(value, decimals):.{max(decimals, 0)}f}"


@dataclass(frozen=True)
class Comparison:
    """Everything the report says about one environment: ``new`` (param) against ``baseline`` (classic)."""

    episode_reward: dict[str, MeanStd]
    step_reward: dict[str, MeanStd]
    episode_improvement: float
    step_improvement: float
    seed_scores: dict[str, list[float]]
    iqm: dict[str, BootstrapInterval]
    probability_of_improvement: BootstrapInterval
    welch_p: float

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def compare_variants(
    episode_rewards: dict[str, np.ndarray],
    step_rewards: dict[str, np.ndarray],
    seed_scores: dict[str, np.ndarray],
    new: str = "param",
    baseline: str = "classic",
    reps: int | None = None,
) -> Comparison:
    """Compute the report's statistics.

    :param episode_rewards: Variant -> every test episode's reward (all seeds, trials and episodes)
    :param step_rewards: Variant -> every test episode's mean step reward (episode reward / length)
    :param seed_scores: Variant -> one score per training seed (mean test episode reward of its best model)
    :param new: The variant whose improvement is reported
    :param baseline: The variant it is compared with
    :param reps: Bootstrap repetitions (None: enough for stable digits)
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
