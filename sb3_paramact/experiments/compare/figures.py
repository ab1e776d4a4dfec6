"""The comparison's figures, drawn from the summary, the per-episode rows and the runs' traces (no pyplot).

Each figure shows the unit the statistics use (one score per training seed) beside what it summarises,
every seed where the claim is about spread, labelled axes and legends, and y-limits that one outlier
does not stretch.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.legend_handler import HandlerTuple
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from sb3_paramact.common.plotting import draw_activation_curves, progress_colorbar, robust_limits
from sb3_paramact.experiments.common.variants import VARIANTS
from sb3_paramact.experiments.stats import t_interval
from sb3_paramact.heads.layers import SQUASH_FUNCTIONS

NEW, BASELINE = "param", "classic"
LABELS = {name: variant.label for name, variant in VARIANTS.items()}
#: Report order: the paper's pair first (baseline, then param), then the others as :data:`VARIANTS` lists them.
ORDER: tuple[str, ...] = (BASELINE, NEW, *(v for v in VARIANTS if v not in (NEW, BASELINE)))
_PALETTE = ("tab:orange", "tab:blue", "tab:gray", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink")
COLOURS = dict(zip(ORDER, _PALETTE))
#: The steps of the traced test episode that the action figure shows: long enough to see a policy's rhythm,
#: short enough to tell one switch from the next.
ACTION_WINDOW = 100


def actuator_names(settings: dict[str, Any], n: int) -> list[str]:
    """The ``actuator_names`` of the settings' ``ParamActivationCallback`` entry, else ``a0, a1, ...``."""
    entries = settings.get("callback") or []
    for entry in entries if isinstance(entries, list) else [entries]:
        if isinstance(entry, dict):
            for kwargs in entry.values():
                names = (kwargs or {}).get("actuator_names")
                if names is not None and len(names) == n:
                    return [str(name) for name in names]
    return [f"a{i}" for i in range(n)]


def _mark_clipped(ax: Axes, x: np.ndarray, y: np.ndarray, low: float, colour: str | None) -> tuple[float, float]:
    """Mark the points of ``(x, y)`` below ``low`` on the lower edge; the lowest one's ``(y, x)`` (inf if none)."""
    below = np.isfinite(y) & (y < low)
    if not below.any():
        return np.inf, np.nan
    ax.plot(x[below], np.full(below.sum(), low), "v", color=colour, ms=6, clip_on=False, zorder=5, gid="clipped")
    lowest = int(np.argmin(np.where(below, y, np.inf)))
    return float(y[lowest]), float(x[lowest])


def training_figure(env: str, summary: dict[str, Any]) -> Figure:
    """Mean evaluation reward over seeds with its 95 % t-interval, per variant, against training steps; means
    below the robust y-range are marked on the lower edge and the lowest is named."""
    fig = Figure(figsize=(6.8, 4.4), layout="constrained")
    ax = fig.add_subplot()
    handles: list[Any] = []
    labels, plotted = [], []
    present = [v for v in ORDER if v in summary["variants"]]
    for variant in present:
        data = summary["variants"][variant]
        curve, colour = data["curve"], COLOURS.get(variant)
        steps = np.asarray(curve["timestep"], np.float64)
        mean = np.asarray(curve["mean"], np.float64)
        low, high = np.asarray(curve["low"], np.float64), np.asarray(curve["high"], np.float64)
        (line,) = ax.plot(steps, mean, color=colour, lw=1.4)
        plotted += [mean]
        if np.isfinite(low).all():
            band = ax.fill_between(steps, low, high, color=colour, alpha=0.2, lw=0)
            handles.append((line, band))
            labels.append(f"{LABELS[variant]}: mean, 95 % CI over {data['runs']} seeds")
            plotted += [low, high]
        else:
            handles.append(line)
            labels.append(f"{LABELS[variant]}: {data['runs']} seed")
    y_low, y_high = robust_limits(np.concatenate(plotted) if plotted else [])
    lowest = (np.inf, np.nan, "")
    for variant in present:
        curve = summary["variants"][variant]["curve"]
        x, y = np.asarray(curve["timestep"], float), np.asarray(curve["mean"], float)
        value, step = _mark_clipped(ax, x, y, y_low, COLOURS.get(variant))
        if value < lowest[0]:
            lowest = (value, step, LABELS[variant])
    ax.set_ylim(y_low, y_high)
    if np.isfinite(lowest[0]):
        ax.text(0.01, 0.02, f"\u25bc mean below the axis; lowest {lowest[0]:.0f} ({lowest[2]}, step {lowest[1]:.0f})",
                transform=ax.transAxes, fontsize=7, va="bottom")  # fmt: skip
    ax.set(xlabel="environment steps", ylabel="mean evaluation episode reward", title=f"{env}: sample efficiency")
    ax.grid(alpha=0.3)
    fig.legend(handles, labels, loc="outside lower center", ncols=2 if len(handles) > 2 else 1,
               handler_map={tuple: HandlerTuple(ndivide=None)}, fontsize=7)  # fmt: skip
    return fig


