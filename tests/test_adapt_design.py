"""Tests of ``adapt``'s design (issue 47): the fine-tuning recipe, the control arms, fresh test episodes, the
declared contrast's paired verdict and Holm over the secondary tests."""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy import stats as scipy_stats

from sb3_paramact.experiments.adapt import analysis
from sb3_paramact.experiments.adapt.adapt_config import AdaptConfig
from sb3_paramact.experiments.adapt.claims import CLAIMS, LEVEL, claim_for
from sb3_paramact.experiments.adapt.command import build_parser, main
from sb3_paramact.experiments.adapt.config import resolve_config
from sb3_paramact.experiments.common.records import open_compare_store
from sb3_paramact.experiments.common.seeds import ADAPT_TEST_SEED_BASE, EVAL_SEED_BASE
from sb3_paramact.experiments.sequential import verdict

ROOT = Path(__file__).resolve().parents[1]
PAPER_LITE = ROOT / "results" / "paper-lite"
COMMITTED = [ROOT / "results" / f"paper-lite-adapt-{name}" for name in ("gain", "deadzone")]
QUICK = ["--preset", "quick", "--gain", "0.5"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--adapt-learning-rate", "0"], "--adapt-learning-rate must be a finite number > 0, got '0'"),
        (["--adapt-learning-rate", "nan"], "--adapt-learning-rate must be a finite number > 0, got 'nan'"),
        (["--adapt-learning-rate", "fast"], "--adapt-learning-rate must be a finite number > 0, got 'fast'"),
        (["--critic-warmup", "-1"], "--critic-warmup must be an integer >= 0, got -1"),
        (["--critic-warmup", "50"], "--critic-warmup (50) must exceed --adapt-learning-starts (50)"),
        (["--critic-warmup", "200"], "and stay below --adapt-steps (200), or be 0 (none)"),
        (["--test-episodes", "0"], "--test-episodes must be an integer >= 1, got 0"),
        (["--test-episodes", "5", "--eval-episodes", "3"], "give --test-episodes (fresh episodes; 5 with --preset"),
    ],
)
def test_bad_recipe_options_fail_with_one_line_naming_the_option(
    args: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main([*QUICK, *args, "--out", str(tmp_path / "out")])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_a_preset_s_test_episodes_refuse_eval_episodes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["--preset", "paper-lite-40", "--gain", "0.5", "--eval-episodes", "3", "--out", str(tmp_path / "o")])
    assert "give --test-episodes (fresh episodes; 100 with --preset paper-lite-40)" in capsys.readouterr().err


@pytest.mark.parametrize("folder", COMMITTED, ids=lambda p: p.name)
def test_committed_configurations_read_and_write_as_before(folder: Path) -> None:
    text = (folder / "config.json").read_text()
    config = AdaptConfig.from_dict(json.loads(text))
    assert not config.designed and config.cell_arms == ("baseline", "head_only", "full")
    assert json.dumps(config.to_dict(), indent=1, sort_keys=True) + "\n" == text


def test_the_preset_resolves_to_the_declared_design_on_fresh_disjoint_test_episodes() -> None:
    argv = ["--preset", "paper-lite-40", "--env", "LunarLanderContinuous-v3", "--models-from", str(PAPER_LITE),
            "--gain", "0.5,1"]  # fmt: skip
    args = build_parser().parse_args(argv)
    config = resolve_config(args)
    assert config.seeds == tuple(range(40)) and config.eval_episodes == 100 and config.fresh_test_episodes
    assert config.eval_seeds == tuple(ADAPT_TEST_SEED_BASE + j for j in range(100))
    assert config.control and config.critic_warmup == 1500 and config.adapt_learning_rate == 1e-4
    assert claim_for(config) is CLAIMS[0]  # the run the contrast was declared for
    # Disjoint from every episode that selected or tested a model of the grid, as its records say.
    used: set[int] = set()
    for record in open_compare_store(PAPER_LITE).records():
        used.update(episode["test_seed"] for episode in record["episodes"])
        used.update(EVAL_SEED_BASE + i for i in range(record["config"]["eval_episodes"]))
    assert len(used) >= 210 and not used & set(config.eval_seeds)
    assert claim_for(AdaptConfig.from_dict({**config.to_dict(), "critic_warmup": 0})) is None  # another recipe


