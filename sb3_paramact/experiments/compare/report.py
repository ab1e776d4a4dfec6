"""The comparison's outputs: per-run and per-episode records, ``summary.json``, ``report.md`` and figures.

Everything here is recomputed from the finished records on disk, so the report always matches them.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_paramact.common.atomic import atomic_write_bytes, atomic_write_text
from sb3_paramact.common.plotting import png_bytes
from sb3_paramact.experiments.common.compute import compute_log
from sb3_paramact.experiments.common.records import open_compare_store as open_store
from sb3_paramact.experiments.common.records import read_regular
from sb3_paramact.experiments.common.variants import COMPARISONS
from sb3_paramact.experiments.compare.claim_figures import claim_figures
from sb3_paramact.experiments.compare.claims import ClaimSet, paper_claims
from sb3_paramact.experiments.compare.figures import (
    BASELINE,
    LABELS,
    NEW,
    ORDER,
    drawn_seeds,
    env_figures,
    seeds_caption,
)
from sb3_paramact.experiments.compare.scores import write_scores
from sb3_paramact.experiments.compare.spec import RunSpec
from sb3_paramact.experiments.compare.verdicts import DIGITS, judge, verdicts_section
from sb3_paramact.experiments.stats import (
    BootstrapInterval,
    MeanStd,
    compare_variants,
    detectable_difference,
    format_decimals,
    iqm_interval,
    probability_of_improvement,
    stable_decimals,
    t_interval,
    welch_interval,
    welch_p_value,
)

#: Smoothness measures of the test episodes (lower is smoother), with their report names.
SMOOTHNESS = {"caps_sm": "CAPS smoothness Sm", "mean_abs_delta": "mean abs action change per step"}
EPISODE_COLUMNS = (
    "run_id",
    "env_id",
    "algo",
    "variant",
    "seed",
    "trial",
    "episode",
    "test_seed",
    "reward",
    "length",
    "step_reward",
    "caps_sm",
    "mean_abs_delta",
)


#: The figures a report draws per environment (``figures/<env>_<name>.png``).
FIGURE_NAMES = ("training", "rewards", "actions", "activation", "looks", "seeds")


def reported_runs(report_dir: Path) -> list[str]:
    """The run ids of the report in ``report_dir`` (its ``runs.jsonl``; none where there is no report)."""
    try:
        lines = read_regular(report_dir / "runs.jsonl").decode("utf-8").splitlines()
    except (OSError, UnicodeDecodeError):
        return []
    ids = []
    for line in lines:
        try:
            run = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(run, dict) and isinstance(run.get("run_id"), str):
            ids.append(run["run_id"])
    return ids


def remove_stale_figures(figures_dir: Path, written: set[str]) -> list[Path]:
    """Remove the report figures in ``figures_dir`` that this report did not draw (of an env or variant it no
    longer holds), so that no figure outlives the report it belongs to; other files are kept."""
    stale = [
        path
        for path in sorted(figures_dir.glob("*_*.png"))
        if path.stem.rsplit("_", 1)[1] in FIGURE_NAMES and path.name not in written
    ]
    for path in stale:
        path.unlink(missing_ok=True)
    return stale


def episode_rows(records: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per test episode of every record."""
    rows = []
    for record in records:
        spec = record["config"]
        for episode in record["episodes"]:
            row = {key: spec[key] for key in ("env_id", "algo", "variant", "seed")}
            rows.append({"run_id": record["run_id"], **row, **episode})
    return rows


def _by_env_variant(records: Sequence[dict[str, Any]]) -> dict[str, dict[str, list[dict[str, Any]]]]:
    grouped: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for record in sorted(records, key=lambda r: (r["config"]["env_id"], r["config"]["variant"], r["config"]["seed"])):
        grouped.setdefault(record["config"]["env_id"], {}).setdefault(record["config"]["variant"], []).append(record)
    return grouped


def _curve_band(runs: list[dict[str, Any]]) -> dict[str, list[float]]:
    """Mean and 95 % t-interval over seeds of the evaluation reward, at the steps all seeds share."""
    steps = sorted(set.intersection(*[{p["timestep"] for p in run["curve"]} for run in runs]))
    rows: dict[str, list[float]] = {"timestep": [], "mean": [], "low": [], "high": []}
    for step in steps:
        values = [next(p["mean"] for p in run["curve"] if p["timestep"] == step) for run in runs]
        mean, low, high = t_interval(values)
        for key, value in zip(("timestep", "mean", "low", "high"), (step, mean, low, high)):
            rows[key].append(float(value))
    return rows