def _seed_values(rows: list[dict[str, Any]], variant: str, key: str) -> tuple[list[int], np.ndarray]:
    """The seeds of ``variant`` and each one's mean of ``key`` over its test episodes."""
    seeds = sorted({int(r["seed"]) for r in rows if r["variant"] == variant})
    means = [np.mean([r[key] for r in rows if r["variant"] == variant and int(r["seed"]) == s]) for s in seeds]
    return seeds, np.asarray(means, np.float64)


def rewards_figure(env: str, rows: list[dict[str, Any]]) -> Figure:
    """Per variant: every test episode's reward (violin), each seed's mean (one dot per seed, numbered) and
    the mean of the seeds with its 95 % t-interval, for episode reward and step reward. The y-range holds
    every seed's mean and interval and the bulk of the episodes; episodes beyond it are counted in a note."""
    present = [v for v in ORDER if any(r["variant"] == v for r in rows)]
    stacked = len(present) > 2
    width = max(7.0, 2.0 * len(present) + 1.0) if stacked else 8.8
    fig = Figure(figsize=(width, 7.4 if stacked else 4.2), layout="constrained")
    panels = (
        ("reward", "episode reward", "episode reward"),
        ("step_reward", "step reward", "step reward (reward / length)"),
    )
    for i, (key, label, title) in enumerate(panels):
        ax = fig.add_subplot(2, 1, i + 1) if stacked else fig.add_subplot(1, 2, i + 1)
        shown = []
        for x, variant in enumerate(present):
            colour = COLOURS[variant]
            episodes = np.asarray([r[key] for r in rows if r["variant"] == variant], np.float64)
            if episodes.size > 2 and np.ptp(episodes) > 0:
                parts = ax.violinplot([episodes], positions=[x - 0.18], widths=0.32, showextrema=False)
                for body in parts["bodies"]:  # type: ignore[attr-defined]
                    body.set_facecolor(colour)
                    body.set_alpha(0.3)
            else:
                ax.plot(np.full(episodes.size, x - 0.18), episodes, "_", color=colour, ms=12)
            seeds, means = _seed_values(rows, variant, key)
            offsets = x + 0.12 + (np.linspace(-0.06, 0.06, len(seeds)) if len(seeds) > 1 else np.zeros(1))
            ax.plot(offsets, means, "o", color=colour, mec="black", mew=0.5, ms=5, gid=f"seeds:{variant}")
            for seed, ox, value in zip(seeds, offsets, means):
                ax.annotate(str(seed), (ox, value), xytext=(3, 0), textcoords="offset points", fontsize=5, va="center")
            mean, low, high = t_interval(means)
            shown += [*means, low, high]
            if np.isfinite(low):
                ax.errorbar([x + 0.3], [mean], yerr=[[mean - low], [high - mean]], fmt="D", color="black", ms=4,
                            capsize=3, lw=1)  # fmt: skip
            else:
                ax.plot([x + 0.3], [mean], "D", color="black", ms=4)
        episodes = np.asarray([r[key] for r in rows], np.float64)
        y_low, y_high = robust_limits(episodes)
        kept = np.asarray([v for v in shown if np.isfinite(v)])
        y_low, y_high = min(y_low, *kept) if kept.size else y_low, max(y_high, *kept) if kept.size else y_high
        ax.set_ylim(y_low, y_high)
        outside = episodes[(episodes < y_low) | (episodes > y_high)]
        if outside.size:
            ax.text(0.01, 0.01, f"{outside.size} of {episodes.size} episodes beyond the axis (from "
                    f"{outside.min():.3g} to {outside.max():.3g})", transform=ax.transAxes, fontsize=6,
                    va="bottom")  # fmt: skip
        ax.set_xticks(range(len(present)), [LABELS[v] for v in present], fontsize=7, rotation=12 if not stacked else 0)
        ax.set(ylabel=label, title=title)
        ax.grid(axis="y", alpha=0.3)
        if i == 0:
            handles = [
                Patch(color="grey", alpha=0.3),
                Line2D([], [], ls="", marker="o", color="grey", mec="black", mew=0.5),
                Line2D([], [], ls="-", marker="D", color="black", ms=4),
            ]
            labels = [
                "all test episodes, seeds pooled",
                "one seed's mean (numbered by seed)",
                "mean of the seeds, 95 % t-CI",
            ]
            fig.legend(handles, labels, loc="outside lower center", ncols=3, fontsize=7)
    fig.suptitle(f"{env}: test episodes of each seed's best model", fontsize=10)
    return fig


