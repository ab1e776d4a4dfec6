"""``adapt``'s outputs from its records: ``results.csv``, the summary table and the adaptation plot."""

from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.legend_handler import HandlerTuple

from sb3_paramact.common.atomic import atomic_write_bytes, atomic_write_text
from sb3_paramact.common.plotting import png_bytes
from sb3_paramact.experiments.adapt.adapt_config import CONTROL_ARMS, AdaptConfig
from sb3_paramact.experiments.adapt.analysis import analysis_lines
from sb3_paramact.experiments.adapt.cells import ARMS
from sb3_paramact.experiments.common.records import RunStore
from sb3_paramact.experiments.stats import MeanStd, t_interval
from sb3_paramact.heads.options import HEAD_VARIANTS


def result_rows(config: AdaptConfig, store: RunStore) -> list[dict[str, Any]]:
    """One row per variant, seed, arm and adaptation step, from the stored records."""
    rows: list[dict[str, Any]] = []
    for variant in config.variants:
        for seed in config.seeds:
            base = store.load(f"{variant}__seed{seed}__baseline")
            key = {"algo": config.algo, "env": config.env, "variant": variant, "seed": seed}
            rows.append({**key, "arm": "before_change", "adapt_step": 0, **_row(base["before"])})
            for step in [0, *config.eval_steps]:
                rows.append({**key, "arm": "no_adaptation", "adapt_step": step, **_row(base["after"])})
            for arm in ("head_only", "full"):
                rows.append({**key, "arm": arm, "adapt_step": 0, **_row(base["after"])})
                for point in store.load(f"{variant}__seed{seed}__{arm}")["curve"]:
                    rows.append({**key, "arm": arm, "adapt_step": point["step"], **_row(point)})
            for arm in CONTROL_ARMS if config.control else ():
                rows.append({**key, "arm": arm, "adapt_step": 0, **_row(base["before"])})  # the actuator unchanged
                for point in store.load(f"{variant}__seed{seed}__{arm}")["curve"]:
                    rows.append({**key, "arm": arm, "adapt_step": point["step"], **_row(point)})
    return rows


def _row(result: dict[str, Any]) -> dict[str, Any]:
    return {"reward_mean": result["mean"], "reward_std": result["std"], "episodes": len(result["episodes"])}


CSV_COLUMNS = ("algo", "env", "variant", "seed", "arm", "adapt_step", "reward_mean", "reward_std", "episodes")


def write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    """Write ``rows`` as CSV with :data:`CSV_COLUMNS`, atomically."""
    buffer = io.StringIO()
    buffer.write(",".join(CSV_COLUMNS) + "\n")
    for row in rows:
        buffer.write(",".join(_csv_value(row[column]) for column in CSV_COLUMNS) + "\n")
    atomic_write_text(path, buffer.getvalue())


def _csv_value(value: Any) -> str:
    return repr(float(value)) if isinstance(value, float) else str(value)


def _mean_std(values: list[float]) -> str:
    if not values:
        return "-"
    if len(values) == 1:
        return f"{values[0]:.1f}"
    stats = MeanStd.of(values)
    return f"{stats.mean:.1f} ± {stats.std:.1f}"


def summary_table(config: AdaptConfig, rows: list[dict[str, Any]], records: list[dict[str, Any]]) -> str:
    """A Markdown table: per variant, the reward before, right after and at the end of each arm.

    Each entry is the mean over seeds (± standard deviation over seeds) of the mean test reward. Then, for a
    configuration with the recipe, control arms or fresh test episodes (:attr:`AdaptConfig.designed`), the
    control arms and the paired analysis; else each arm's Student-t intervals at each step, as before them.
    """
    final = config.adapt_steps
    lines = [
        f"{config.algo.upper()} on {config.env}, actuator change "
        + ", ".join(f"{k}={v}" for k, v in config.response.items())
        + f"; {final} adaptation steps, {config.eval_episodes} test episodes, seeds {list(config.seeds)}",
        "",
        "| variant | before change | right after | no adaptation | head-only | full | trains (head-only / full) |",
        "|---|---|---|---|---|---|---|",
    ]
    for variant in config.variants:

        def values(arm: str, step: int, variant: str = variant) -> list[float]:
            return [
                r["reward_mean"]
                for r in rows
                if r["variant"] == variant and r["arm"] == arm and r["adapt_step"] == step
            ]

        counts = {
            r["arm"]: r["trainable_parameters"]["actor_trainable"]
            for r in records
            if r.get("variant") == variant and "trainable_parameters" in r
        }
        lines.append(
            f"| {variant} | {_mean_std(values('before_change', 0))} | {_mean_std(values('no_adaptation', 0))} | "
            f"{_mean_std(values('no_adaptation', final))} | {_mean_std(values('head_only', final))} | "
            f"{_mean_std(values('full', final))} | "
            f"{counts.get('head_only', '-')} / {counts.get('full', '-')} actor params |"
        )
    lines += ["", "The critic trains in both fine-tuning arms; 'no adaptation' keeps the weights unchanged."]
    if config.designed:
        return "\n".join([*lines, *_design_lines(config, rows), "", *analysis_lines(config, rows)])
    return "\n".join([*lines, "", *_interval_table(config, rows)])


