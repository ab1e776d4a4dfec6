"""``adapt``'s paired analysis: per-seed measures, the declared contrast's verdict and Holm-adjusted secondary tests.

Seed ``i`` of every arm and variant is one pair: the arms of a variant adapt the same model, both variants are
tested on the same episodes, and seed ``i`` of each variant comes from the same training seed. So every test
reads the per-seed differences (paired t), never two overlapping intervals.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from sb3_paramact.experiments.adapt.adapt_config import CONTROL_ARMS, FINE_TUNING_ARMS, AdaptConfig
from sb3_paramact.experiments.adapt.claims import LEVEL, MEASURES, AdaptClaim, claim_for
from sb3_paramact.experiments.sequential import NOT_DECIDED, finished, looks_of, paired_interval_at, paired_p
from sb3_paramact.experiments.stats import holm

#: Per seed: the reward ``before`` the change, right ``after`` it, and at the last step of each arm.
SeedPoints = dict[str, float]


def seed_points(config: AdaptConfig, rows: list[dict[str, Any]]) -> dict[str, list[SeedPoints]]:
    """Variant -> one :data:`SeedPoints` per seed, in ``config.seeds`` order, from the result rows."""
    points: dict[str, list[SeedPoints]] = {}
    for variant in config.variants:
        points[variant] = []
        for seed in config.seeds:
            mine = [r for r in rows if r["variant"] == variant and r["seed"] == seed]
            at = {(r["arm"], r["adapt_step"]): float(r["reward_mean"]) for r in mine}
            arms = [*FINE_TUNING_ARMS, *(CONTROL_ARMS if config.control else ())]
            point = {"before": at[("before_change", 0)], "after": at[("no_adaptation", 0)]}
            points[variant].append({**point, **{arm: at[(arm, config.adapt_steps)] for arm in arms}})
    return points


def recovery(points: Sequence[SeedPoints], arm: str) -> list[float]:
    """Per seed, the reward at the arm's last step minus the reward right after the change."""
    return [p[arm] - p["after"] for p in points]


def recovery_fraction(points: Sequence[SeedPoints], arm: str, floor: float) -> list[float]:
    """Per seed, :func:`recovery` over the reward lost by the change, ``before - after``, floored at ``floor``.

    The floor keeps a seed that lost little (or gained) from dividing by about zero.
    """
    return [(p[arm] - p["after"]) / max(p["before"] - p["after"], floor) for p in points]


def measure_of(claim: AdaptClaim, points: Sequence[SeedPoints], arm: str) -> list[float]:
    """The claim's per-seed measure of ``arm``."""
    if claim.measure == "recovery_fraction":
        return recovery_fraction(points, arm, claim.floor)
    return recovery(points, arm)


@dataclass(frozen=True)
class PairedTest:
    """A paired t test of ``new - base``: seeds, mean difference, its 95 % interval and the two-sided p."""

    name: str
    measure: str
    n: int
    difference: float
    low: float
    high: float
    p: float
    holm_p: float = math.nan


def paired_test(name: str, measure: str, new: Sequence[float], base: Sequence[float]) -> PairedTest:
    a, b = np.asarray(new, np.float64), np.asarray(base, np.float64)
    difference, low, high = paired_interval_at(a, b, 0.05)
    return PairedTest(name, measure, int(a.size), difference, low, high, paired_p(a, b))


def secondary_tests(
    config: AdaptConfig, points: dict[str, list[SeedPoints]], claim: AdaptClaim | None
) -> list[PairedTest]:
    """Every test but the declared contrast, paired by seed, with Holm's adjusted p over them all."""
    tests = []
    for variant, seeds in points.items():
        after = [p["after"] for p in seeds]
        before = [p["before"] for p in seeds]
        for arm in FINE_TUNING_ARMS:
            tests.append(paired_test(f"{variant}: {arm} vs no adaptation", "reward", [p[arm] for p in seeds], after))
        full, head = [p["full"] for p in seeds], [p["head_only"] for p in seeds]
        tests.append(paired_test(f"{variant}: full vs head_only", "reward", full, head))
        for arm in CONTROL_ARMS if config.control else ():
            tests.append(paired_test(f"{variant}: {arm} vs before", "reward", [p[arm] for p in seeds], before))
    new, *others = config.variants
    for base in others:
        for arm in FINE_TUNING_ARMS:
            if claim is not None and (arm, new, base) == (claim.arm, claim.new, claim.baseline):
                continue
            if claim is not None:
                a, b, measure = measure_of(claim, points[new], arm), measure_of(claim, points[base], arm), claim.measure
            else:
                a, b, measure = recovery(points[new], arm), recovery(points[base], arm), "recovery"
            tests.append(paired_test(f"{arm}: {new} vs {base}", measure, a, b))
    adjusted = holm([t.p for t in tests])
    return [PairedTest(**{**asdict(t), "holm_p": h}) for t, h in zip(tests, adjusted)]


