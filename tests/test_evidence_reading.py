"""The evidence read right (#47): when claims were declared, the final test over all looks, the level gap."""

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy import stats

from sb3_paramact.experiments.compare.claims import CLAIMS
from sb3_paramact.experiments.compare.report import _pair
from sb3_paramact.experiments.compare.verdicts import judge, verdicts_section
from sb3_paramact.experiments.level_gap import PAPER_LUNAR, TRAINING_RETURNS_NOTE, level_gap_tables, seed_scores
from sb3_paramact.experiments.sequential import (
    Design,
    looks_of,
    obrien_fleming_spending,
    one_sided_obrien_fleming_bounds,
    planned_max_seeds,
    sd_upper_bound,
    simulate_verdicts,
    stagewise_p,
)
from sb3_paramact.experiments.stats import welch_p_value
from tests.seed_scores import variant_measures

LUNAR, BIPED = "LunarLanderContinuous-v3", "BipedalWalker-v3"


def _report(seeds: dict[str, int]) -> tuple[dict[str, dict[str, Any]], str]:
    rng = np.random.default_rng(1)
    summaries = {}
    for env, n in seeds.items():
        variants = {
            "param": variant_measures(rng.normal(170, 45, n), rng),
            "classic": variant_measures(rng.normal(165, 45, n), rng),
        }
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


PUBLISHED_OBF = (4.877, 3.357, 2.680, 2.290, 2.031)  # Lan-DeMets OBF, 5 equal looks, one-sided 0.025


def test_the_boundaries_match_the_published_lan_demets_obrien_fleming_values() -> None:
    fractions = (0.2, 0.4, 0.6, 0.8, 1.0)
    assert [round(c, 3) for c in one_sided_obrien_fleming_bounds(fractions, 0.025)] == list(PUBLISHED_OBF)
    per_side = Design(5, 5, 25, 0.05, sides="per-side")  # half the two-sided 0.05 on each side
    assert [round(c, 3) for c in per_side.bounds] == list(PUBLISHED_OBF)
    two_sided = Design(5, 5, 25, 0.05)  # the default: the whole 0.05 inside the spending function
    assert [round(c, 3) for c in two_sided.bounds] == [4.383, 3.100, 2.553, 2.254, 2.063]  # other numbers
    assert two_sided.sides == "two-sided" and all(c.sides == "two-sided" and not c.paired for c in CLAIMS)
    with pytest.raises(ValueError, match="sides must be one of"):
        Design(5, 5, 25, 0.05, sides="one-sided")


SIM = 4000  # simulated grids per case


def test_planning_the_maximum_on_the_sds_upper_bound_keeps_the_power() -> None:
    sd, size, rng = 45.0, 26.44, np.random.default_rng(47)
    pilots = rng.normal(0, sd, (SIM, 2, 5)).std(axis=2, ddof=1)
    pooled = np.sqrt((pilots**2).mean(axis=1))  # 8 degrees of freedom
    upper = np.array([sd_upper_bound(s, 8, 0.9) for s in pooled])
    assert np.mean(upper >= sd) == pytest.approx(0.9, abs=0.02) and np.mean(pooled >= sd) < 0.55
    design = Design(5, 5, 40, 0.025)
    pilot = 35.0  # a typical 5-seed pilot below the true sd
    on_point = planned_max_seeds(design, size, pilot)
    on_upper = planned_max_seeds(design, size, sd_upper_bound(pilot, 8, 0.9))
    assert on_upper > on_point
    for max_seeds, enough in ((on_point, False), (on_upper, True)):
        planned = design.with_max(max_seeds)
        new, base = rng.normal(size, sd, (SIM, max_seeds)), rng.normal(0, sd, (SIM, max_seeds))
        codes = simulate_verdicts(planned, 1, size, new, base)
        power = np.mean(codes == 1)
        assert (power >= 0.8 - 0.02) == enough, (max_seeds, power)


