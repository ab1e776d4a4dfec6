"""Three-way verdicts on a claimed difference, at one look or at a group-sequential series of looks.

A claim is a direction and a size: the new variant's mean per-seed score minus the baseline's, in the
measure's own units. A verdict reads the difference's confidence interval: *held* when it excludes zero
in the claimed direction, *not held* when it excludes the claimed size (the claimed effect is ruled out),
*not decided* otherwise. Looked at after every round of seeds, the intervals are repeated confidence
intervals (Jennison and Turnbull): Lan-DeMets O'Brien-Fleming-type alpha spending over the planned looks
gives each look's normal boundary, and each look's Welch t interval takes that boundary's two-sided level
as its nominal level, so that the chance of any false verdict over all looks stays at the design's level.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy import stats as scipy_stats
from scipy.optimize import brentq

from sb3_paramact.experiments.stats import welch_p_value, welch_se_df

HELD = "held"
HELD_SMALLER = "held, smaller than claimed"
HELD_LARGER = "held, at least the claimed size"
NOT_HELD = "not held"
OPPOSITE = "not held, the opposite direction"
NOT_DECIDED = "not decided"
#: Points of the grid on which the recursive integration carries the continuation density.
_GRID = 401


def verdict(low: float, high: float, direction: int, size: float) -> str:
    """The three-way verdict of an interval ``[low, high]`` of the difference on a claim.

    :param direction: +1 when the claim is that the difference is positive, -1 negative
    :param size: The claimed size (positive, in the measure's units)
    """
    if math.isnan(low) or math.isnan(high):
        return NOT_DECIDED
    near, far = sorted((direction * low, direction * high))  # the interval in the claimed direction's units
    if near > 0:
        return HELD_SMALLER if far < size else HELD_LARGER if near > size else HELD
    if far < 0:
        return OPPOSITE
    return NOT_HELD if far < size else NOT_DECIDED


def obrien_fleming_spending(fraction: float, level: float) -> float:
    """Lan-DeMets O'Brien-Fleming-type alpha spent by information ``fraction`` of a two-sided ``level`` design."""
    if fraction <= 0:
        return 0.0
    return float(2 - 2 * scipy_stats.norm.cdf(scipy_stats.norm.ppf(1 - level / 2) / math.sqrt(fraction)))


class _Continuation:
    """The density of ``B(t) = sqrt(t) * Z(t)``, a Brownian motion with drift, over the paths still inside
    every boundary so far: carried on a grid from look to look (recursive numerical integration)."""

    def __init__(self, drift: float) -> None:
        self.drift, self.time = drift, 0.0
        self.grid, self.mass = np.zeros(1), np.ones(1)  # B(0) = 0 with probability 1

    def exits(self, t: float, lower: float, upper: float) -> tuple[float, float]:
        """The probability of being still inside and then below ``lower`` / above ``upper`` (z scale) at ``t``."""
        mean, sd = self.grid + self.drift * (t - self.time), math.sqrt(t - self.time)
        below = scipy_stats.norm.cdf((lower * math.sqrt(t) - mean) / sd)
        above = scipy_stats.norm.sf((upper * math.sqrt(t) - mean) / sd)
        return float(self.mass @ below), float(self.mass @ above)

    def advance(self, t: float, lower: float, upper: float) -> None:
        """Move to the look at ``t``, keeping the paths inside ``(lower, upper)`` (z scale)."""
        grid = np.linspace(lower * math.sqrt(t), upper * math.sqrt(t), _GRID) if upper > lower else np.zeros(0)
        sd = math.sqrt(t - self.time)
        kernel = scipy_stats.norm.pdf((grid[:, None] - self.grid[None, :] - self.drift * (t - self.time)) / sd) / sd
        weights = np.full(grid.size, (grid[1] - grid[0]) if grid.size > 1 else 0.0)
        if grid.size:  # no grid when the boundaries cross: every path has left
            weights[[0, -1]] /= 2
        self.grid, self.mass, self.time = grid, (kernel @ self.mass) * weights, t


def _exit_probabilities(
    lower: Sequence[float], upper: Sequence[float], fractions: Sequence[float], drift: float
) -> tuple[np.ndarray, np.ndarray]:
    """Per look, the probability that the z statistic first leaves ``(lower_k, upper_k)`` below and above."""
    state, below, above = _Continuation(drift), [], []
    for t, lo, hi in zip(fractions, lower, upper):
        out = state.exits(t, lo, hi)
        below.append(out[0])
        above.append(out[1])
        state.advance(t, lo, hi)
    return np.array(below), np.array(above)


#: The spending conventions of a two-sided design: ``"two-sided"`` spends the whole level inside the
#: spending function (the boundary's two-sided exit probability follows it); ``"per-side"`` spends half the
#: level on each side, each by the one-sided spending function at ``level / 2`` (as rpact, gsDesign and EAST).
SIDES = ("two-sided", "per-side")
#: A lower boundary far enough out to stand for none (one-sided designs).
_NO_LOWER = -12.0


@lru_cache(maxsize=256)
def obrien_fleming_bounds(fractions: tuple[float, ...], level: float, sides: str = "two-sided") -> tuple[float, ...]:
    """The symmetric two-sided z boundaries of the looks at information ``fractions`` (the last 1) of a
    two-sided ``level`` design, spent by the convention ``sides`` (:data:`SIDES`)."""
    if sides not in SIDES:
        raise ValueError(f"sides must be one of {SIDES}, not {sides!r}")
    state, bounds, spent = _Continuation(0.0), [], 0.0
    for t in fractions:
        if sides == "two-sided":
            target = obrien_fleming_spending(t, level) - spent
            bound = brentq(lambda c: sum(state.exits(t, -c, c)) - target, 0.1, 40.0, xtol=1e-10)  # noqa: B023
        else:
            target = obrien_fleming_spending(t, level / 2) - spent
            bound = brentq(lambda c: state.exits(t, -c, c)[1] - target, 0.1, 40.0, xtol=1e-10)  # noqa: B023
        bounds.append(float(bound))
        state.advance(t, -bound, bound)
        spent += target
    return tuple(bounds)


def one_sided_obrien_fleming_bounds(fractions: Sequence[float], alpha: float) -> tuple[float, ...]:
    """The upper z boundaries of a one-sided ``alpha`` design with Lan-DeMets O'Brien-Fleming spending
    ``2 - 2 Phi(z_{alpha/2} / sqrt(t))`` and no lower boundary: the values rpact, gsDesign and EAST publish."""
    state, bounds, spent = _Continuation(0.0), [], 0.0
    for t in fractions:
        target = obrien_fleming_spending(t, alpha) - spent
        bound = brentq(lambda c: state.exits(t, _NO_LOWER, c)[1] - target, 0.1, 11.0, xtol=1e-10)  # noqa: B023
        bounds.append(float(bound))
        state.advance(t, _NO_LOWER, bound)
        spent += target
    return tuple(bounds)


def stagewise_p(fractions: Sequence[float], bounds: Sequence[float], k: int, z: float) -> float:
    """The two-sided p of a z statistic ``z`` at look ``k`` (1-based) that allows for all the looks before it
    (stage-wise ordering): the chance, with no difference, of leaving the boundaries at an earlier look or of
    reaching look ``k`` with ``|Z_k| >= |z|``. It is at most the design's level exactly when ``|z|`` reaches the
    last look's boundary.

    :param fractions: Information fractions of the looks
    :param bounds: The looks' two-sided z boundaries
    """
    if math.isnan(z) or not 1 <= k <= len(fractions):
        return math.nan
    state, p = _Continuation(0.0), 0.0
    for t, c in zip(fractions[: k - 1], bounds[: k - 1]):
        p += sum(state.exits(t, -c, c))
        state.advance(t, -c, c)
    return min(1.0, p + sum(state.exits(fractions[k - 1], -abs(z), abs(z))))


@dataclass(frozen=True)
class Design:
    """Looks after rounds of seeds: at ``first`` seeds per variant, then every ``round`` more, up to ``max_seeds``.

    :param first: Seeds per variant at the first look
    :param round: Seeds per variant added between two looks
    :param max_seeds: Seeds per variant at the last look
    :param level: Two-sided level of the repeated intervals over all looks (each false verdict, held or
        not held, has probability at most half of it)
    :param sides: The spending convention (:data:`SIDES`): the whole level inside the spending function
        (``"two-sided"``, the default) or half of it per side (``"per-side"``)
    :param paired: Seed ``i`` of both variants forms a pair (they share their environment seeds): each
        look's interval is the paired t interval of the per-seed differences; declared with the claim
    """

    first: int
    round: int
    max_seeds: int
    level: float = 0.05
    sides: str = "two-sided"
    paired: bool = False

    def __post_init__(self) -> None:
        if self.first < 2 or self.round < 1 or self.max_seeds < self.first or not 0 < self.level < 1:
            raise ValueError(f"a design needs first >= 2, round >= 1, max_seeds >= first, 0 < level < 1: {self}")
        if self.sides not in SIDES:
            raise ValueError(f"a design's sides must be one of {SIDES}, not {self.sides!r}")

    @property
    def looks(self) -> tuple[int, ...]:
        """Seeds per variant at each planned look."""
        looks = list(range(self.first, self.max_seeds + 1, self.round))
        return tuple(looks if looks[-1] == self.max_seeds else [*looks, self.max_seeds])

    @property
    def bounds(self) -> tuple[float, ...]:
        """Each look's two-sided z boundary."""
        return obrien_fleming_bounds(self.fractions, self.level, self.sides)

    @property
    def nominal_levels(self) -> tuple[float, ...]:
        """Each look's nominal two-sided level: its interval has confidence one minus this."""
        return tuple(float(2 * scipy_stats.norm.sf(c)) for c in self.bounds)

    @property
    def fractions(self) -> tuple[float, ...]:
        """Each look's information fraction (its seeds per variant over the maximum)."""
        return tuple(n / self.max_seeds for n in self.looks)

    def final_p(self, new: Sequence[float], base: Sequence[float], k: int) -> float:
        """The stage-wise p (:func:`stagewise_p`) of the Welch test of the first ``n_k`` seeds of each side at
        look ``k``: the Welch p turned into the z with the same two-sided p, so that it agrees with the look's
        t interval (p at most the level of the look's boundary exactly when the interval excludes zero)."""
        n = self.looks[k - 1]
        a, b = np.asarray(new, np.float64)[:n], np.asarray(base, np.float64)[:n]
        p = paired_p(a, b) if self.paired else welch_p_value(a, b)
        z = float(scipy_stats.norm.isf(p / 2)) if not math.isnan(p) else math.nan
        return stagewise_p(self.fractions, self.bounds, k, z)

    def with_level(self, level: float) -> Design:
        return Design(self.first, self.round, self.max_seeds, level, self.sides, self.paired)

    def with_max(self, max_seeds: int) -> Design:
        return Design(self.first, self.round, max_seeds, self.level, self.sides, self.paired)

    def plan(self, size: float, sd: float) -> dict[str, float]:
        """The design's chances (normal theory, sd known) of each verdict when the true difference is the
        claimed ``size`` and when it is zero: ``held_at_size`` is its power, ``not_held_at_zero`` its power
        to rule the claim out, the two others its false-verdict rates.

        :param sd: The seed-to-seed sd of each variant's scores; of the per-seed differences when paired
        """
        fractions = self.fractions
        se = sd * math.sqrt((1 if self.paired else 2) / self.max_seeds)
        theta = size / se  # z drift at the last look
        upper = list(self.bounds)
        lower = [theta * math.sqrt(t) - c for t, c in zip(fractions, upper)]  # the interval's far end below size
        plan = {}
        for name, drift in (("at_size", theta), ("at_zero", 0.0)):
            below, above = _exit_probabilities(lower, upper, fractions, drift)
            plan[f"held_{name}"], plan[f"not_held_{name}"] = float(above.sum()), float(below.sum())
        return plan


@dataclass(frozen=True)
class Look:
    """One look at a claim: the seeds per variant, the interval's confidence and what it decided."""

    n: int
    confidence: float
    difference: float
    low: float
    high: float
    verdict: str


def interval_at(new: np.ndarray, base: np.ndarray, level: float) -> tuple[float, float, float]:
    """``(difference, low, high)``: the Welch t interval of ``mean(new) - mean(base)`` at two-sided ``level``."""
    difference = float(new.mean() - base.mean())
    se, df = welch_se_df(new, base)
    if math.isnan(df):
        return (difference, difference, difference) if se == 0 else (difference, math.nan, math.nan)
    half = float(scipy_stats.t.isf(level / 2, df)) * se
    return difference, difference - half, difference + half


def paired_p(new: Sequence[float] | np.ndarray, base: Sequence[float] | np.ndarray) -> float:
    """Two-sided p of the paired t test of ``new - base`` (NaN below two pairs; 0 or 1 with no spread)."""
    d = np.subtract(new, base, dtype=np.float64)
    if d.size < 2:
        return math.nan
    if np.ptp(d) == 0:
        return 1.0 if d[0] == 0 else 0.0
    return float(scipy_stats.ttest_1samp(d, 0.0).pvalue)


def paired_interval_at(new: np.ndarray, base: np.ndarray, level: float) -> tuple[float, float, float]:
    """``(difference, low, high)``: the paired t interval of ``mean(new - base)`` at two-sided ``level``."""
    d = new - base
    difference = float(d.mean())
    if d.size < 2:
        return difference, math.nan, math.nan
    half = float(scipy_stats.t.isf(level / 2, d.size - 1)) * float(d.std(ddof=1)) / math.sqrt(d.size)
    return difference, difference - half, difference + half


def looks_of(design: Design, direction: int, size: float, new: Sequence[float], base: Sequence[float]) -> list[Look]:
    """The looks the scores reach (the first ``n`` seeds of each side at each planned ``n``), up to the
    first that decides.

    :param new: Per-seed scores of the new variant, in seed order
    :param base: Per-seed scores of the baseline, in seed order
    """
    a, b = np.asarray(new, np.float64), np.asarray(base, np.float64)
    looks = []
    for n, nominal in zip(design.looks, design.nominal_levels):
        if min(a.size, b.size) < n:
            break
        at = paired_interval_at if design.paired else interval_at
        difference, low, high = at(a[:n], b[:n], nominal)
        looks.append(Look(n, 1 - nominal, difference, low, high, verdict(low, high, direction, size)))
        if looks[-1].verdict != NOT_DECIDED:
            break
    return looks


def finished(design: Design, looks: Sequence[Look]) -> bool:
    """Whether the claim needs no more seeds: its last look decided, or was the design's last."""
    return bool(looks) and (looks[-1].verdict != NOT_DECIDED or looks[-1].n >= design.max_seeds)


#: Codes of :func:`simulate_verdicts`' results.
SIMULATED = (NOT_DECIDED, HELD, NOT_HELD)


def simulate_verdicts(design: Design, direction: int, size: float, new: np.ndarray, base: np.ndarray) -> np.ndarray:
    """The final verdict of the design on each of many simulated grids, vectorised: 0 not decided, 1 held (any
    form), 2 not held (any form), as :func:`looks_of` decides them.

    :param new: ``(grids, max_seeds)`` per-seed scores of the new variant, in seed order
    :param base: ``(grids, max_seeds)`` per-seed scores of the baseline
    """
    return simulate_stops(design, direction, size, new, base)[0]


def simulate_stops(
    design: Design, direction: int, size: float, new: np.ndarray, base: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`simulate_verdicts`' verdicts, and the seeds per variant each simulated grid ran (its last look)."""
    final = np.zeros(len(new), dtype=np.int8)
    stop = np.full(len(new), design.max_seeds)
    for n, nominal in zip(design.looks, design.nominal_levels):
        a, b = new[:, :n], base[:, :n]
        if design.paired:
            df, se = n - 1, (a - b).std(axis=1, ddof=1) / math.sqrt(n)
        else:
            va, vb = a.var(axis=1, ddof=1) / n, b.var(axis=1, ddof=1) / n
            df, se = (va + vb) ** 2 / ((va**2 + vb**2) / (n - 1)), np.sqrt(va + vb)
        half = scipy_stats.t.isf(nominal / 2, df) * se
        toward = direction * (a.mean(axis=1) - b.mean(axis=1))  # the difference in the claimed direction
        near, far = toward - half, toward + half
        open_ = final == 0
        final[open_ & (near > 0)] = 1
        final[open_ & (near <= 0) & (far < size)] = 2
        stop[open_ & (final != 0)] = n
    return final, stop


def sd_upper_bound(sd: float, df: int, confidence: float = 0.9) -> float:
    """The one-sided upper ``confidence`` bound of a standard deviation ``sd`` estimated with ``df`` degrees
    of freedom (chi-square)."""
    if df < 1 or not 0 < confidence < 1:
        raise ValueError(f"an sd bound needs df >= 1 and 0 < confidence < 1, not df={df}, confidence={confidence}")
    return sd * math.sqrt(df / scipy_stats.chi2.ppf(1 - confidence, df))


def planned_max_seeds(design: Design, size: float, sd: float, power: float = 0.8, limit: int = 400) -> int:
    """The smallest maximum (``first`` plus whole rounds) at which ``design`` has ``power`` for ``size``
    (normal theory, :meth:`Design.plan`) when the seed sd is ``sd``: give an upper confidence bound of the
    pilot's sd (:func:`sd_upper_bound`), not its estimate, so that the power holds for all but the bound's
    tail of true sds.

    :raises ValueError: if even ``limit`` seeds per variant fall short
    """

    def enough(rounds: int) -> bool:
        return design.with_max(design.first + rounds * design.round).plan(size, sd)["held_at_size"] >= power

    most = (limit - design.first) // design.round
    high = 1
    while not enough(high):  # double the rounds until the power is there
        if high >= most:
            raise ValueError(f"the design needs more than {limit} seeds per variant for size {size} at sd {sd}")
        high = min(2 * high, most)
    low = high // 2 + 1 if high > 1 else 0
    while low < high:  # the answer lies in [low, high]
        mid = (low + high) // 2
        low, high = (low, mid) if enough(mid) else (mid + 1, high)
    return design.first + low * design.round