def judge_claim(claim: AdaptClaim, points: dict[str, list[SeedPoints]]) -> dict[str, Any]:
    """The contrast's looks (paired intervals, the first ``n`` seeds at each planned look) and verdict."""
    design = claim.design()
    new, base = measure_of(claim, points[claim.new], claim.arm), measure_of(claim, points[claim.baseline], claim.arm)
    looks = looks_of(design, claim.direction, claim.size, new, base)
    floored = sum(p["before"] - p["after"] < claim.floor for side in (claim.new, claim.baseline) for p in points[side])
    return {
        "planned_looks": list(design.looks),
        "bounds": list(design.bounds),
        "nominal_levels": list(design.nominal_levels),
        "looks": [asdict(look) for look in looks],
        "verdict": looks[-1].verdict if looks else NOT_DECIDED,
        "finished": finished(design, looks),
        "floored": floored,
    }


RULE = (
    "**Rule.** The contrast is declared in `sb3_paramact/experiments/adapt/claims.py` before its seeds ran: one "
    "per-seed measure, two arms, a direction and a size. Its verdict reads the paired t interval of the per-seed "
    "differences (seed i of both variants: the same training seed, the same test episodes): **held** when it "
    "excludes zero in the claimed direction, **not held** when it excludes the claimed size, **not decided** "
    "otherwise. The intervals are repeated confidence intervals over the planned looks (Lan-DeMets "
    "O'Brien-Fleming-type spending of the two-sided level), the rule of `compare`'s claims."
)


def _num(value: float, digits: int = 2) -> str:
    return "n/a" if math.isnan(value) else f"{value:+.{digits}f}"


def _p(value: float) -> str:
    return "n/a" if math.isnan(value) else f"{value:.2g}" if value < 0.001 else f"{value:.3f}"


def _interval(difference: float, low: float, high: float, digits: int) -> str:
    return f"{_num(difference, digits)} [{_num(low, digits)}, {_num(high, digits)}]"


def claim_lines(claim: AdaptClaim, verdict: dict[str, Any]) -> list[str]:
    """The declared contrast: the rule, its verdict and its looks."""
    digits = 3 if claim.measure == "recovery_fraction" else 1
    looks = verdict["looks"]
    if looks:
        last = looks[-1]
        where = f"{last['n']} (look {len(looks)} of {len(verdict['planned_looks'])})"
        interval = _interval(last["difference"], last["low"], last["high"], digits)
    else:
        where, interval = f"no look yet (the first is at {verdict['planned_looks'][0]})", "n/a"
    lines = [
        "## The declared contrast",
        "",
        RULE,
        "",
        "| contrast | primary measure | claimed difference | seeds per variant (look) | paired difference "
        "[interval] | verdict |",
        "|---|---|---|---|---|---|",
        f"| {claim.pair} | {MEASURES[claim.measure]} | {_num(claim.direction * claim.size, digits)} | {where} "
        f"| {interval} | **{verdict['verdict']}** |",
        "",
        "| look | seeds per variant | boundary z | difference [interval] | decision |",
        "|---|---|---|---|---|",
    ]
    reached = {look["n"]: look for look in looks}
    for k, (n, bound) in enumerate(zip(verdict["planned_looks"], verdict["bounds"])):
        look = reached.get(n)
        shown = _interval(look["difference"], look["low"], look["high"], digits) if look else ""
        decision = look["verdict"] if look else "stopped before" if verdict["finished"] else "not reached"
        lines.append(f"| {k + 1} | {n} | {bound:.3f} | {shown} | {decision} |")
    lines += [
        "",
        f"- Declared {claim.declared}; {claim.source}. Level {LEVEL:g} over all its looks.",
        f"- Seeds whose lost reward was below the floor {claim.floor:g} (denominator floored): {verdict['floored']}.",
        "",
    ]
    return lines


def analysis_lines(config: AdaptConfig, rows: list[dict[str, Any]]) -> list[str]:
    """The paired analysis of a run: the declared contrast (if this run is the one it was declared for) and the
    secondary tests."""
    points = seed_points(config, rows)
    claim = claim_for(config)
    lines = (
        claim_lines(claim, judge_claim(claim, points))
        if claim
        else ["No contrast is declared for this run (env, change and recipe): every test below is secondary.", ""]
    )
    tests = secondary_tests(config, points, claim)
    lines += [
        "## Paired tests (secondary)",
        "",
        "Per-seed differences (seed i against seed i), their mean with a 95 % paired t interval, and the paired t "
        f"p, Holm-adjusted over these {len(tests)} tests; no verdict is drawn from them. reward: at the last step "
        "(no adaptation: right after the change); recovery: that minus the reward right after the change.",
        "",
        "| test | measure | seeds | mean difference [95 % CI] | p | Holm p |",
        "|---|---|---|---|---|---|",
    ]
    for test in tests:
        digits = 3 if test.measure == "recovery_fraction" else 1
        lines.append(
            f"| {test.name} | {test.measure} | {test.n} | {_interval(test.difference, test.low, test.high, digits)} "
            f"| {_p(test.p)} | {_p(test.holm_p)} |"
        )
    return lines
