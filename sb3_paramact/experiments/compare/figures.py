"""The comparison's figures, drawn from the summary, the per-episode rows and the runs' traces (no pyplot).

Each figure shows the unit the statistics use (one score per training seed) beside what it summarises,
labelled axes and legends, and y-limits that one outlier does not stretch. Every figure fits
:data:`MAX_PIXELS` at any seed count and action dimension: where a figure draws seeds one by one it draws
at most :data:`MOST_SEEDS_DRAWN` of each variant (:func:`drawn_seeds`), and at most
:data:`MOST_ACTUATORS_DRAWN` actuators, and its title says which.
"""

from __future__ import annotations

import textwrap
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.legend_handler import HandlerTuple
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.ticker import MaxNLocator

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
#: The resolution of the report's PNGs (:func:`~sb3_paramact.common.plotting.png_bytes`' default).
FIGURE_DPI = 100
#: The largest report figure, ``(width, height)`` in pixels at :data:`FIGURE_DPI`: one page.
MAX_PIXELS = (2000, 2600)
#: Seeds of a variant that a figure of seeds one by one draws: all up to this many, else the seeds at
#: the minimum, quartiles, median and maximum of the test reward (:func:`drawn_seeds`).
MOST_SEEDS_DRAWN = 5
#: Actuators that a figure with a panel per actuator draws: the first this many.
MOST_ACTUATORS_DRAWN = 8
#: The names of the quantiles :func:`drawn_seeds` picks.
_QUANTILE_NAMES = {0.0: "min", 0.25: "Q1", 0.5: "median", 0.75: "Q3", 1.0: "max"}


def page_figure(width: float, height: float) -> Figure:
    """A constrained-layout figure of ``width`` x ``height`` inches, cut to :data:`MAX_PIXELS`."""
    most_width, most_height = (pixels / FIGURE_DPI for pixels in MAX_PIXELS)
    return Figure(figsize=(min(width, most_width), min(height, most_height)), layout="constrained")


def wrap(text: str, width: float, fontsize: float) -> str:
    """``text`` with each of its lines wrapped to fit ``width`` inches at ``fontsize`` points."""
    chars = max(20, int(width * 72 / (0.55 * fontsize)))  # 0.55 em: a wide average glyph of DejaVu Sans
    return "\n".join(textwrap.fill(line, chars) for line in text.split("\n"))


def drawn_seeds(seeds: Sequence[int], scores: Sequence[float], most: int = MOST_SEEDS_DRAWN) -> dict[int, str]:
    """The seeds a figure of seeds one by one draws, in seed order, each with its role.

    All seeds (role ``""``) when there are at most ``most``; else the ``most`` seeds at evenly spaced
    quantiles of ``scores`` (ties broken by seed): for 5, the minimum, quartiles, median and maximum.

    :param seeds: The variant's seeds
    :param scores: Each seed's score (the mean test reward of its best model)
    :param most: How many seeds to draw at most (at least 2)
    """
    if len(seeds) <= most:
        return {int(seed): "" for seed in seeds}
    ranked = sorted(zip(scores, seeds))
    picks = {}
    for q in np.linspace(0.0, 1.0, most):
        _, seed = ranked[int(np.floor(q * (len(ranked) - 1) + 0.5))]
        picks[int(seed)] = _QUANTILE_NAMES.get(float(q), f"{100 * q:.0f} %")
    return dict(sorted(picks.items()))


def seeds_caption(seeds: Sequence[int], scores: Sequence[float]) -> str:
    """Which seeds :func:`drawn_seeds` draws, in words: ``all 5 seeds``, or ``5 of 40 seeds, at the quantiles
    of the test reward: 7 (min), ...``."""
    picks = drawn_seeds(seeds, scores)
    if len(picks) == len(seeds):
        return f"all {len(seeds)} seeds" if len(seeds) != 1 else "its only seed"
    chosen = ", ".join(f"{seed} ({role})" for seed, role in picks.items())
    return f"{len(picks)} of {len(seeds)} seeds, at the quantiles of the test reward: {chosen}"