def _design_lines(config: AdaptConfig, rows: list[dict[str, Any]]) -> list[str]:
    """The recipe, the test episodes and, with control arms, their reward at the last step."""
    rate = "the model's own" if config.adapt_learning_rate is None else f"{config.adapt_learning_rate:g}"
    warmup = f"the first {config.critic_warmup} train the critic only" if config.critic_warmup else "no critic warm-up"
    seeds = config.eval_seeds
    where = "fresh" if config.fresh_test_episodes else "compare's test"
    lines = [
        "",
        f"Recipe: learning rate {rate}; {warmup}; a fresh replay buffer. Test episodes: {where} seeds "
        f"{seeds[0]}..{seeds[-1]}, the same for every arm, variant and seed.",
    ]
    if not config.control:
        return lines
    lines += [
        "",
        "Control arms (the same recipe, the actuator unchanged): mean test reward over seeds (± sd) at step "
        f"{config.adapt_steps}, beside the reward before.",
        "",
        "| variant | before | control head-only | control full |",
        "|---|---|---|---|",
    ]
    for variant in config.variants:
        before = _at(rows, variant, "before_change", 0)
        control = [_at(rows, variant, arm, config.adapt_steps) for arm in CONTROL_ARMS]
        lines.append(f"| {variant} | " + " | ".join(_mean_std(v) for v in [before, *control]) + " |")
    return lines


def _at(rows: list[dict[str, Any]], variant: str, arm: str, step: int) -> list[float]:
    """The per-seed mean test rewards of ``variant`` and ``arm`` at ``step``."""
    return [r["reward_mean"] for r in rows if r["variant"] == variant and r["arm"] == arm and r["adapt_step"] == step]


def _interval_table(config: AdaptConfig, rows: list[dict[str, Any]]) -> list[str]:
    """Per variant and arm, the mean test reward over seeds with its 95 % Student-t interval, at each step."""
    steps = [0, *config.eval_steps]
    lines = [
        "Mean over seeds of the mean test reward [95 % Student-t CI], before the change and at each adaptation "
        "step (step 0: right after the change):",
        "",
        "| variant | arm | before change | " + " | ".join(f"step {step}" for step in steps) + " |",
        "|---|---|---|" + "---|" * len(steps),
    ]
    for variant in config.variants:
        before = [r["reward_mean"] for r in rows if r["variant"] == variant and r["arm"] == "before_change"]
        for arm in ("no_adaptation", "head_only", "full"):
            cells = []
            for step in steps:
                source = "no_adaptation" if step == 0 else arm  # all arms start from the changed, unadapted model
                values = [r["reward_mean"] for r in rows if r["variant"] == variant and r["arm"] == source
                          and r["adapt_step"] == step]  # fmt: skip
                cells.append(_with_interval(values))
            lines.append(f"| {variant} | {arm} | {_with_interval(before)} | " + " | ".join(cells) + " |")
    return lines


def _with_interval(values: list[float]) -> str:
    if not values:
        return "-"
    mean, low, high = t_interval(values)
    return f"{mean:.1f}" + ("" if math.isnan(low) else f" [{low:.1f}, {high:.1f}]")


ARM_STYLES = {
    "no_adaptation": ("tab:gray", "no adaptation"),
    "head_only": ("tab:blue", "head-only"),
    "full": ("tab:red", "full"),
    "control_head_only": ("tab:cyan", "control head-only (actuator unchanged)"),
    "control_full": ("tab:orange", "control full (actuator unchanged)"),
}


def adapt_figure(config: AdaptConfig, rows: list[dict[str, Any]]) -> Figure:
    """Per variant (panel): the mean test reward over seeds against adaptation steps for each arm, with the
    range over seeds as a band, and the mean before the change as a dashed line."""
    variants, n_seeds = config.variants, len(config.seeds)
    fig = Figure(figsize=(4.6 * len(variants), 4.2), layout="constrained")
    axes = fig.subplots(1, len(variants), sharey=True, squeeze=False)[0]
    handles: list[Any] = []
    labels: list[str] = []
    arms = (*ARMS, *CONTROL_ARMS) if config.control else ARMS
    for ax, variant in zip(axes, variants):
        before = [r["reward_mean"] for r in rows if r["variant"] == variant and r["arm"] == "before_change"]
        line = ax.axhline(float(np.mean(before)), color="black", linestyle="--", linewidth=1)
        if not handles:
            handles.append(line)
            labels.append(f"before the change: mean over {n_seeds} seeds")
        for arm in arms:
            steps = sorted({r["adapt_step"] for r in rows if r["variant"] == variant and r["arm"] == arm})
            per_step = [
                [r["reward_mean"] for r in rows if r["variant"] == variant and r["arm"] == arm and r["adapt_step"] == s]
                for s in steps
            ]
            colour, label = ARM_STYLES[arm]
            (mean,) = ax.plot(steps, [np.mean(v) for v in per_step], color=colour, marker="o", markersize=3)
            handle: Any = mean
            if n_seeds > 1:
                band = ax.fill_between(steps, [min(v) for v in per_step], [max(v) for v in per_step], color=colour,
                                       alpha=0.15, lw=0)  # fmt: skip
                handle, label = (mean, band), f"{label}: mean over {n_seeds} seeds (band: lowest to highest seed)"
            if len(handles) < len(arms) + 1:
                handles.append(handle)
                labels.append(label)
        ax.set_title(f"{HEAD_VARIANTS[variant]}", fontsize=9)
        ax.set_xlabel("adaptation steps on the changed env")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("mean test reward")
    fig.legend(handles, labels, loc="outside lower center", ncols=2, fontsize=7,
               handler_map={tuple: HandlerTuple(ndivide=None)})  # fmt: skip
    fig.suptitle(
        f"{config.algo.upper()} {config.env}: " + ", ".join(f"{k}={v}" for k, v in config.response.items()),
        fontsize=10,
    )
    return fig


def plot_curves(config: AdaptConfig, rows: list[dict[str, Any]], path: Path) -> None:
    """Write :func:`adapt_figure` to ``path`` as PNG (the same bytes for the same rows)."""
    atomic_write_bytes(path, png_bytes(adapt_figure(config, rows), dpi=120))
