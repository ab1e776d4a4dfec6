"""Claims a user declares (``compare --claims FILE``), the variants it names, and ``compare --plan``."""

from __future__ import annotations

import copy
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sb3_paramact.experiments.common.presets import Preset
from sb3_paramact.experiments.common.variants import NamedVariant
from sb3_paramact.experiments.compare.claims import (
    CLAIMS,
    CLAIMS_COPY,
    PAPER_CLAIMS_FILE,
    Claim,
    ClaimsFileError,
    parse_claims,
    pin_claims,
    read_claims,
)
from sb3_paramact.experiments.compare.command import main
from sb3_paramact.experiments.compare.grid import build_grid
from sb3_paramact.experiments.compare.plan import simulated_plan
from sb3_paramact.experiments.compare.report import rounded
from sb3_paramact.experiments.compare.verdicts import judge, verdicts_section
from sb3_paramact.experiments.sequential import simulate_verdicts
from tests.blocking import run_command_without

ROOT = Path(__file__).resolve().parents[1]

#: The claims as ``claims.py`` declared them in code before the claims file (0.2.x), field for field.
BEFORE = (
    Claim(
        "LunarLanderContinuous-v3",
        "param",
        "classic",
        "seed_scores",
        +1,
        round(140.69 - 114.25, 2),
        "Hossny et al., Table 1: 140.69 (param) vs 114.25 (classic) mean episode reward",
        max_seeds=40,
        declared="2026-12-17 (the maximum of 40 the same day) on `results/paper-lite`",
        seen=5,
    ),
    Claim(
        "BipedalWalker-v3",
        "param",
        "classic",
        "seed_scores",
        +1,
        round(167.60 - 125.27, 2),
        "Hossny et al., Table 1: 167.60 (param) vs 125.27 (classic) mean episode reward",
        max_seeds=5,
        declared="2026-12-17 on `results/paper-lite`",
        seen=5,
    ),
    Claim(
        "Pendulum-v1",
        "param",
        "classic",
        "seed_caps_sm",
        -1,
        0.0026,
        "Hossny et al.'s smoother actuation; measure and size declared in results/paper-pendulum-caps/DECLARED.md",
        declared="2026-12-17 on `results/paper-pendulum-caps`, sized from classic's Sm at its first 5 seeds",
        seen=5,
    ),
)

GOOD = """\
family_level: 0.05
variants:
  param-k3:
    base: param
    head: {k_init: 3.0}
claims:
  - env: Pendulum-v1
    new: param-k3
    baseline: classic
    measure: seed_scores
    direction: higher
    size: 0.000001
    paired: false
    first: 2
    round: 1
    max_seeds: 3
    run_seconds: 60
"""