def training_budget(runs: Sequence[dict[str, Any]]) -> str:
    """The training steps and ``net_arch`` of ``runs``, as the report states them (distinct ones joined)."""
    budgets = []
    for run in runs:
        config = run["config"]
        net_arch = config["settings"].get("policy_kwargs", {}).get("net_arch", "the policy's default")
        budget = f"{config['n_timesteps']} steps, net_arch {net_arch}"
        if budget not in budgets:
            budgets.append(budget)
    return "; ".join(budgets)


def summarise_env(
    by_variant: dict[str, list[dict[str, Any]]],
    reps: int | None = None,
    pairs: Sequence[tuple[str, str]] = COMPARISONS,
) -> dict[str, Any]:
    """The numbers of one environment's section of the report.

    :param pairs: (variant, the variant it is measured against), reported where both ran
    """
    summary: dict[str, Any] = {"variants": {}}
    runs: list[dict[str, Any]]
    for variant, runs in by_variant.items():
        episodes = [e for run in runs for e in run["episodes"]]
        summary["variants"][variant] = {
            "runs": len(runs),
            "seeds": [run["config"]["seed"] for run in runs],
            "episodes": len(episodes),
            "episode_reward": vars(MeanStd.of([e["reward"] for e in episodes])),
            "step_reward": vars(MeanStd.of([e["step_reward"] for e in episodes])),
            "caps_sm": vars(MeanStd.of([e["caps_sm"] for e in episodes])),
            "mean_abs_delta": vars(MeanStd.of([e["mean_abs_delta"] for e in episodes])),
            "seed_scores": [float(np.mean([e["reward"] for e in run["episodes"]])) for run in runs],
            **{
                f"seed_{key}": [float(np.mean([e[key] for e in run["episodes"]])) for run in runs] for key in SMOOTHNESS
            },
            "best_timestep": [run["best_timestep"] for run in runs],
            "budget": training_budget(runs),
            "curve": _curve_band(runs),
            "iqm": iqm_interval([float(np.mean([e["reward"] for e in run["episodes"]])) for run in runs], reps=reps),
        }
    if NEW in by_variant and BASELINE in by_variant:
        tested = {v: [e for run in by_variant[v] for e in run["episodes"]] for v in (NEW, BASELINE)}
        comparison = compare_variants(
            {v: np.array([e["reward"] for e in tested[v]]) for v in (NEW, BASELINE)},
            {v: np.array([e["step_reward"] for e in tested[v]]) for v in (NEW, BASELINE)},
            {v: np.array(summary["variants"][v]["seed_scores"]) for v in (NEW, BASELINE)},
            new=NEW,
            baseline=BASELINE,
            reps=reps,
        )
        summary["comparison"] = comparison.to_dict()
    summary["comparisons"] = {
        f"{new} vs {base}": _pair(summary["variants"][new], summary["variants"][base], reps)
        for new, base in pairs
        if new in by_variant and base in by_variant
    }
    return summary


def _pair(new: dict[str, Any], base: dict[str, Any], reps: int | None) -> dict[str, Any]:
    """Per-seed statistics of ``new`` against ``base``: reward (higher is better), smoothness (lower is better)."""
    out: dict[str, Any] = {}
    for key, sign in (("seed_scores", 1.0), *((f"seed_{k}", -1.0) for k in SMOOTHNESS)):
        a, b = np.asarray(new[key], np.float64), np.asarray(base[key], np.float64)
        out[key] = {
            "iqm": [iqm_interval(a, reps=reps), iqm_interval(b, reps=reps)],
            "probability_better": probability_of_improvement(sign * a, sign * b, reps=reps),
            "welch_p": welch_p_value(a, b),
            "mean_difference": float(a.mean() - b.mean()),
            "difference_interval": list(welch_interval(a, b)) if min(a.size, b.size) >= 2 else [math.nan] * 3,
            "detectable_difference": detectable_difference(a, b),
        }
    return out


def _fmt(value: float, digits: int = 2) -> str:
    return "n/a" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.{digits}f}"


def _mean_std(stats: dict[str, float], digits: int = 2) -> str:
    return f"{_fmt(stats['mean'], digits)} ± {_fmt(stats['std'], digits)}"


