"""The report's verdicts: each declared claim judged by its looks, every other test secondary (Holm-adjusted)."""

from __future__ import annotations

import math
from dataclasses import asdict
from typing import Any

import numpy as np

from sb3_paramact.experiments.compare.claims import MEASURES, PAPER_CLAIMS_FILE, Claim, ClaimSet, paper_claims
from sb3_paramact.experiments.sequential import NOT_DECIDED, Design, finished, looks_of, obrien_fleming_spending
from sb3_paramact.experiments.stats import (
    detectable_difference,
    holm,
    paired_detectable_difference,
    paired_seeds_needed,
    pooled_sd_interval,
    sd_interval,
    seeds_needed,
)

#: Claim fields only ``compare --plan`` reads: left out of the summary when unset, as before they existed.
PLAN_ONLY = ("sd", "run_seconds")
#: Decimals of each measure's differences.
DIGITS = {"seed_scores": 2, "seed_caps_sm": 4, "seed_mean_abs_delta": 4}

#: Where the report says the shipped claims are declared (the module that reads :data:`PAPER_CLAIMS_FILE`).
PAPER_CLAIMS_PLACE = "`sb3_paramact/experiments/compare/claims.py`"
_RULE = (
    "**Rule.** Each claim is declared in {place}, and its section below "
    "says when and which seeds had run by then: one primary measure (one score per training seed), a "
    "direction and a size. Its verdict reads the interval of the difference (first variant minus second, in "
    "the measure's units; {interval}): **held** when it excludes zero in the "
    "claimed direction (*held, smaller than claimed* when it also excludes the claimed size; *held, at least "
    "the claimed size* when it lies beyond it), **not held** when it excludes the claimed size, so that the "
    "claimed effect is ruled out at this budget (*not held, the opposite direction* when it lies wholly on "
    "the other side of zero), **not decided** otherwise. The interval is a repeated confidence interval over "
    "the claim's planned looks (after every round of seeds per variant, up to its maximum): Lan-DeMets "
    "O'Brien-Fleming-type spending of the claim's two-sided level (the whole level inside the spending "
    "function, not half of it per side) over the looks gives each look's boundary, its interval has that "
    "boundary's nominal confidence, and the claim is judged at the first look that decides. The report's "
    "claims share a family-wise level of {level:g} % (Bonferroni: each claim gets the family's "
    "level divided by the number of claims), so the chance that any verdict here is false is at most that "
    "level, half of it in each direction. Every other test in the report is secondary: its Welch p is "
    "Holm-adjusted over all the secondary tests, and no verdict is drawn from it. Where a single figure helps, "
    "a claim's section gives the final test that allows for all the looks: its stage-wise p against the "
    "claim's level."
)


def rule(claims: ClaimSet) -> str:
    """The report's paragraph on the rule, naming where ``claims`` are declared and their family-wise level."""
    shipped = claims.path is None or claims.path == PAPER_CLAIMS_FILE
    place = PAPER_CLAIMS_PLACE if shipped else f"the claims file `{claims.path}` (sha256 `{claims.sha256[:12]}`)"
    interval = "a Welch t interval of the per-seed scores"
    if any(claim.paired for claim in claims.claims):
        interval += ", or for a claim declared paired the paired t interval of the per-seed differences"
    return _RULE.format(place=place, level=100 * claims.family_level, interval=interval)


#: The rule of the shipped claims.
RULE = rule(paper_claims())


def _claims(summaries: dict[str, dict[str, Any]], claims: ClaimSet) -> list[tuple[str, Claim]]:
    found = []
    for env, summary in summaries.items():
        for title in summary.get("comparisons") or {}:
            claim = claims.claim_for(env, *title.split(" vs "))
            if claim is not None:
                found.append((env, claim))
    return found


def _paired_sd(new: list[float], base: list[float]) -> tuple[float, float, float]:
    """The sd of the per-seed differences of a paired claim with its 95 % interval (NaN below two pairs)."""
    n = min(len(new), len(base))
    return sd_interval(np.subtract(new[:n], base[:n]))


def _power_figures(new: list[float], base: list[float], size: float, paired: bool) -> dict[str, Any]:
    """What a fixed-size test of the claim's own kind says of these seeds: the difference it detects, the seeds per
    variant (pairs, when paired) it needs for the claimed size over the interval of the sd it reads (the pooled sd;
    when paired, the per-seed differences' sd, ``difference_sd``)."""
    if paired:
        sd, detectable, needed = _paired_sd(new, base), paired_detectable_difference(new, base), paired_seeds_needed
    else:
        sd, detectable, needed = pooled_sd_interval(new, base), detectable_difference(new, base), seeds_needed
    figures: dict[str, Any] = {"detectable_difference": detectable} | ({"difference_sd": list(sd)} if paired else {})
    return figures | {"seeds_needed": [needed(s, size) if not math.isnan(s) else math.nan for s in sd]}