def best_run(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The run with the highest mean test reward."""
    return max(runs, key=lambda run: run["test_mean_reward"])


def load_trace(out_dir: Path, run_id: str) -> dict[str, np.ndarray]:
    """The traced test episode of a run (observations, actions, rewards, and ``k``, ``x0`` for a ParamTanh head)."""
    with np.load(out_dir / "runs" / run_id / "trace.npz") as data:
        return {key: data[key] for key in data.files}


Traced = list[tuple[dict[str, Any], dict[str, np.ndarray]]]


def actions_figure(env: str, traces: dict[str, Traced], window: int = ACTION_WINDOW) -> Figure:
    """The actions of every seed's best model on the same test episode over its first ``window`` steps: one
    panel per actuator (row) and variant (column), each seed in a lane of its own."""
    present = [v for v in ORDER if v in traces]
    first_run, first_trace = traces[present[0]][0]
    n_act = first_trace["actions"].shape[1]
    names = actuator_names(first_run["config"]["settings"], n_act)
    n_lanes = max(len(traces[v]) for v in present)
    fig = Figure(figsize=(3.1 * len(present) + 0.6, 0.9 + (0.35 * n_lanes + 0.5) * n_act), layout="constrained")
    steps = min(window, max(len(t["actions"]) for v in present for _, t in traces[v]))
    for row in range(n_act):
        bound = max(float(np.abs(t["actions"][:steps, row]).max()) for v in present for _, t in traces[v]) or 1.0
        for col, variant in enumerate(present):
            ax = fig.add_subplot(n_act, len(present), row * len(present) + col + 1)
            centres, labels = [], []
            for lane, (run, trace) in enumerate(traces[variant]):
                centre = -2.4 * lane
                actions = trace["actions"][:steps, row] / bound
                ax.plot(
                    actions + centre, color=COLOURS[variant], lw=0.8, gid=f"trace:{variant}:{run['config']['seed']}"
                )
                ax.axhline(centre, color="grey", lw=0.3)
                centres.append(centre)
                labels.append(f"seed {run['config']['seed']}")
            ax.set_yticks(centres, labels, fontsize=6)
            ax.set_ylim(-2.4 * (n_lanes - 1) - 1.2, 1.2)
            ax.set_xlim(0, steps - 1)
            ax.tick_params(axis="x", labelsize=6)
            if col == 0:
                ax.set_ylabel(f"{names[row]}\n(each lane ±{bound:.2g})", fontsize=7)
            if row == 0:
                changes = ", ".join(
                    f"{np.mean([e['mean_abs_delta'] for e in run['episodes']]):.2f}" for run, _ in traces[variant]
                )
                ax.set_title(f"{LABELS[variant]}\n|Δa| by seed: {changes}", fontsize=7)
            if row == n_act - 1:
                ax.set_xlabel("step of the episode", fontsize=7)
    fig.suptitle(
        f"{env}: actions of each seed's best model on test episode 0, steps 0-{steps - 1}\n"
        "|Δa|: mean abs action change per step over the seed's test episodes (actions scaled to [-1, 1])",
        fontsize=8,
    )
    return fig


def activation_figure(env: str, runs: Traced, n_states: int = 40) -> Figure:
    """The learned activation curves along test episode 0 of every seed's best model: one panel per seed and
    actuator (seeds in rows, actuators in columns; seeds side by side for a single actuator)."""
    first_run, first_trace = runs[0]
    n_act = first_trace["k"].shape[1]
    names = actuator_names(first_run["config"]["settings"], n_act)
    squash_name = first_run["config"]["settings"].get("policy_kwargs", {}).get("squash", "tanh")
    n_rows, n_cols = (1, len(runs)) if n_act == 1 else (len(runs), n_act)
    fig = Figure(figsize=(max(5.5, 2.3 * n_cols + 1.4), 1.0 + 2.0 * n_rows), layout="constrained")
    all_axes: list[Axes] = []
    for index, (run, trace) in enumerate(runs):
        k, x0 = trace["k"], trace["x0"]
        picks = np.unique(np.linspace(0, len(k) - 1, n_states).round().astype(int))
        axes = [fig.add_subplot(n_rows, n_cols, index * n_act + i + 1) for i in range(n_act)]
        draw_activation_curves(
            fig,
            [f"{name}, seed {run['config']['seed']}" for name in names],
            k[picks],
            x0[picks],
            picks / max(len(k) - 1, 1),
            SQUASH_FUNCTIONS[squash_name],
            (float(trace["k_range"][0]), float(trace["k_range"][1])),
            axes=axes,
            colorbar=False,
        )
        all_axes += axes
    for position, ax in enumerate(all_axes):
        row, col = divmod(position, n_cols)
        if row < n_rows - 1:
            ax.set_xlabel("")
        if col > 0:
            ax.set_ylabel("")
    progress_colorbar(fig, all_axes)
    fig.suptitle(
        f"{env}: learned activation of each seed's best model along test episode 0\n"
        "dashed: tanh(x); dotted grey: slopes k_min and k_max",
        fontsize=8,
    )
    return fig


def env_figures(
    out_dir: Path,
    env: str,
    by_variant: dict[str, list[dict[str, Any]]],
    summary: dict[str, Any],
    rows: list[dict[str, Any]],
) -> dict[str, Figure]:
    """Every figure of one environment's section, by name.

    :param out_dir: The folder whose ``runs/`` hold the traces
    :param env: The environment id
    :param by_variant: Variant -> its finished records, sorted by seed
    :param summary: The environment's summary (:func:`~sb3_paramact.experiments.compare.report.summarise_env`)
    :param rows: The environment's test-episode rows
    """
    figures = {"training": training_figure(env, summary), "rewards": rewards_figure(env, rows)}
    traces = {v: [(run, load_trace(out_dir, run["run_id"])) for run in runs] for v, runs in by_variant.items()}
    figures["actions"] = actions_figure(env, traces)
    if NEW in traces and all("k" in trace for _, trace in traces[NEW]):
        figures["activation"] = activation_figure(env, traces[NEW])
    return figures