def _interval(point: float, low: float, high: float, digits: int = 2) -> str:
    return f"{_fmt(point, digits)} [{_fmt(low, digits)}, {_fmt(high, digits)}]"


def _bootstrap(interval: Sequence[float], most: int = 2) -> str:
    """A bootstrap interval printed to the decimals whose last digit its Monte-Carlo error moves by at most one."""
    point, low, high, error = interval
    decimals = stable_decimals(BootstrapInterval(point, low, high, error), most)
    return f"{format_decimals(point, decimals)} [{format_decimals(low, decimals)}, {format_decimals(high, decimals)}]"


def _order(labels: dict[str, str]) -> list[str]:
    """The report's order of variants: the built-in ones', then a claims file's in its order."""
    return [*ORDER, *(name for name in labels if name not in ORDER)]


def _paper_table(
    title: str, key: str, summaries: dict[str, dict[str, Any]], labels: dict[str, str] = LABELS
) -> list[str]:
    envs = list(summaries)
    lines = [f"### {title}", "", "| | " + " | ".join(f"`{env}`" for env in envs) + " |", "|---" * (len(envs) + 1) + "|"]
    ran = [v for v in _order(labels) if v in (BASELINE, NEW) or any(v in s["variants"] for s in summaries.values())]
    for variant in ran:
        cells = [
            _mean_std(summaries[env]["variants"][variant][key]) if variant in summaries[env]["variants"] else "not run"
            for env in envs
        ]
        lines.append(f"| {labels[variant]} | " + " | ".join(cells) + " |")
    improvement_key = "episode_improvement" if key == "episode_reward" else "step_improvement"
    cells = [
        f"{_fmt(summaries[env]['comparison'][improvement_key])} %" if "comparison" in summaries[env] else "n/a"
        for env in envs
    ]
    return [*lines, "| Improvement | " + " | ".join(cells) + " |", ""]


def _env_section(env: str, summary: dict[str, Any], labels: dict[str, str] = LABELS) -> list[str]:
    variants = summary["variants"]
    present = [v for v in _order(labels) if v in variants]
    lines = [
        f"## `{env}`",
        "",
        "| | " + " | ".join(labels[v] for v in present) + " |",
        "|---" * (len(present) + 1) + "|",
    ]

    def row(name: str, cells: list[str]) -> None:
        lines.append(f"| {name} | " + " | ".join(cells) + " |")

    row("runs (seeds)", [f"{variants[v]['runs']} ({', '.join(map(str, variants[v]['seeds']))})" for v in present])
    row("training budget", [variants[v]["budget"] for v in present])
    row("test episodes", [str(variants[v]["episodes"]) for v in present])
    row("per-seed mean test reward", [", ".join(_fmt(s, 1) for s in variants[v]["seed_scores"]) for v in present])
    comparison = summary.get("comparison")
    if comparison:
        row("IQM of per-seed scores [95 % CI]", [_bootstrap(variants[v]["iqm"]) for v in present])
    row("CAPS smoothness Sm (lower is smoother)", [_mean_std(variants[v]["caps_sm"], 4) for v in present])
    row("mean abs action change per step", [_mean_std(variants[v]["mean_abs_delta"], 4) for v in present])
    row("best checkpoint step per seed", [", ".join(map(str, variants[v]["best_timestep"])) for v in present])
    lines.append("")
    if comparison:
        lines += [
            f"- Probability of improvement P(param > classic) over seeds [95 % CI]: "
            f"{_bootstrap(comparison['probability_of_improvement'])}",
            f"- Welch t-test on the per-seed scores (n = {variants[NEW]['runs']} vs {variants[BASELINE]['runs']}): "
            f"p = {_fmt(comparison['welch_p'], 4)} (unadjusted; the verdicts above rest on the declared claims)",
            f"- Improvement of param over classic: episode reward {_fmt(comparison['episode_improvement'])} %, "
            f"step reward {_fmt(comparison['step_improvement'])} %",
            "",
        ]
    else:
        lines += ["Only one variant has finished runs here: no comparison.", ""]
    lines += _pairs_section(summary)
    return [*lines, *_figure_lines(env, summary), ""]