def _pairs(rng: np.random.Generator, shift: float, sd: float, r: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    shared = rng.normal(0, sd * math.sqrt(r), (SIM, n))  # the environment seeds a pair shares
    own = sd * math.sqrt(1 - r)
    return shift + shared + rng.normal(0, own, (SIM, n)), shared + rng.normal(0, own, (SIM, n))


def test_a_paired_claim_keeps_its_error_and_gains_power_on_correlated_seeds() -> None:
    sd, size, r, rng = 45.0, 26.44, 0.35, np.random.default_rng(35)
    paired, welch = Design(5, 5, 40, 0.025, paired=True), Design(5, 5, 40, 0.025)
    tolerance = 3 * math.sqrt(0.0125 * 0.9875 / SIM)
    null = _pairs(rng, 0.0, sd, r, 40)
    assert np.mean(simulate_verdicts(paired, 1, size, *null) == 1) <= paired.level / 2 + tolerance
    alternative = _pairs(rng, size, sd, r, 40)
    paired_power = np.mean(simulate_verdicts(paired, 1, size, *alternative) == 1)
    welch_power = np.mean(simulate_verdicts(welch, 1, size, *alternative) == 1)
    assert paired_power > welch_power + 0.05
    planned = paired.plan(size, sd * math.sqrt(2 * (1 - r)))["held_at_size"]  # the differences' sd
    assert paired_power == pytest.approx(planned, abs=0.04)
    # The looks and the vectorised simulation read a paired claim alike.
    a, b = alternative[0][0], alternative[1][0]
    look = looks_of(paired, 1, size, a, b)[-1]
    d = a[: look.n] - b[: look.n]
    assert look.difference == pytest.approx(d.mean()) and look.high - look.low == pytest.approx(
        2 * stats.t.isf((1 - look.confidence) / 2, look.n - 1) * d.std(ddof=1) / math.sqrt(look.n)
    )


def _monitor_file(path: Path, episodes: list[tuple[float, int]]) -> Path:
    """A real SB3 ``Monitor`` file whose training episodes have the given (return, length)."""
    from stable_baselines3.common.monitor import ResultsWriter

    path.parent.mkdir(parents=True, exist_ok=True)
    writer = ResultsWriter(str(path), header={"t_start": 0.0, "env_id": LUNAR})
    for reward, length in episodes:
        writer.write_row({"r": reward, "l": length, "t": 0.0})
    writer.close()
    return path


def test_the_paper_like_selection_takes_the_checkpoint_after_the_best_training_episode(tmp_path: Path) -> None:
    from sb3_paramact.experiments.level_gap import paper_like_checkpoint, paper_like_tables, training_episodes

    # episodes end at steps 60, 130, 200; the best (return 9) ends at 130, so the checkpoint at 150 stands in
    ends, returns = training_episodes(_monitor_file(tmp_path / "0.monitor.csv", [(1.0, 60), (9.0, 70), (9.0, 70)]))
    assert list(ends) == [60, 130, 200] and list(returns) == [1, 9, 9]
    curve = [{"timestep": t, "mean": 0.0} for t in (0, 50, 100, 150, 200)]
    assert paper_like_checkpoint(curve, ends, returns) == 3
    assert paper_like_checkpoint(curve, np.array([250]), np.array([1.0])) == 4  # past the last: the final model

    records = []
    for variant, offset in (("classic", 0.0), ("param", 10.0)):
        for seed in (0, 1, 2):
            record = _record(variant, seed, [0, 5 + offset + seed, 1], [20 + offset + seed])
            record["config"]["algo"] = "ddpg"
            best_end = 150 if seed else 40  # seed 0's best episode ends before checkpoint 100, the others' after
            _monitor_file(
                tmp_path / "zoo" / variant / "ddpg" / record["run_id"] / "0.monitor.csv",
                [(0.0, best_end), (5.0, 200 - best_end)] if seed else [(5.0, best_end), (0.0, 160)],
            )
            records.append(record)
    tables = paper_like_tables(tmp_path, records, LUNAR, PAPER_LUNAR)
    # classic: seed 0 picks checkpoint 100 (mean 5), seeds 1, 2 the final one (mean 1): mean 7/3
    assert tables[2].startswith("| classic | 3 | 2.3 [") and "| 21.0 [" in tables[2]
    assert tables[3].startswith("| param | 3 | 5.7 [")
    assert "| difference [95 % Welch CI] | +3.3 [" in tables[-1] and "| +10.0 [" in tables[-1]
    # a run without its training episodes: the note, not a table over fewer seeds
    (tmp_path / "zoo" / "param" / "ddpg" / records[-1]["run_id"] / "0.monitor.csv").unlink()
    assert paper_like_tables(tmp_path, records, LUNAR, PAPER_LUNAR) == [TRAINING_RETURNS_NOTE]