def _with(old: str, new: str) -> str:
    assert old in GOOD
    return GOOD.replace(old, new)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        (_with("measure: seed_scores", "measure: reward"), "claims[0].measure must be one of ['seed_scores', "),
        (_with("direction: higher", "direction: up"), "claims[0].direction must be one of ['higher', 'lower']"),
        (_with("size: 0.000001", "size: -1"), "claims[0].size must be a number > 0, got -1"),
        (_with("paired: false", "paired: 1"), "claims[0].paired must be one of [True, False], got 1"),
        (_with("    paired: false\n", ""), "claims[0] lacks ['paired'] (required: ['env', 'new', 'baseline'"),
        (_with("max_seeds: 3", "max_seeds: 1"), "claims[0].max_seeds must be a whole number >= 2, got 1"),
        (_with("round: 1", "round: 0"), "claims[0].round must be a whole number >= 1, got 0"),
        (_with("new: param-k3", "new: parm"), "claims[0].new must be one of ['param', 'classic', "),
        (_with("baseline: classic", "baseline: param-k3"), "claims[0].baseline must be one of ['param', "),
        (_with("run_seconds: 60", "seconds: 60"), "claims[0] has unknown keys ['seconds']; allowed: ['env', "),
        (_with("family_level: 0.05", "family_level: 5"), "family_level must be between 0 and 1 (exclusive), got 5"),
        (_with("base: param", "base: tanh"), "variants.param-k3.base must be one of ['classic', 'classic-caps', "),
        (_with("k_init: 3.0", "k_int: 3.0"), "variants.param-k3.head takes the head options ['k_range', 'k_init'"),
        (_with("base: param", "base: classic"), "head takes the head options ['weight_norm'] of base 'classic'"),
        (_with("param-k3:\n", "param:\n"), "variants.param is a built-in variant's name; choose another than"),
        (GOOD + GOOD[GOOD.index("  - env") :], "declare one claim per env and pair; ('Pendulum-v1', 'param-k3'"),
        ("claims: [\n", "not YAML: "),
        ("- 1\n", "the file must be a mapping with the keys ['claims', 'family_level', 'variants'], got [1]"),
    ],
)
def test_each_bad_field_is_one_line_naming_it_and_the_allowed_values(
    text: str, expected: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "claims.yaml"
    path.write_text(text)
    with pytest.raises(ClaimsFileError, match=r"^--claims ") as error:
        read_claims(path)
    assert expected in str(error.value) and "\n" not in str(error.value), str(error.value)
    with pytest.raises(SystemExit) as code:  # the command says it in one line, exit 2, before anything runs
        main(["--claims", str(path), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code.value.code == 2 and err.count("\n") == 1 and expected in err, err
    assert not (tmp_path / "out").exists()


def test_a_missing_claims_file_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for option in ("--claims", "--plan"):
        with pytest.raises(SystemExit) as code:
            main([option, str(tmp_path / "nowhere.yaml"), "--out", str(tmp_path / "out")])
        err = capsys.readouterr().err
        assert code.value.code == 2 and err.count("\n") == 1, err
        assert f"{option} '{tmp_path}/nowhere.yaml' cannot be read" in err


def test_the_shipped_file_holds_today_s_claims_at_today_s_level() -> None:
    shipped = read_claims(PAPER_CLAIMS_FILE)
    assert shipped.claims == BEFORE == CLAIMS and shipped.family_level == 0.05 and not shipped.variants
    assert [(c.sides, c.paired, c.first, c.round) for c in shipped.claims] == [("two-sided", False, 5, 5)] * 3


@pytest.mark.parametrize("grid", ["paper-lite", "paper-pendulum-caps", "quick-stacked"])
def test_the_shipped_claims_judge_the_committed_grids_as_before(grid: str) -> None:
    committed = json.loads((ROOT / "results" / grid / "summary.json").read_text())
    summaries = copy.deepcopy(committed)
    for summary in summaries.values():
        summary.pop("claims", None)
        for pair in summary["comparisons"].values():
            for stats in pair.values():
                stats.pop("role", None)
                stats.pop("holm_p", None)
    judge(summaries)
    assert any(summary.get("claims") for summary in summaries.values())
    assert _same_up_to_rounding(rounded(summaries), committed)


def _same_up_to_rounding(ours: object, theirs: object, where: str = "summary") -> bool:
    """Whether two JSON trees are equal, floats within 1e-9 relative: summary.json keeps 12 significant digits, and
    a difference of two means re-judged from its rounded per-seed scores loses a few more by cancellation. Raises
    naming the first difference."""
    if isinstance(ours, float) and isinstance(theirs, float):
        if not math.isclose(ours, theirs, rel_tol=1e-9, abs_tol=1e-13):
            raise AssertionError(f"{where}: {ours!r} != {theirs!r}")
    elif isinstance(ours, dict) and isinstance(theirs, dict):
        if sorted(ours) != sorted(theirs):
            raise AssertionError(f"{where}: keys {sorted(ours)} != {sorted(theirs)}")
        for key in ours:
            _same_up_to_rounding(ours[key], theirs[key], f"{where}/{key}")
    elif isinstance(ours, list) and isinstance(theirs, list):
        if len(ours) != len(theirs):
            raise AssertionError(f"{where}: {len(ours)} items != {len(theirs)}")
        for index, (mine, other) in enumerate(zip(ours, theirs, strict=True)):
            _same_up_to_rounding(mine, other, f"{where}[{index}]")
    elif type(ours) is not type(theirs) or ours != theirs:
        raise AssertionError(f"{where}: {ours!r} != {theirs!r}")
    return True


def _claims_file(tmp_path: Path, text: str = GOOD) -> Path:
    path = tmp_path / "my-claims.yaml"
    path.write_text(text)
    return path


def test_a_grid_s_claims_are_pinned_and_a_changed_copy_or_file_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "grid"
    out.mkdir()
    claims = read_claims(_claims_file(tmp_path))
    pin_claims(out, claims)
    assert (out / CLAIMS_COPY).read_text() == GOOD
    pin_claims(out, read_claims(_claims_file(tmp_path)))  # the same file again: accepted
    with pytest.raises(ClaimsFileError, match="differs from the claims this grid began with"):
        pin_claims(out, read_claims(_claims_file(tmp_path, GOOD.replace("size: 0.000001", "size: 2"))))
    with pytest.raises(ClaimsFileError, match=r"is a grid of the claims in .*claims\.yaml; give --claims"):
        pin_claims(out, None)
    (out / CLAIMS_COPY).write_text(GOOD.replace("max_seeds: 3", "max_seeds: 30"))
    with pytest.raises(ClaimsFileError, match="was changed after the grid began"):
        pin_claims(out, claims)


PRESET = Preset(
    "tiny",
    envs=("Pendulum-v1",),
    seeds=(0,),
    n_timesteps=300,
    overrides={"learning_starts": 100, "policy_kwargs": {"net_arch": [8]}},
)


def _ids(named: dict[str, NamedVariant]) -> dict[str, str]:
    specs = build_grid(PRESET, ("param", "classic", *named), {}, named=named)
    return {spec.reported_as: spec.run_id for spec in specs}


def test_two_names_for_the_same_settings_share_a_run_and_a_changed_setting_gets_a_new_one() -> None:
    builtin = _ids({})
    ids = _ids(
        {
            "same-as-param": NamedVariant("param"),
            "k3": NamedVariant("param", {"k_init": 3.0}),
            "k3-again": NamedVariant("param", {"k_init": 3.0}, label="another name"),
            "k4": NamedVariant("param", {"k_init": 4.0}),
            "lr": NamedVariant("classic", settings={"learning_rate": 5e-4}),
        }
    )
    assert ids["param"] == builtin["param"] == ids["same-as-param"] and ids["classic"] == builtin["classic"]
    assert ids["k3"] == ids["k3-again"] and len({ids["param"], ids["k3"], ids["k4"]}) == 3
    assert ids["lr"] != ids["classic"] and ids["lr"].startswith("Pendulum-v1__ddpg__classic__seed0__")


def test_a_named_variant_s_settings_enter_over_set_at_the_variant_s_level() -> None:
    named = {"k3": NamedVariant("param", {"k_init": 3.0, "squash": "sigmoid"}, {"learning_rate": 5e-4})}
    (spec,) = build_grid(PRESET, ("k3",), {"learning_rate": 1e-3, "policy_kwargs": {"net_arch": [4]}}, named=named)
    assert spec.variant == "param" and spec.name == "k3" and spec.settings["learning_rate"] == 5e-4
    assert spec.settings["policy_kwargs"] == {"net_arch": [4], "k_init": 3.0, "squash": "sigmoid"}
    assert "name" not in spec.to_dict()


def test_a_named_variant_s_conf_file_entry_replaces_the_registry_s_and_a_changed_entry_gets_a_new_run(
    tmp_path: Path,
) -> None:
    entry = {"n_timesteps": 300, "policy": "ParamTanhPolicy", "learning_rate": 0.002, "learning_starts": 100}
    (tmp_path / "tuned.yml").write_text(json.dumps({"Pendulum-v1": entry}))
    path = _claims_file(tmp_path, GOOD.replace("head: {k_init: 3.0}", "conf_file: tuned.yml"))
    (spec,) = build_grid(PRESET, ("param-k3",), {}, named=read_claims(path).variants)
    assert spec.settings["learning_rate"] == 0.002 and spec.variant == "param"
    (tmp_path / "tuned.yml").write_text(json.dumps({"Pendulum-v1": {**entry, "learning_rate": 0.003}}))
    (again,) = build_grid(PRESET, ("param-k3",), {}, named=read_claims(path).variants)
    assert again.settings["learning_rate"] == 0.003 and again.run_id != spec.run_id
    bad = _claims_file(tmp_path, GOOD.replace("head: {k_init: 3.0}", "conf_file: missing.yml"))
    with pytest.raises(ClaimsFileError, match=r"variants\.param-k3\.conf_file \(an rl-zoo3 hyperparameter file\)"):
        read_claims(bad)


@pytest.mark.parametrize("paired", [False, True])
def test_the_plan_is_the_simulation_that_tests_the_rule(paired: bool) -> None:
    claim = Claim("Pendulum-v1", "param", "classic", "seed_caps_sm", -1, 0.0026, "test", paired=paired)
    design = claim.design(0.05 / 3)
    sd = 0.0026
    at_size, at_zero = simulated_plan(design, claim, sd, claim.size), simulated_plan(design, claim, sd, 0.0)
    normal = design.plan(claim.size, sd)
    assert at_size["held"] == pytest.approx(normal["held_at_size"], abs=0.04)
    assert at_zero["not held"] == pytest.approx(normal["not_held_at_zero"], abs=0.04)
    assert at_zero["held"] <= design.level / 2 + 3 * math.sqrt(0.01 / 4000)
    assert sum(at_size[k] for k in ("held", "not held", "not decided")) == pytest.approx(1.0)
    assert design.looks[0] < at_size["seeds"] < design.max_seeds
    # The same draws through simulate_verdicts give the same chances.
    rng = np.random.default_rng(0)
    base = rng.normal(0.0, sd, (4000, 30))
    new = base + rng.normal(-claim.size, sd, (4000, 30)) if paired else rng.normal(-claim.size, sd, (4000, 30))
    assert np.mean(simulate_verdicts(design, -1, claim.size, new, base) == 1) == at_size["held"]


def test_plan_prints_each_claim_s_chances_and_compute(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _claims_file(tmp_path, GOOD.replace("size: 0.000001", "size: 10").replace("max_seeds: 3", "max_seeds: 6"))
    assert main(["--plan", str(path), "--out", str(tmp_path / "none")]) == 0
    out = capsys.readouterr().out
    assert "claim 1: Pendulum-v1 param-k3 vs classic, test reward higher by 10 (unpaired; looks at 2, 3, 4, 5, 6" in out
    assert out.count("\n  claimed ") == 4 and out.count("\n  zero ") == 4
    assert "compute at 60 s a run (run_seconds of the file)" in out and "at most 12 runs = 0.20 h" in out
    assert not (tmp_path / "none").exists()


TINY = [
    "--seeds", "2",
    "--n-timesteps", "300",
    "--trials", "1",
    "--episodes", "1",
    "--max-steps", "60",
    "--eval-freq", "150",
    "--eval-episodes", "1",
    "--set", "learning_starts=100",
    "--set", "policy_kwargs={net_arch: [8]}",
    "--bootstrap-reps", "200",
    "--workers", "1",
]  # fmt: skip


def test_a_tiny_claims_grid_grows_until_decided_to_its_maximum_through_the_cli(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, out = _claims_file(tmp_path), tmp_path / "grid"
    argv = [*TINY, "--claims", str(path), "--out", str(out), "--until-decided"]  # its envs and variants: the claims'

    command = [sys.executable, "-m", "sb3_paramact.experiments.compare", *argv]
    done = subprocess.run(command, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    err = done.stderr
    assert "param-k3 vs classic (seed_scores): 2 seeds finished, look at 2 seeds per variant: not decided" in err
    assert "3 seeds finished, look at 3 seeds per variant: not decided" in done.stderr and "1 rounds" in done.stderr
    report = (out / "report.md").read_text()
    assert f"claims file: `{path} (sha256 {read_claims(path).sha256}" in report
    assert f"declared in the claims file `{path}`" in report
    assert "| `Pendulum-v1` | param-k3 vs classic | test reward | +0.00 | 3 (look 2 of 2) |" in report
    assert "**not decided at the last look**" in report and "finished runs: 6 of 6" in report
    assert "| param-k3 | -" in report and "| | Classic Tanh | param-k3 |" in report  # its tables name it
    summary = json.loads((out / "summary.json").read_text())["Pendulum-v1"]
    assert summary["variants"]["param-k3"]["seeds"] == [0, 1, 2]
    assert summary["claims"]["param-k3 vs classic"]["level"] == 0.05
    records = [json.loads(p.read_text()) for p in sorted((out / "records").glob("*.json"))]
    k3 = [r for r in records if r["config"]["variant"] == "param"]
    assert len(k3) == 3 and all(r["config"]["settings"]["policy_kwargs"]["k_init"] == 3.0 for r in k3)
    # The copy in --out is the grid's: an edit of it, or another file, is refused in one line.
    (out / CLAIMS_COPY).write_text(GOOD.replace("size: 0.000001", "size: 5"))
    with pytest.raises(SystemExit) as code:
        main([*argv, "--report-only"])
    err = capsys.readouterr().err
    assert code.value.code == 2 and err.count("\n") == 1 and "was changed after the grid began" in err


def test_the_shipped_file_is_package_data() -> None:
    tomllib = pytest.importorskip("tomllib")

    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    assert "paper-claims.yaml" in data["sb3_paramact.experiments.compare"]
    assert parse_claims(PAPER_CLAIMS_FILE, PAPER_CLAIMS_FILE.read_text()).claims == CLAIMS


def test_the_docs_page_s_claims_file_is_a_valid_one(tmp_path: Path) -> None:
    page = (ROOT / "docs" / "claims.md").read_text()
    text = page.split("```yaml\n", 1)[1].split("```", 1)[0]
    claims = parse_claims(tmp_path / "my-claims.yaml", text)
    assert [c.pair for c in claims.claims] == ["param-k3 vs classic"] and claims.variants["param-k3"].base == "param"


def test_compare_s_help_and_its_claims_options_need_no_scipy_until_they_judge(tmp_path: Path) -> None:
    help_ = run_command_without(["scipy"], ["compare", "--help"])
    assert help_.returncode == 0 and "--claims FILE" in help_.stdout and "--plan FILE" in help_.stdout
    bad = run_command_without(["scipy"], ["compare", "--claims", str(tmp_path / "none.yaml")])
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "--claims" in bad.stderr, bad.stderr


def test_a_paired_claim_s_report_names_the_paired_t_test_and_an_unpaired_one_welch_s() -> None:
    paired_grid = ROOT / "results" / "quick-head-parts"
    paired = "\n".join(
        verdicts_section(json.loads((paired_grid / "summary.json").read_text()), read_claims(paired_grid / CLAIMS_COPY))
    )
    assert "the paired t interval of the per-seed differences" in paired
    assert "stage-wise p of the paired t test at" in paired and "stage-wise p of the Welch test" not in paired
    assert "a two-sided 5 % paired t test" in paired and "pairs for the claimed size" in paired
    assert "5 % Welch test" not in paired and "Seed-to-seed sd (pooled)" not in paired
    summary = json.loads((paired_grid / "summary.json").read_text())["Pendulum-v1"]
    entry = summary["claims"]["param vs classic"]
    new, base = (summary["variants"][name]["seed_caps_sm"] for name in ("param", "classic"))
    n = min(len(new), len(base))
    assert entry["difference_sd"][0] == pytest.approx(np.std(np.subtract(new[:n], base[:n]), ddof=1))
    assert entry["plan_sd"] == entry["difference_sd"][0]
    unpaired = "\n".join(verdicts_section(json.loads((ROOT / "results" / "paper-lite" / "summary.json").read_text())))
    assert "stage-wise p of the Welch test at" in unpaired and "paired t" not in unpaired