def _figure_lines(env: str, summary: dict[str, Any]) -> list[str]:
    """The section's figures, each figure of seeds one by one with the line that says which seeds it draws."""
    variants = summary["variants"]
    present = [v for v in ORDER if v in variants]
    drawn = {v: seeds_caption(variants[v]["seeds"], variants[v]["seed_scores"]) for v in present}
    every = all(
        len(drawn_seeds(variants[v]["seeds"], variants[v]["seed_scores"])) == variants[v]["runs"] for v in present
    )
    lines = [
        f"![training curves](figures/{env}_training.png)",
        f"![reward distributions](figures/{env}_rewards.png)",
        "",
        f"![action traces](figures/{env}_actions.png)",
        "",
        "Action traces: every seed of each variant."
        if every
        else "Action traces: " + "; ".join(f"{LABELS[v]}, {drawn[v]}" for v in present) + ".",
    ]
    if NEW in variants:
        lines += [
            "",
            f"![learned activation curves](figures/{env}_activation.png)",
            "",
            f"Learned activation curves of {LABELS[NEW]}: {drawn[NEW]}.",
        ]
    if summary.get("claims"):
        lines += [
            "",
            f"![the claims' sequential looks](figures/{env}_looks.png)",
            f"![the claims' primary measure per seed](figures/{env}_seeds.png)",
        ]
    return lines


def _pairs_section(summary: dict[str, Any]) -> list[str]:
    """Per-seed statistics of every pair that ran: reward and both smoothness measures, primary or secondary."""
    pairs = summary.get("comparisons") or {}
    if not pairs:
        return []
    lines = [
        "Per-seed statistics of each pair (one score per training seed: the mean over its best model's test "
        "episodes; IQM with 95 % bootstrap CI; P(better) is the probability that a seed of the first variant "
        "beats one of the second, higher reward or lower smoothness measure, with its 95 % CI; the difference "
        "is first minus second with its 95 % Welch t interval; Holm p is the Welch p adjusted over the "
        "report's secondary tests):",
        "",
        "| pair | measure | IQM first [95 % CI] | IQM second [95 % CI] | P(first better) [95 % CI] | "
        "difference [95 % CI] | Welch p | Holm p |",
        "|---|---|---|---|---|---|---|---|",
    ]
    names = {"seed_scores": "test reward", **{f"seed_{k}": name for k, name in SMOOTHNESS.items()}}
    for title, pair in pairs.items():
        for key, name in names.items():
            stats = pair[key]
            digits = DIGITS[key]
            first, second = stats["iqm"]
            holm = "primary" if stats.get("role") == "primary" else _fmt(stats.get("holm_p", math.nan), 4)
            difference, low, high = stats["difference_interval"]
            lines.append(
                f"| {title} | {name} | {_bootstrap(first, digits)} | {_bootstrap(second, digits)} | "
                f"{_bootstrap(stats['probability_better'])} | {_interval(difference, low, high, digits)} | "
                f"{_fmt(stats['welch_p'], 4)} | {holm} |"
            )
    return [*lines, ""]


def provenance(records: Sequence[dict[str, Any]]) -> str:
    """Which release, head layout and processor made the records, with run counts: runs agree bit for bit
    only within one of these groups (a record without a ``head-layout`` entry predates layout 2)."""
    groups = Counter(
        f"sb3-paramact {r['versions'].get('sb3-paramact', '?')} (head layout {r['versions'].get('head-layout', '1')}) "
        f"on {r['machine'].get('cpu', '?')} [{r['machine'].get('cpu_capability', '?')}]"
        for r in records
    )
    return "; ".join(f"{group}: {count} runs" for group, count in sorted(groups.items()))


def _named(record: dict[str, Any], spec: RunSpec) -> dict[str, Any]:
    """The record as the report names its variant: a claims file's name in place of its base's."""
    if not spec.name:
        return record
    return {**record, "config": {**record["config"], "variant": spec.name}}


#: Significant digits of the floats in ``summary.json``. The sequential boundaries come from a numerical
#: integration solved to 1e-10; another CPU or library build moves their last digits, and with them the intervals
#: and the plan. Twelve digits keep every figure and make a rebuild elsewhere write the same file.
SUMMARY_DIGITS = 12