def test_test_episodes_that_overlap_the_grid_s_are_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    from sb3_paramact.experiments.adapt import config as config_module

    monkeypatch.setattr(config_module, "ADAPT_TEST_SEED_BASE", 1_000_150)  # inside compare's 200 test episodes
    argv = ["--env", "LunarLanderContinuous-v3", "--models-from", str(PAPER_LITE), "--gain", "0.5,1", "--seeds", "1",
            "--test-episodes", "100"]  # fmt: skip
    args = build_parser().parse_args(argv)
    with pytest.raises(ValueError, match=r"--test-episodes' seeds 1000150\.\.1000249 overlap the episodes"):
        resolve_config(args)


def test_the_declared_contrast_is_frozen_paired_and_sequential() -> None:
    (claim,) = CLAIMS
    design = claim.design()
    assert (claim.arm, claim.new, claim.baseline, claim.measure) == ("head_only", "param", "classic",
                                                                     "recovery_fraction")  # fmt: skip
    assert claim.paired and claim.max_seeds == 40 and claim.seen == 0 and claim.declared and claim.floor > 0
    assert design.looks == (10, 20, 30, 40) and design.paired and design.level == LEVEL == 0.05
    with pytest.raises(AttributeError):
        claim.size = 1.0  # type: ignore[misc]


def _synthetic(seeds: int = 40) -> tuple[AdaptConfig, list[dict[str, Any]], dict[str, dict[str, np.ndarray]]]:
    """The declared run's configuration and result rows with known per-seed rewards."""
    claim = CLAIMS[0]
    rng = np.random.default_rng(47)
    data = {
        "algo": "ddpg", "env": claim.env_id, "variants": ["param", "classic"], "seeds": list(range(seeds)),
        "models": {}, "settings": {}, "response": dict(claim.response), "eval_every": 1000,
        "eval_steps": [1000, 2000, 3000, 4000, 5000], "eval_seeds": [ADAPT_TEST_SEED_BASE + j for j in range(100)],
        "max_steps": 1000, "preset": "paper-lite-40", **claim.recipe,
    }  # fmt: skip
    config = AdaptConfig.from_dict(data)
    values: dict[str, dict[str, np.ndarray]] = {}
    rows = []
    for variant, gain in (("param", 60.0), ("classic", 20.0)):
        before = rng.normal(180, 40, seeds)
        after = before - rng.normal(110, 40, seeds)
        after[0] = before[0] - 5  # a seed that lost little: its denominator is floored
        arms = {
            "head_only": after + rng.normal(gain, 30, seeds),
            "full": after + rng.normal(gain / 2, 30, seeds),
            "control_head_only": before + rng.normal(-5, 10, seeds),
            "control_full": before + rng.normal(-20, 10, seeds),
        }
        values[variant] = {"before": before, "after": after, **arms}
        for i in range(seeds):
            key = {"variant": variant, "seed": i}
            rows.append({**key, "arm": "before_change", "adapt_step": 0, "reward_mean": before[i]})
            rows.append({**key, "arm": "no_adaptation", "adapt_step": 0, "reward_mean": after[i]})
            for arm, reward in arms.items():
                rows.append({**key, "arm": arm, "adapt_step": 5000, "reward_mean": reward[i]})
    return config, rows, values


def _fraction(side: dict[str, np.ndarray], arm: str, floor: float) -> np.ndarray:
    return (side[arm] - side["after"]) / np.maximum(side["before"] - side["after"], floor)


