"""The evidence read right (#47): when claims were declared, the final test over all looks, the level gap."""

import math
from typing import Any

import numpy as np
import pytest

from sb3_paramact.experiments.compare.claims import CLAIMS
from sb3_paramact.experiments.compare.report import _pair
from sb3_paramact.experiments.compare.verdicts import judge, verdicts_section
from sb3_paramact.experiments.level_gap import PAPER_LUNAR, level_gap_tables, seed_scores
from sb3_paramact.experiments.sequential import Design, looks_of, obrien_fleming_spending, stagewise_p
from sb3_paramact.experiments.stats import welch_p_value

LUNAR, BIPED = "LunarLanderContinuous-v3", "BipedalWalker-v3"


def _variant(rewards: np.ndarray, rng: np.random.Generator) -> dict[str, Any]:
    return {
        "seed_scores": list(rewards),
        "seed_caps_sm": list(rng.normal(0.02, 0.004, rewards.size)),
        "seed_mean_abs_delta": list(rng.normal(0.4, 0.1, rewards.size)),
    }


def _report(seeds: dict[str, int]) -> tuple[dict[str, dict[str, Any]], str]:
    rng = np.random.default_rng(1)
    summaries = {}
    for env, n in seeds.items():
        variants = {"param": _variant(rng.normal(170, 45, n), rng), "classic": _variant(rng.normal(165, 45, n), rng)}
        pairs = {"param vs classic": _pair(variants["param"], variants["classic"], None)}
        summaries[env] = {"variants": variants, "comparisons": pairs}
    judge(summaries)
    return summaries, "\n".join(verdicts_section(summaries))


def test_every_committed_claim_says_which_seeds_ran_before_it_was_declared() -> None:
    assert all(claim.declared and claim.seen == 5 for claim in CLAIMS)


def test_the_report_says_which_seeds_ran_first_and_what_their_looks_spend() -> None:
    summaries, text = _report({LUNAR: 40, BIPED: 5})
    assert "before its seeds run" not in text and "for reading only" not in text
    spent = obrien_fleming_spending(5 / 40, 0.025)
    assert summaries[LUNAR]["claims"]["param vs classic"]["seen_spent"] == pytest.approx(spent)
    assert f"after seeds 0-4 of each variant had run. The looks at those seeds spend {spent:.2g}" in text
    assert "2.3e-10 of the claim's 0.025" in text  # the figure for the lead: 5 of 40 seeds
    assert "its only look rests on those seeds and spends the whole 0.025" in text  # BipedalWalker


def test_the_report_gives_the_final_test_over_all_the_looks() -> None:
    summaries, text = _report({LUNAR: 40, BIPED: 5})
    lunar, biped = summaries[LUNAR]["claims"]["param vs classic"], summaries[BIPED]["claims"]["param vs classic"]
    assert "plain_interval" not in lunar
    assert lunar["final_test"]["n"] == 40 and f"p = {lunar['final_test']['p']:.3f} against the claim's level" in text
    # One look: the final test is the plain Welch test.
    new, base = (summaries[BIPED]["variants"][v]["seed_scores"] for v in ("param", "classic"))
    assert biped["final_test"]["p"] == pytest.approx(welch_p_value(new, base), rel=1e-9)


def test_the_final_p_agrees_with_the_last_looks_interval() -> None:
    design, rng = Design(5, 5, 20, 0.025), np.random.default_rng(3)
    agreements = set()
    for shift in np.linspace(0, 60, 40):
        new, base = rng.normal(shift, 30, 20), rng.normal(0, 30, 20)
        looks = looks_of(design, 1, 1e-9, new, base)  # a size near zero: a look decides when it excludes zero
        p = design.final_p(new, base, len(looks))
        excludes_zero = looks[-1].low > 0 or looks[-1].high < 0
        if len(looks) == len(design.looks):
            assert (p <= design.level) == excludes_zero, (shift, p)
            agreements.add(excludes_zero)
        else:  # decided at an earlier look: within what was spent by then
            assert p <= obrien_fleming_spending(design.fractions[len(looks) - 1], design.level) + 1e-12
    assert agreements == {True, False}


def test_the_stagewise_p_counts_the_earlier_looks_spending() -> None:
    design = Design(5, 5, 20, 0.05)
    spent = obrien_fleming_spending(design.fractions[2], design.level)
    assert stagewise_p(design.fractions, design.bounds, 4, 0.0) == pytest.approx(1.0, abs=1e-4)
    assert stagewise_p(design.fractions, design.bounds, 4, 50.0) == pytest.approx(spent, rel=1e-6)
    assert math.isnan(stagewise_p(design.fractions, design.bounds, 4, math.nan))


def _record(variant: str, seed: int, curve: list[float], test: list[float], budget: int = 200) -> dict[str, Any]:
    steps = np.linspace(0, budget, len(curve)).astype(int)
    return {
        "run_id": f"{variant}{seed}",
        "config": {"env_id": LUNAR, "variant": variant, "seed": seed, "n_timesteps": budget},
        "curve": [{"timestep": int(t), "mean": m, "std": 0.0} for t, m in zip(steps, curve)],
        "episodes": [{"reward": r} for r in test],
    }


def test_the_level_gap_reads_the_final_and_the_best_checkpoint_of_each_seed() -> None:
    records = [_record("param", 1, [0, 90, 50], [80, 100]), _record("param", 0, [0, 70, 60], [40, 60])]
    records.append(_record("classic", 0, [0, 10, 20], [30]))
    scores = seed_scores(records, LUNAR, "param")
    assert scores.seeds == (0, 1)
    assert list(scores.final) == [60, 50] and list(scores.best_selection) == [70, 90]
    assert list(scores.best_test) == [50, 90]
    with pytest.raises(ValueError, match="no record of variant 'mlp'"):
        seed_scores(records, LUNAR, "mlp")
    with pytest.raises(ValueError, match="not at n_timesteps"):
        short = _record("param", 0, [0, 1], [1], budget=100) | {"config": records[0]["config"]}  # stops at 100 of 200
        seed_scores([short], LUNAR, "param")


def test_the_level_gap_tables_of_the_docs_are_the_committed_records() -> None:
    from pathlib import Path

    from sb3_paramact.experiments.common.records import open_compare_store

    root = Path(__file__).resolve().parents[1]
    records = open_compare_store(root / "results" / "paper-lite").records()
    tables = level_gap_tables(records, LUNAR, PAPER_LUNAR)
    assert "| classic | 40 |" in tables[2] and "| param | 40 |" in tables[3]
    doc = (root / "docs" / "evidence.md").read_text(encoding="utf-8")
    assert "\n".join(tables) in doc and "python benchmarks/level_gap.py" in doc