def rounded(value: Any, digits: int = SUMMARY_DIGITS) -> Any:
    """``value`` with every finite float in it (through dicts, lists and tuples) rounded to ``digits`` significant
    digits; NaN, infinities and everything else as they are."""
    if isinstance(value, float):
        return float(f"{value:.{digits}g}") if math.isfinite(value) else value
    if isinstance(value, dict):
        return {key: rounded(item, digits) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [rounded(item, digits) for item in value]
    return value


def write_report(
    out_dir: Path,
    specs: Sequence[RunSpec],
    header: dict[str, Any],
    reps: int | None = None,
    report_dir: Path | None = None,
    claims: ClaimSet | None = None,
) -> Path:
    """Write ``runs.jsonl``, ``episodes.csv``, ``summary.json``, ``scores.npz`` and ``scores.json`` (the per-seed
    scores for rliable, :mod:`~sb3_paramact.experiments.compare.scores`), ``report.md`` and ``figures/`` for the grid.

    :param out_dir: The comparison's output folder (its records and run files)
    :param specs: The grid; runs without a finished record are listed as missing
    :param header: Command, preset and settings to state at the top of the report
    :param reps: Bootstrap repetitions (None: enumerated where few, else 50 000)
    :param report_dir: Where the report's files go (default ``out_dir``), so that two grids over one
        folder's runs (e.g. the paper's pair and the same runs beside CAPS) keep a report each
    :param claims: The grid's claims (default: the shipped ones); their pairs are reported beside the usual ones
    :return: The path of ``report.md``
    """
    store = open_store(out_dir)
    report_dir = report_dir or out_dir
    claims = claims or paper_claims()
    labels = {**LABELS, **{name: variant.label for name, variant in claims.variants.items()}}
    records = [_named(store.load(spec.run_id), spec) for spec in specs if store.is_done(spec.run_id)]
    missing = [spec.run_id for spec in specs if not store.is_done(spec.run_id)]
    rows = episode_rows(records)

    lines_jsonl = [json.dumps({k: v for k, v in r.items() if k != "episodes"}, sort_keys=True) for r in records]
    atomic_write_text(report_dir / "runs.jsonl", "".join(line + "\n" for line in lines_jsonl))
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=EPISODE_COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(report_dir / "episodes.csv", text.getvalue())

    grouped = _by_env_variant(records)
    pairs = list(dict.fromkeys([*COMPARISONS, *((claim.new, claim.baseline) for claim in claims.claims)]))
    summaries = {env: summarise_env(by_variant, reps, pairs) for env, by_variant in grouped.items()}
    judge(summaries, claims)
    atomic_write_text(report_dir / "summary.json", json.dumps(rounded(summaries), indent=1, sort_keys=True))
    write_scores(report_dir, summaries)

    written = set()
    for env, by_variant in grouped.items():
        env_rows = [r for r in rows if r["env_id"] == env]
        figures = env_figures(out_dir, env, by_variant, summaries[env], env_rows) | claim_figures(env, summaries[env])
        for name, figure in figures.items():
            atomic_write_bytes(report_dir / "figures" / f"{env}_{name}.png", png_bytes(figure))
            written.add(f"{env}_{name}.png")
    remove_stale_figures(report_dir / "figures", written)

    lines = ["# sb3-paramact comparison: parameterised vs classic tanh actor head", ""]
    lines += [f"- {key}: `{value}`" for key, value in header.items()]
    lines += [
        f"- finished runs: {len(records)} of {len(specs)}"
        + (f"; missing or failed: {', '.join(missing)}" if missing else ""),
        f"- made by: {provenance(records)}",
        "",
        "Episode reward: sum of rewards of a test episode (capped at the protocol's max steps). Step reward: "
        "episode reward divided by episode length. Mean ± std over all test episodes of all seeds (the "
        "paper's Tables 1 and 2). IQM, probability of improvement and the Welch test use one score per "
        "training seed (its best model's mean test reward), the unit that is independent. Smoothness is "
        "measured on the actions scaled to [-1, 1], per test episode. A bootstrap interval is printed to the "
        "decimals whose last digit another bootstrap seed moves by at most one (its Monte-Carlo error is "
        "at most one unit there; the bootstrap is enumerated exactly, with no such error, where the seeds "
        "are few).",
        "",
    ]
    lines += verdicts_section(summaries, claims)
    if summaries:
        lines += _paper_table("Episode reward (mean ± std; higher is better)", "episode_reward", summaries, labels)
        lines += _paper_table("Step reward (mean ± std; higher is better)", "step_reward", summaries, labels)
    for env, summary in summaries.items():
        lines += _env_section(env, summary, labels)
    lines += compute_log(records)
    report = report_dir / "report.md"
    atomic_write_text(report, "\n".join(lines))
    return report