def _test_score(run: dict[str, Any]) -> float:
    """A run's mean test reward (its ``seed_scores`` entry in the summary)."""
    return float(np.mean([e["reward"] for e in run["episodes"]]))


def _drawn(runs: Traced) -> list[tuple[dict[str, Any], dict[str, np.ndarray], str]]:
    """The runs :func:`drawn_seeds` picks, in seed order, with their roles."""
    if len(runs) <= MOST_SEEDS_DRAWN:
        return [(run, trace, "") for run, trace in runs]
    picks = drawn_seeds([run["config"]["seed"] for run, _ in runs], [_test_score(run) for run, _ in runs])
    by_seed = {int(run["config"]["seed"]): (run, trace) for run, trace in runs}
    return [(*by_seed[seed], role) for seed, role in picks.items()]


def _seed_label(seed: int, role: str) -> str:
    return f"seed {seed}" + (f" ({role})" if role else "")


def _actuators_note(n_shown: int, n_act: int) -> str:
    return f"; actuators 0-{n_shown - 1} of {n_act}" if n_shown < n_act else ""


def _seeds_note(drawn: dict[str, int], ran: dict[str, int]) -> str:
    """How many seeds of each variant a figure draws, where it is not all of them."""
    cut = [f"{LABELS[v]} {drawn[v]} of {ran[v]}" for v in drawn if drawn[v] < ran[v]]
    if not cut:
        return ""
    return f"\nseeds drawn ({', '.join(cut)}): those at the min, quartiles, median and max of the test reward"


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
    fig = page_figure(6.8, 4.4)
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
    """Per variant: every test episode's reward (violin), each seed's mean (one dot per seed, in seed order) and
    the mean of the seeds with its 95 % t-interval, for episode reward and step reward. The y-range holds
    every seed's mean and interval and the bulk of the episodes; episodes beyond it are counted in a note."""
    present = [v for v in ORDER if any(r["variant"] == v for r in rows)]
    stacked = len(present) > 2
    width = max(7.0, 2.0 * len(present) + 1.0) if stacked else 8.8
    fig = page_figure(width, 7.4 if stacked else 4.2)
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
            offsets = x + 0.12 + (np.linspace(-0.08, 0.08, len(seeds)) if len(seeds) > 1 else np.zeros(1))
            ax.plot(offsets, means, "o", color=colour, mec="black", mew=0.5, ms=5, gid=f"seeds:{variant}")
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
                "one seed's mean (left to right: seed order)",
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
    """The actions of each variant's drawn seeds' best models (:func:`drawn_seeds`) on the same test episode
    over its first ``window`` steps: one panel per actuator (row, the first :data:`MOST_ACTUATORS_DRAWN`) and
    variant (column), each seed in a lane of its own."""
    present = [v for v in ORDER if v in traces]
    drawn = {v: _drawn(traces[v]) for v in present}
    first_run, first_trace = traces[present[0]][0]
    n_act = first_trace["actions"].shape[1]
    n_shown = min(n_act, MOST_ACTUATORS_DRAWN)
    names = actuator_names(first_run["config"]["settings"], n_act)
    n_lanes = max(len(drawn[v]) for v in present)
    fig = page_figure(max(6.0, 3.1 * len(present) + 0.6), 1.2 + (0.35 * n_lanes + 0.5) * n_shown)
    steps = min(window, max(len(t["actions"]) for v in present for _, t in traces[v]))
    for row in range(n_shown):
        bound = max(float(np.abs(t["actions"][:steps, row]).max()) for v in present for _, t, _ in drawn[v]) or 1.0
        for col, variant in enumerate(present):
            ax = fig.add_subplot(n_shown, len(present), row * len(present) + col + 1)
            centres, labels = [], []
            for lane, (run, trace, role) in enumerate(drawn[variant]):
                centre = -2.4 * lane
                actions = trace["actions"][:steps, row] / bound
                ax.plot(
                    actions + centre, color=COLOURS[variant], lw=0.8, gid=f"trace:{variant}:{run['config']['seed']}"
                )
                ax.axhline(centre, color="grey", lw=0.3)
                centres.append(centre)
                labels.append(_seed_label(run["config"]["seed"], role))
            ax.set_yticks(centres, labels, fontsize=6)
            ax.set_ylim(-2.4 * (n_lanes - 1) - 1.2, 1.2)
            ax.set_xlim(0, steps - 1)
            ax.tick_params(axis="x", labelsize=6)
            if col == 0:
                ax.set_ylabel(f"{names[row]}\n(each lane ±{bound:.2g})", fontsize=7)
            if row == 0:
                changes = ", ".join(
                    f"{np.mean([e['mean_abs_delta'] for e in run['episodes']]):.2f}" for run, _, _ in drawn[variant]
                )
                title = f"{LABELS[variant]}\n|Δa| by lane: {changes}"
                ax.set_title(wrap(title, fig.get_figwidth() / len(present), 7), fontsize=7)
            if row == n_shown - 1:
                ax.set_xlabel("step of the episode", fontsize=7)
    notes = _seeds_note({v: len(drawn[v]) for v in present}, {v: len(traces[v]) for v in present})
    title = (
        f"{env}: actions of each seed's best model on test episode 0, steps 0-{steps - 1}"
        f"{_actuators_note(n_shown, n_act)}\n|Δa|: mean abs action change per step over the seed's test "
        f"episodes (actions scaled to [-1, 1]){notes}"
    )
    fig.suptitle(wrap(title, fig.get_figwidth(), 8), fontsize=8)
    return fig