def seen_spent(claim: Claim, design: Design) -> float:
    """The share of the claim's level spent by its looks at the seeds that had run when it was declared."""
    seen = [n for n in design.looks if n <= claim.seen]
    return obrien_fleming_spending(seen[-1] / design.max_seeds, design.level) if seen else 0.0


def judge(summaries: dict[str, dict[str, Any]], claims: ClaimSet | None = None) -> None:
    """Add each declared claim's looks and verdict (``claims``), and mark every pair's measure as its primary
    test or a secondary one with its Holm-adjusted p (``role``, ``holm_p``), in place.

    :param claims: The grid's claims (default: the shipped ones)
    """
    claims = claims or paper_claims()
    found = _claims(summaries, claims)
    for env, claim in found:
        new = summaries[env]["variants"][claim.new][claim.measure]
        base = summaries[env]["variants"][claim.baseline][claim.measure]
        design = claim.design(claims.family_level / len(found))
        looks = looks_of(design, claim.direction, claim.size, new, base)
        sd = pooled_sd_interval(new, base)
        power = _power_figures(new, base, claim.size, design.paired)
        plan_sd = power["difference_sd"][0] if design.paired else sd[0]
        plan = design.plan(claim.size, plan_sd) if plan_sd > 0 else None
        summaries[env].setdefault("claims", {})[claim.pair] = {
            **{k: v for k, v in asdict(claim).items() if k not in PLAN_ONLY or v is not None},
            "level": design.level,
            "planned_looks": list(design.looks),
            "bounds": list(design.bounds),
            "nominal_levels": list(design.nominal_levels),
            "looks": [asdict(look) for look in looks],
            "verdict": looks[-1].verdict if looks else NOT_DECIDED,
            "finished": finished(design, looks),
            "final_test": {
                "n": looks[-1].n if looks else 0,
                "p": design.final_p(new, base, len(looks)) if looks else math.nan,
            },
            "seen_spent": seen_spent(claim, design),
            "pooled_sd": list(sd),
            **power,
            "plan": plan,
            "plan_sd": plan_sd,
        }
        summaries[env]["comparisons"][claim.pair][claim.measure]["role"] = "primary"
    secondary = [
        stats
        for summary in summaries.values()
        for pair in (summary.get("comparisons") or {}).values()
        for stats in pair.values()
        if stats.get("role") != "primary"
    ]
    for stats, adjusted in zip(secondary, holm([s["welch_p"] for s in secondary])):
        stats["role"], stats["holm_p"] = "secondary", adjusted


def _num(value: float, digits: int) -> str:
    return "n/a" if value is None or math.isnan(value) else f"{value:+.{digits}f}"


def _p(value: float) -> str:
    return "n/a" if math.isnan(value) else f"{value:.2g}" if value < 0.001 else f"{value:.3f}"


def _declared_line(entry: dict[str, Any]) -> str:
    """When the claim was declared, which seeds had run, and how much of its level their looks spend."""
    seen, looks, level = entry["seen"], entry["planned_looks"], entry["level"]
    when = f"- Declared {entry['declared']}" if entry["declared"] else "- Declared"
    if not seen:
        return f"{when}, before its seeds ran."
    ran = f"{when}, after seeds 0-{seen - 1} of each variant had run"
    if seen >= looks[-1]:
        return (
            f"{ran}: its only look rests on those seeds and spends the whole {level:.4g}. Its size comes "
            "from its source, not from them."
        )
    covered = [n for n in looks if n <= seen]
    if not covered:
        return f"{ran}, before its first look at {looks[0]}."
    return (
        f"{ran}. The looks at those seeds spend {entry['seen_spent']:.2g} of the claim's {level:.4g} (the "
        f"spending function at {covered[-1]}/{looks[-1]} of the information): they could not have decided it."
    )


def _confidence(level: float) -> str:
    """``1 - level`` as a percentage, with the digits that tell it from 100 %."""
    digits = max(0, math.ceil(-math.log10(100 * level)) + 1) if level > 0 else 0
    return f"{100 * (1 - level):.{digits}f} %"


