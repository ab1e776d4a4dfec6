"""``compare --plan``: what a claims file's claims will take, before any training.

Each claim's chances come from :func:`~sb3_paramact.experiments.sequential.simulate_stops`, the simulation that
tests the rule: many grids of normal per-seed scores, judged look by look as the report judges them. Compute is
the simulated seeds per variant times two variants times a run's seconds.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sb3_paramact.experiments.common.compute import run_seconds
from sb3_paramact.experiments.common.records import open_compare_store
from sb3_paramact.experiments.compare.claims import MEASURES, Claim, ClaimSet
from sb3_paramact.experiments.sequential import SIMULATED, Design, simulate_stops

#: Simulated grids per claim and true difference.
GRIDS = 4000
#: The sds tried, as multiples of the claim's ``sd`` (or, without one, of its size).
SD_FACTORS: tuple[float, ...] = (0.5, 1.0, 2.0)
SIZE_FACTORS: tuple[float, ...] = (0.25, 0.5, 1.0, 2.0)


def simulated_plan(
    design: Design, claim: Claim, sd: float, true: float, grids: int = GRIDS, seed: int = 0
) -> dict[str, float]:
    """The chances of each final verdict, and the mean seeds per variant run, when the true difference ``new -
    baseline`` is ``true`` in the claimed direction and the seed sd is ``sd`` (of the per-seed differences when
    paired), over ``grids`` simulated grids of normal scores."""
    rng = np.random.default_rng(seed)
    base = rng.normal(0.0, sd, (grids, design.max_seeds))
    if design.paired:  # the differences are drawn with sd ``sd``
        new = base + rng.normal(claim.direction * true, sd, (grids, design.max_seeds))
    else:
        new = rng.normal(claim.direction * true, sd, (grids, design.max_seeds))
    codes, stops = simulate_stops(design, claim.direction, claim.size, new, base)
    chances = {name: float(np.mean(codes == code)) for code, name in enumerate(SIMULATED)}
    return {**chances, "seeds": float(stops.mean())}


def measured_seconds(out: Path | None, claim: Claim, claims: ClaimSet) -> float | None:
    """The mean seconds (training and testing) of the finished runs of ``claim``'s env and pair's bases in
    ``out``, or None where it holds none."""
    if out is None:
        return None
    store = open_compare_store(out)
    bases = {claims.variants[v].base if v in claims.variants else v for v in (claim.new, claim.baseline)}
    records = [store.load(run_id) for run_id in store.run_ids() if store.is_done(run_id)]
    records = [r for r in records if r["config"]["env_id"] == claim.env_id and r["config"]["variant"] in bases]
    return float(np.mean(run_seconds(records)[1])) if records else None


def _hours(seconds: float) -> str:
    return f"{seconds / 3600:.2f} h"


def claim_lines(k: int, claim: Claim, level: float, seconds: float | None, where: str) -> list[str]:
    """The plan of one claim: a row per sd and true difference, then its compute."""
    design = claim.design(level)
    sds = [claim.sd * f for f in SD_FACTORS] if claim.sd else [claim.size * f for f in SIZE_FACTORS]
    word = "higher" if claim.direction > 0 else "lower"
    lines = [
        f"claim {k + 1}: {claim.env_id} {claim.pair}, {MEASURES[claim.measure]} {word} by {claim.size:g} "
        f"({'paired' if claim.paired else 'unpaired'}; looks at {', '.join(map(str, design.looks))} seeds per "
        f"variant; level {level:.4g})",
        "  true difference   seed sd     P(held)  P(not held)  P(not decided)  mean seeds per variant",
    ]
    worst = 0.0
    for sd in sds:
        for name, true in (("claimed", claim.size), ("zero", 0.0)):
            plan = simulated_plan(design, claim, sd, true)
            worst = max(worst, plan["seeds"])
            lines.append(
                f"  {name:<16}  {sd:<10.4g}  {plan['held']:>7.3f}  {plan['not held']:>11.3f}  "
                f"{plan['not decided']:>14.3f}  {plan['seeds']:>6.1f}"
            )
    most = 2 * design.max_seeds
    if seconds is None:
        lines.append(
            f"  compute: at most {most} runs (2 variants x {design.max_seeds} seeds), at most {2 * worst:.1f} "
            "expected over these rows; no run time known: give the claim run_seconds, or --out a grid with its runs"
        )
    else:
        lines.append(
            f"  compute at {seconds:.0f} s a run ({where}): expected at most {2 * worst:.1f} runs = "
            f"{_hours(2 * worst * seconds)} over these rows; at most {most} runs = {_hours(most * seconds)}"
        )
    return [*lines, ""]


def plan_lines(claims: ClaimSet, out: Path | None = None) -> list[str]:
    """The plan of every claim of ``claims``, its run times from the file or from the finished runs in ``out``."""
    level = claims.family_level / max(1, len(claims.claims))
    lines = [
        f"Plan of {claims.path}: {len(claims.claims)} claims at a family-wise level of {claims.family_level:g} "
        f"(each {level:.4g}). Each row: {GRIDS} simulated grids of normal per-seed scores, the same sd in both "
        "variants (of the per-seed differences when paired), judged look by look by the report's rule; runs are "
        "counted from seed 0, finished ones included, and a run's time is the same for every seed and variant.",
        "",
    ]
    for k, claim in enumerate(claims.claims):
        seconds, where = claim.run_seconds, "run_seconds of the file"
        if seconds is None:
            seconds, where = measured_seconds(out, claim, claims), f"measured in {out}"
        lines += claim_lines(k, claim, level, seconds, where)
    return lines