def activation_figure(env: str, runs: Traced, n_states: int = 40) -> Figure:
    """The learned activation curves along test episode 0 of the drawn seeds' best models (:func:`drawn_seeds`):
    one panel per seed and actuator (seeds in rows, the first :data:`MOST_ACTUATORS_DRAWN` actuators in
    columns; seeds side by side for a single actuator)."""
    drawn = _drawn(runs)
    first_run, first_trace = runs[0]
    n_act = first_trace["k"].shape[1]
    n_shown = min(n_act, MOST_ACTUATORS_DRAWN)
    names = actuator_names(first_run["config"]["settings"], n_act)[:n_shown]
    squash_name = first_run["config"]["settings"].get("policy_kwargs", {}).get("squash", "tanh")
    n_rows, n_cols = (1, len(drawn)) if n_act == 1 else (len(drawn), n_shown)
    fig = page_figure(max(6.0, 2.3 * n_cols + 1.4), 1.3 + 2.0 * n_rows)
    all_axes: list[Axes] = []
    for index, (run, trace, role) in enumerate(drawn):
        k, x0 = trace["k"][:, :n_shown], trace["x0"][:, :n_shown]
        picks = np.unique(np.linspace(0, len(k) - 1, n_states).round().astype(int))
        axes = [fig.add_subplot(n_rows, n_cols, index * n_shown + i + 1) for i in range(n_shown)]
        draw_activation_curves(
            fig,
            [f"{name}, {_seed_label(run['config']['seed'], role)}" for name in names],
            k[picks],
            x0[picks],
            picks / max(len(k) - 1, 1),
            SQUASH_FUNCTIONS[squash_name],
            (float(trace["k_range"][0]), float(trace["k_range"][1])),
            axes=axes,
            colorbar=False,
        )
        for ax in axes:
            ax.set_title(wrap(ax.get_title(), fig.get_figwidth() / n_cols, 8), fontsize=8)
            ax.xaxis.set_major_locator(MaxNLocator(5))
            ax.set_yticks([-1.0, 0.0, 1.0])
        all_axes += axes
    for position, ax in enumerate(all_axes):
        row, col = divmod(position, n_cols)
        if row < n_rows - 1:
            ax.set_xlabel("")
        if col > 0:  # the rows share the y range: one scale per row
            ax.set_ylabel("")
            ax.tick_params(labelleft=False)
    progress_colorbar(fig, all_axes)
    title = (
        f"{env}: learned activation of each seed's best model along test episode 0"
        f"{_actuators_note(n_shown, n_act)}\ndashed: tanh(x); dotted grey: slopes k_min and k_max"
        f"{_seeds_note({NEW: len(drawn)}, {NEW: len(runs)})}"
    )
    fig.suptitle(wrap(title, fig.get_figwidth(), 8), fontsize=8)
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
