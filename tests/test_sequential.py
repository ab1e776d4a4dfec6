"""The sequential verdicts: the rule, the boundaries, and the design's error rates and power by simulation."""

import math

import numpy as np
import pytest
from scipy import stats

from sb3_paramact.experiments.sequential import (
    HELD,
    HELD_LARGER,
    HELD_SMALLER,
    NOT_DECIDED,
    NOT_HELD,
    OPPOSITE,
    Design,
    finished,
    looks_of,
    obrien_fleming_spending,
    simulate_verdicts,
    verdict,
)

#: Per-seed spreads measured on the committed grids (pooled sd over both variants) and the claimed sizes:
#: LunarLander and BipedalWalker reward (results/paper-lite), Pendulum CAPS Sm (results/paper-pendulum-caps).
COMMITTED = {"lunarlander": (32.6, 26.44), "bipedalwalker": (41.1, 42.33), "pendulum": (0.0040, 0.0026)}
GRIDS = 6000


@pytest.mark.parametrize(
    ("low", "high", "direction", "expected"),
    [
        (1.0, 30.0, 1, HELD),
        (1.0, 5.0, 1, HELD_SMALLER),
        (12.0, 30.0, 1, HELD_LARGER),
        (-5.0, 30.0, 1, NOT_DECIDED),
        (-5.0, 8.0, 1, NOT_HELD),
        (-9.0, -1.0, 1, OPPOSITE),
        (-30.0, -1.0, -1, HELD),  # a claimed decrease
        (-5.0, 3.0, -1, NOT_HELD),
        (1.0, 3.0, -1, OPPOSITE),
        (math.nan, math.nan, 1, NOT_DECIDED),
    ],
)
def test_the_verdict_rule(low: float, high: float, direction: int, expected: str) -> None:
    assert verdict(low, high, direction, 10.0) == expected


def test_one_look_is_the_plain_welch_interval() -> None:
    design = Design(5, 5, 5)
    assert design.looks == (5,) and design.bounds == pytest.approx((stats.norm.isf(0.025),))
    a, b = np.array([220.3, 154.0, 191.1, 128.2, 155.3]), np.array([191.8, 130.1, 156.7, 186.0, 132.9])
    (look,) = looks_of(design, 1, 26.44, a, b)
    result = stats.ttest_ind(a, b, equal_var=False).confidence_interval(0.95)
    assert (look.low, look.high) == pytest.approx((result.low, result.high))
    assert look.verdict == NOT_DECIDED and finished(design, [look])


def test_the_boundaries_spend_the_obrien_fleming_alpha() -> None:
    # A Monte-Carlo Brownian motion crosses each look's boundary with the spending function's increment.
    design = Design(5, 5, 30)
    fractions = np.array(design.looks) / 30
    rng = np.random.default_rng(0)
    steps = rng.normal(0, 1, (400_000, len(fractions))) * np.sqrt(np.diff(fractions, prepend=0.0))
    z = np.abs(np.cumsum(steps, axis=1)) / np.sqrt(fractions)
    crossed = np.maximum.accumulate(z >= np.array(design.bounds), axis=1)
    spent = crossed.mean(axis=0)
    expected = [obrien_fleming_spending(t, 0.05) for t in fractions]
    assert spent == pytest.approx(expected, abs=0.0015)
    assert design.bounds[0] > 4.5 and design.bounds[-1] < 2.1  # little spent early, most at the last look


def test_looks_stop_at_the_first_decision_and_wait_for_both_variants() -> None:
    design = Design(5, 5, 30)
    rng = np.random.default_rng(1)
    a, b = rng.normal(100.0, 1.0, 30), rng.normal(0.0, 1.0, 12)
    looks = looks_of(design, 1, 26.44, a, b)
    assert [look.n for look in looks] == [5] and looks[0].verdict == HELD_LARGER and finished(design, looks)
    close = looks_of(design, 1, 26.44, rng.normal(1.0, 30.0, 12), rng.normal(0.0, 30.0, 9))
    assert [look.n for look in close] == [5] and not finished(design, close)  # 9 seeds: no look at 10 yet
    assert looks_of(design, 1, 26.44, a[:4], b[:4]) == []


def test_the_vectorised_simulation_decides_as_the_looks_do() -> None:
    design, rng = Design(5, 5, 20), np.random.default_rng(2)
    new, base = rng.normal(20.0, 30.0, (300, 20)), rng.normal(0.0, 30.0, (300, 20))
    codes = simulate_verdicts(design, 1, 26.44, new, base)
    kind = {NOT_DECIDED: 0, HELD: 1, HELD_SMALLER: 1, HELD_LARGER: 1, NOT_HELD: 2, OPPOSITE: 2}
    expected = [kind[looks_of(design, 1, 26.44, a, b)[-1].verdict] for a, b in zip(new, base)]
    assert list(codes) == expected and set(codes) == {0, 1, 2}


def _draw(rng: np.random.Generator, tails: str, mean: float, sd: float) -> np.ndarray:
    if tails == "normal":
        return rng.normal(mean, sd, (GRIDS, 30))
    return mean + sd * rng.standard_t(4, (GRIDS, 30)) / math.sqrt(2)  # t with 4 df, scaled to sd


@pytest.mark.parametrize("tails", ["normal", "heavy"])
@pytest.mark.parametrize("claim", list(COMMITTED))
def test_false_verdicts_stay_at_the_nominal_level_and_power_matches_the_plan(claim: str, tails: str) -> None:
    sd, size = COMMITTED[claim]
    direction = -1 if claim == "pendulum" else 1
    design = Design(5, 5, 30)
    plan = design.plan(size, sd)
    rng = np.random.default_rng([list(COMMITTED).index(claim), tails == "heavy"])
    tolerance = 3 * math.sqrt(0.025 * 0.975 / GRIDS)  # three Monte-Carlo sds of a 2.5 % rate
    for true, wrong, right in ((0.0, 1, 2), (size, 2, 1)):
        new, base = _draw(rng, tails, direction * true, sd), _draw(rng, tails, 0.0, sd)
        codes = simulate_verdicts(design, direction, size, new, base)
        false_rate, power = np.mean(codes == wrong), np.mean(codes == right)
        assert false_rate <= design.level / 2 + tolerance, (true, false_rate)
        planned = plan["held_at_size"] if true else plan["not_held_at_zero"]
        assert power == pytest.approx(planned, abs=0.04), (true, power, planned)


def test_the_plan_of_an_effect_no_look_can_miss() -> None:
    # The boundaries cross at a look (every path decides there): the integration must end cleanly.
    plan = Design(5, 5, 30).plan(100.0, 1.0)
    assert plan["held_at_size"] == pytest.approx(1.0) and plan["held_at_zero"] < 1e-5