def verdicts_section(summaries: dict[str, dict[str, Any]], claim_set: ClaimSet | None = None) -> list[str]:
    """The report's verdicts: the rule, one line per claim, and each claim's looks.

    :param claim_set: The grid's claims (default: the shipped ones), for the rule's text
    """
    claims = [(env, title, entry) for env, s in summaries.items() for title, entry in (s.get("claims") or {}).items()]
    if not claims:
        return [
            "No claim is declared for the pairs of this report: every test below is secondary (Holm-adjusted "
            "Welch p over them all), and no verdict is drawn.",
            "",
        ]
    lines = [
        "## Verdicts on the declared claims",
        "",
        rule(claim_set or paper_claims()),
        "",
        "| env | pair | primary measure | claimed difference | seeds per variant (look) | difference [interval] "
        "| verdict |",
        "|---|---|---|---|---|---|---|",
    ]
    for env, title, entry in claims:
        digits, looks = DIGITS[entry["measure"]], entry["looks"]
        if looks:
            last = looks[-1]
            where = f"{last['n']} (look {len(looks)} of {len(entry['planned_looks'])})"
            interval = f"{_num(last['difference'], digits)} [{_num(last['low'], digits)}, {_num(last['high'], digits)}]"
        else:
            where, interval = f"no look yet (the first is at {entry['planned_looks'][0]})", "n/a"
        at_last = entry["finished"] and entry["verdict"] == NOT_DECIDED
        verdict = entry["verdict"] + (" at the last look" if at_last else "")
        lines.append(
            f"| `{env}` | {title} | {MEASURES[entry['measure']]} | {_num(entry['direction'] * entry['size'], digits)} "
            f"| {where} | {interval} | **{verdict}** |"
        )
    lines.append("")
    for env, title, entry in claims:
        lines += _claim_detail(env, title, entry)
    return lines


def _claim_detail(env: str, title: str, entry: dict[str, Any]) -> list[str]:
    digits = DIGITS[entry["measure"]]
    lines = [
        f"### `{env}`, {title}: {MEASURES[entry['measure']]}",
        "",
        f"Claimed difference {_num(entry['direction'] * entry['size'], digits)} ({entry['source']}); looks at "
        f"{', '.join(map(str, entry['planned_looks']))} seeds per variant, two-sided level "
        f"{entry['level']:.4g} over all of them.",
        "",
        "| look | seeds per variant | boundary z | interval confidence | difference [interval] | decision |",
        "|---|---|---|---|---|---|",
    ]
    reached = {look["n"]: look for look in entry["looks"]}
    for k, (n, bound, nominal) in enumerate(zip(entry["planned_looks"], entry["bounds"], entry["nominal_levels"])):
        look = reached.get(n)
        if look:
            interval = f"{_num(look['difference'], digits)} [{_num(look['low'], digits)}, {_num(look['high'], digits)}]"
            decision = look["verdict"]
        else:
            interval, decision = "", "stopped before" if entry["finished"] else "not reached"
        lines.append(f"| {k + 1} | {n} | {bound:.3f} | {_confidence(nominal)} | {interval} | {decision} |")
    sd, sd_low, sd_high = entry["difference_sd"] if entry["paired"] else entry["pooled_sd"]
    needed, final = entry["seeds_needed"], entry["final_test"]
    lines += ["", _declared_line(entry)]
    test = "paired t" if entry["paired"] else "Welch"
    if final["n"]:
        lines.append(
            f"- The final test, allowing for all the looks (stage-wise p of the {test} test at {final['n']} seeds "
            f"per variant): p = {_p(final['p'])} against the claim's level {entry['level']:.4g}."
        )
    detectable = _num(entry["detectable_difference"], digits).lstrip("+")
    spread = f"{sd:.{digits}f} [95 % CI {sd_low:.{digits}f}, {sd_high:.{digits}f}]"
    if math.isnan(sd):
        lines.append("- Too few seeds for a spread.")
    elif entry["paired"]:
        lines.append(
            f"- These pairs detect (80 % power, a two-sided 5 % paired t test, exact: noncentral t) a difference of "
            f"{detectable} or more. The per-seed differences' sd {spread}: a fixed-size paired test would need "
            f"{needed[0]} pairs for the claimed size ({needed[1]} to {needed[2]} over the sd's interval)."
        )
    else:
        lines.append(
            f"- These seeds detect (80 % power, a two-sided 5 % Welch test, exact: noncentral t) a difference of "
            f"{detectable} or more. Seed-to-seed sd (pooled) {spread}: a fixed-size test would need {needed[0]} "
            f"seeds per variant for the claimed size ({needed[1]} to {needed[2]} over the sd's interval)."
        )
    plan = entry["plan"]
    at = f"the paired differences' sd {entry['plan_sd']:.{digits}f}" if entry["paired"] else "that sd"
    if plan:
        lines.append(
            f"- The design's plan at {at} (normal theory): P(held) {plan['held_at_size']:.2f} if the true "
            f"difference is the claimed one, P(not held) {plan['not_held_at_zero']:.2f} if it is zero; false "
            f"verdicts {plan['not_held_at_size']:.3f} and {plan['held_at_zero']:.3f}."
        )
    return [*lines, ""]
