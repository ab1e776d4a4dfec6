"""The report's verdicts: claims judged by their looks at the family's level, every other test secondary."""

import math
from typing import Any

import numpy as np
import pytest
from scipy import stats

from sb3_paramact.experiments.compare import claims as claims_module
from sb3_paramact.experiments.compare.claims import CLAIMS, Claim, claim_for
from sb3_paramact.experiments.compare.report import _pair
from sb3_paramact.experiments.compare.verdicts import judge, verdicts_section
from tests.seed_scores import variant_measures

LUNAR, BIPED = "LunarLanderContinuous-v3", "BipedalWalker-v3"


def _summaries(scores: dict[str, tuple[np.ndarray, np.ndarray]]) -> dict[str, dict[str, Any]]:
    rng = np.random.default_rng(0)
    out = {}
    for env, (new, base) in scores.items():
        variants = {"param": variant_measures(new, rng), "classic": variant_measures(base, rng)}
        out[env] = {
            "variants": variants,
            "comparisons": {"param vs classic": _pair(variants["param"], variants["classic"], None)},
        }
    return out


def _shifted_to_p(p: float, n: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """Two samples of equal spread whose Welch test gives two-sided ``p``."""
    base = np.array([-2.0, -1.0, 0.0, 1.0, 2.0])[:n] * 10 + 150
    se = math.sqrt(2 * base.var(ddof=1) / n)
    t = stats.t.isf(p / 2, 2 * n - 2)
    return base + t * se, base


def test_the_claims_are_declared_once_with_their_sources() -> None:
    assert {(c.env_id, c.measure, c.direction) for c in CLAIMS} == {
        (LUNAR, "seed_scores", 1),
        (BIPED, "seed_scores", 1),
        ("Pendulum-v1", "seed_caps_sm", -1),
    }
    assert claim_for(LUNAR, "param", "classic").size == pytest.approx(26.44)
    assert claim_for("Pendulum-v1", "param", "classic").max_seeds == 30  # results/paper-pendulum-caps/DECLARED.md
    assert claim_for(LUNAR, "classic", "param") is None
    with pytest.raises(ValueError, match="measure"):
        Claim(LUNAR, "param", "classic", "reward", 1, 1.0, "x")


def test_a_p_of_0_045_is_not_held_beside_another_claim(monkeypatch: pytest.MonkeyPatch) -> None:
    one_look = tuple(
        Claim(c.env_id, c.new, c.baseline, c.measure, c.direction, c.size, c.source, 5, 5, 5) for c in CLAIMS
    )
    monkeypatch.setattr(claims_module, "CLAIMS", one_look)
    alone = _summaries({LUNAR: _shifted_to_p(0.045)})
    judge(alone)
    assert alone[LUNAR]["claims"]["param vs classic"]["verdict"].startswith("held")  # one claim: 95 %
    two = _summaries({LUNAR: _shifted_to_p(0.045), BIPED: _shifted_to_p(0.5)})
    judge(two)
    entry = two[LUNAR]["claims"]["param vs classic"]
    assert entry["level"] == 0.025 and entry["verdict"] == "not decided"  # two claims: 97.5 % each
    text = "\n".join(verdicts_section(two))
    assert "Bonferroni" in text and "Holm" in text and "| **not decided at the last look** |" in text


def test_every_other_test_is_secondary_with_holm_adjusted_p() -> None:
    summaries = _summaries({LUNAR: _shifted_to_p(0.3), "Pendulum-v1": _shifted_to_p(0.2)})
    judge(summaries)
    measures = [
        (env, key, s)
        for env, summary in summaries.items()
        for key, s in summary["comparisons"]["param vs classic"].items()
    ]
    primary = [(env, key) for env, key, s in measures if s["role"] == "primary"]
    assert primary == [(LUNAR, "seed_scores"), ("Pendulum-v1", "seed_caps_sm")]
    secondary = [s for _, _, s in measures if s["role"] == "secondary"]
    raw = sorted(s["welch_p"] for s in secondary)
    assert len(secondary) == 4 and min(s["holm_p"] for s in secondary) == pytest.approx(min(1.0, 4 * raw[0]))


def test_a_grid_with_no_claim_says_so() -> None:
    summaries = {"Pendulum-v1": {"variants": {}, "comparisons": {}}}
    judge(summaries)
    assert "No claim is declared" in verdicts_section(summaries)[0]


def test_a_clear_effect_is_held_at_a_later_look_and_the_looks_table_shows_it() -> None:
    rng = np.random.default_rng(3)
    summaries = _summaries({LUNAR: (rng.normal(200.0, 20.0, 30), rng.normal(120.0, 20.0, 30))})
    judge(summaries)
    entry = summaries[LUNAR]["claims"]["param vs classic"]
    assert entry["verdict"].startswith("held") and entry["finished"]
    assert 1 < len(entry["looks"]) < len(entry["planned_looks"])  # not at the tiny first level, before the end
    text = "\n".join(verdicts_section(summaries))
    assert "| 6 | 30 | " in text and "stopped before" in text
    assert f"| `{LUNAR}` | param vs classic | test reward | +26.44 | {entry['looks'][-1]['n']} (look" in text