def test_the_paired_verdict_agrees_with_a_direct_computation() -> None:
    config, rows, values = _synthetic()
    claim = claim_for(config)
    assert claim is CLAIMS[0]
    judged = analysis.judge_claim(claim, analysis.seed_points(config, rows))
    new, base = (_fraction(values[v], "head_only", claim.floor) for v in ("param", "classic"))
    lost = np.concatenate([values[v]["before"] - values[v]["after"] for v in ("param", "classic")])
    assert judged["floored"] == int((lost < claim.floor).sum()) >= 2
    assert (values["param"]["head_only"][0] - values["param"]["after"][0]) / claim.floor == pytest.approx(new[0])
    for look, nominal in zip(judged["looks"], judged["nominal_levels"]):
        d = (new - base)[: look["n"]]  # seed i of param against seed i of classic
        half = scipy_stats.t.isf(nominal / 2, d.size - 1) * d.std(ddof=1) / math.sqrt(d.size)
        assert look["difference"] == pytest.approx(d.mean())
        assert (look["low"], look["high"]) == pytest.approx((d.mean() - half, d.mean() + half))
        assert look["verdict"] == verdict(d.mean() - half, d.mean() + half, +1, claim.size)
    assert judged["verdict"] != "not decided" and judged["finished"]
    lines = "\n".join(analysis.analysis_lines(config, rows))
    assert "## The declared contrast" in lines and f"**{judged['verdict']}**" in lines


def _holm(p: list[float]) -> list[float]:
    """Holm's step-down adjustment written out: the k-th smallest p times (m - k), made monotone, at most 1."""
    order, adjusted, running = np.argsort(p), [0.0] * len(p), 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (len(p) - rank) * p[i]))
        adjusted[i] = running
    return adjusted


def test_secondary_tests_are_paired_and_holm_adjusted_over_all_of_them() -> None:
    config, rows, values = _synthetic(seeds=12)
    claim = CLAIMS[0]
    tests = {t.name: t for t in analysis.secondary_tests(config, analysis.seed_points(config, rows), claim)}
    assert "head_only: param vs classic" not in tests  # the primary contrast is not a secondary test
    assert len(tests) == 2 * 5 + 1
    direct = {}
    for variant, side in values.items():
        direct[f"{variant}: control_full vs before"] = side["control_full"] - side["before"]
        direct[f"{variant}: full vs head_only"] = side["full"] - side["head_only"]
        direct[f"{variant}: head_only vs no adaptation"] = side["head_only"] - side["after"]
    direct["full: param vs classic"] = _fraction(values["param"], "full", claim.floor) - _fraction(
        values["classic"], "full", claim.floor
    )
    for name, d in direct.items():
        low, high = scipy_stats.t.interval(0.95, d.size - 1, loc=d.mean(), scale=scipy_stats.sem(d))
        assert (tests[name].difference, tests[name].low, tests[name].high) == pytest.approx((d.mean(), low, high))
        assert tests[name].p == pytest.approx(scipy_stats.ttest_rel(d, np.zeros_like(d)).pvalue)
    names = list(tests)
    assert [tests[n].holm_p for n in names] == pytest.approx(_holm([tests[n].p for n in names]))
    # Without a declared contrast the head-only contrast is secondary too, in reward units.
    other = AdaptConfig.from_dict({**config.to_dict(), "adapt_learning_rate": 1e-3})
    assert claim_for(other) is None
    free = {t.name: t for t in analysis.secondary_tests(other, analysis.seed_points(other, rows), None)}
    d = (values["param"]["head_only"] - values["param"]["after"]) - (
        values["classic"]["head_only"] - values["classic"]["after"]
    )
    assert free["head_only: param vs classic"].measure == "recovery"
    assert free["head_only: param vs classic"].difference == pytest.approx(d.mean())


def test_a_tiny_run_with_the_recipe_control_arms_and_fresh_test_episodes(tmp_path: Path) -> None:
    out = tmp_path / "out"
    argv = [*QUICK, "--adapt-learning-rate", "1e-7", "--critic-warmup", "100", "--test-episodes", "2", "--control",
            "--workers", "2", "--out", str(out)]  # fmt: skip
    command = [str(Path(sys.executable).parent / "sb3-paramact"), "adapt", *argv]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    result = subprocess.run(command, capture_output=True, text=True, timeout=900, env=env)
    assert result.returncode == 0, result.stderr
    config = json.loads((out / "config.json").read_text())
    assert config["eval_seeds"] == [ADAPT_TEST_SEED_BASE, ADAPT_TEST_SEED_BASE + 1] and config["fresh_test_episodes"]
    assert (config["adapt_learning_rate"], config["critic_warmup"], config["control"]) == (1e-7, 100, True)
    records = {p.stem for p in (out / "records").glob("*.json")}
    arms = ("baseline", "head_only", "full", "control_head_only", "control_full")
    assert {f"{v}__seed1__{arm}" for v in ("param", "classic") for arm in arms} <= records
    with (out / "results.csv").open() as file:
        rows = [r for r in csv.DictReader(file) if r["variant"] == "param"]
    at = {(r["arm"], int(r["adapt_step"])): float(r["reward_mean"]) for r in rows}
    for arm in ("head_only", "full"):
        # The warm-up holds the actor: at its end each arm scores as right after the change (the control
        # arms as before it); then a learning rate of 1e-7 barely moves it.
        assert at[(arm, 100)] == at[("no_adaptation", 0)]
        assert at[(f"control_{arm}", 100)] == at[(f"control_{arm}", 0)] == at[("before_change", 0)]
        assert at[(arm, 200)] == pytest.approx(at[("no_adaptation", 0)], abs=1.0)
    full = json.loads((out / "records" / "param__seed1__full.json").read_text())
    assert full["trunk_unchanged"] is False  # it did train, by little
    summary = (out / "summary.md").read_text()
    assert "| param | " in summary.split("| variant | before | control head-only | control full |")[1]
    assert "## Paired tests (secondary)" in summary and "Holm-adjusted over these 12 tests" in summary
    assert "| param: control_full vs before | reward | 1 |" in summary
    assert "Test episodes: fresh seeds 2000000..2000001" in summary


@pytest.mark.parametrize("algo", ["sac", "crossq"])
def test_the_critic_warmup_holds_the_actor_of_stochastic_heads(tmp_path: Path, algo: str) -> None:
    argv = ["--preset", "quick", "--algo", algo, "--variants", "param", "--gain", "0.5", "--critic-warmup", "100",
            "--control", "--workers", "1", "--out", str(tmp_path)]  # fmt: skip
    result = main(argv)
    assert result == 0  # the cells check that the warm-up left every actor parameter as it was
    with (tmp_path / "results.csv").open() as file:
        at = {(r["arm"], int(r["adapt_step"])): float(r["reward_mean"]) for r in csv.DictReader(file)}
    if algo == "sac":  # CrossQ's normalisation statistics move in the warm-up, so its actions may too
        assert at[("head_only", 100)] == at[("full", 100)] == at[("no_adaptation", 0)]
        assert at[("control_full", 100)] == at[("before_change", 0)]
    assert {arm for arm, _ in at} >= {"control_head_only", "control_full"}


def test_the_committed_40_seed_grid_s_summary_and_table_rebuild_from_its_records(tmp_path: Path) -> None:
    import shutil

    from sb3_paramact.experiments.adapt.cells import open_store
    from sb3_paramact.experiments.adapt.report import result_rows, summary_table, write_csv

    folder = ROOT / "results" / "paper-lite-adapt-40"
    copy = tmp_path / folder.name
    shutil.copytree(folder, copy)
    config = AdaptConfig.from_dict(json.loads((copy / "config.json").read_text()))
    store = open_store(copy)
    assert len(store.records()) == len(config.variants) * len(config.seeds) * len(config.cell_arms) == 400
    rows = result_rows(config, store)
    assert summary_table(config, rows, store.records()) + "\n" == (folder / "summary.md").read_text()
    write_csv(tmp_path / "results.csv", rows)
    assert (tmp_path / "results.csv").read_bytes() == (folder / "results.csv").read_bytes()
