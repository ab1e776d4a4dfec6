"""The figures of an environment's declared claims, drawn from its summary's ``claims`` entries (no pyplot).

``looks``: at each planned look, the repeated interval of the difference that the verdict reads, against
zero and the claimed difference, the look's boundary under it and the look that decided marked. ``seeds``:
the claim's primary measure seed by seed for both variants, the pairs joined where the claim is paired.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator

from sb3_paramact.experiments.compare.claims import MEASURES
from sb3_paramact.experiments.compare.figures import COLOURS, LABELS, page_figure, wrap
from sb3_paramact.experiments.sequential import NOT_DECIDED

#: Looks whose seed count and boundary label the x axis: at most this many, evenly spaced.
MOST_LOOK_LABELS = 10
_DECIDED_COLOUR = "tab:red"


def _outcome(entry: dict[str, Any]) -> str:
    """The claim's verdict and the look it was reached at, in words."""
    looks, planned = entry["looks"], entry["planned_looks"]
    if not looks:
        return f"no look yet (the first is at {planned[0]} seeds per variant)"
    where = f"look {len(looks)} of {len(planned)} ({looks[-1]['n']} seeds per variant)"
    if entry["verdict"] == NOT_DECIDED:
        return f"not decided after {where}"
    return f"{entry['verdict']} at {where}"


def _look_ticks(ax: Axes, entry: dict[str, Any]) -> None:
    """Label the planned looks on the x axis with their seeds per variant and boundary z (every k-th of many)."""
    planned, bounds = entry["planned_looks"], entry["bounds"]
    step = max(1, math.ceil(len(planned) / MOST_LOOK_LABELS))
    last = len(planned) - 1
    shown = list(range(0, last, step))
    if shown and last - shown[-1] < step:  # the last look is always labelled, in place of a neighbour too close
        shown.pop()
    shown.append(last)
    ax.set_xticks([planned[i] for i in shown], [f"{planned[i]}\nz {bounds[i]:.2f}" for i in shown], fontsize=6)
    ax.set_xticks(planned, minor=True)
    span = planned[-1] - planned[0] or 1
    ax.set_xlim(planned[0] - 0.06 * span - 0.5, planned[-1] + 0.06 * span + 0.5)


def _draw_looks(ax: Axes, entry: dict[str, Any]) -> None:
    """One claim's panel of the looks figure."""
    looks, claimed = entry["looks"], entry["direction"] * entry["size"]
    ax.axhline(0.0, color="black", lw=0.8)
    ax.axhline(claimed, color="tab:green", lw=1.0, ls="--")
    reached = [look for look in looks if math.isfinite(look["low"]) and math.isfinite(look["high"])]
    # One first look with very few seeds has an interval hundreds of times the claim: the axis holds the
    # differences, zero, the claim and the last interval, and cuts the rest at its edge, marked.
    core = [0.0, claimed, *(look["difference"] for look in looks)]
    if reached:
        core += [reached[-1]["low"], reached[-1]["high"]]
    low, high = min(core), max(core)
    pad = 0.5 * (high - low or abs(claimed) or 1.0)
    y_low, y_high = low - pad, high + pad
    for k, look in enumerate(looks):
        decided = k == len(looks) - 1 and look["verdict"] != NOT_DECIDED
        colour = _DECIDED_COLOUR if decided else "black"
        lo, hi = max(look["low"], y_low), min(look["high"], y_high)
        ax.plot([look["n"], look["n"]], [lo, hi], color=colour, lw=1.6, gid=f"interval:{look['n']}")
        ax.plot([look["n"]], [look["difference"]], "o", color=colour, ms=5 if not decided else 8, mec="black", mew=0.5)
        for end, edge, marker in ((look["low"], y_low, "v"), (look["high"], y_high, "^")):
            if end < y_low or end > y_high:
                ax.plot([look["n"]], [edge], marker, color=colour, ms=6, clip_on=False, gid="cut")
    ax.set_ylim(y_low, y_high)
    _look_ticks(ax, entry)
    ax.grid(alpha=0.3)
    intervals = "paired t" if entry["paired"] else "Welch t"
    ax.set_xlabel(
        f"seeds per variant at each planned look (under it: the look's boundary z; its {intervals} interval "
        "has that z's two-sided confidence)",
        fontsize=7,
    )
    ax.set_ylabel(f"difference {entry['new']} - {entry['baseline']}", fontsize=7)
    ax.tick_params(axis="y", labelsize=6)
    title = f"{entry['new']} vs {entry['baseline']}, {MEASURES[entry['measure']]}: {_outcome(entry)}"
    ax.set_title(wrap(title, 6.6, 8), fontsize=8)


def looks_figure(env: str, claims: dict[str, dict[str, Any]]) -> Figure:
    """The sequential looks of each of ``env``'s claims (a panel each): the repeated interval of the difference
    at each look reached, zero, the claimed difference and the look that decided.

    :param env: The environment id
    :param claims: Pair -> its entry of the summary's ``claims`` (as
        :func:`~sb3_paramact.experiments.compare.verdicts.judge` writes it)
    """
    fig = page_figure(7.2, 0.9 + 3.2 * len(claims))
    for i, entry in enumerate(claims.values()):
        _draw_looks(fig.add_subplot(len(claims), 1, i + 1), entry)
    handles = [
        Line2D([], [], color="black", lw=1.6, marker="o", ms=5, mec="black", mew=0.5),
        Line2D([], [], color=_DECIDED_COLOUR, lw=1.6, marker="o", ms=8, mec="black", mew=0.5),
        Line2D([], [], color="tab:green", lw=1.0, ls="--"),
        Line2D([], [], color="black", lw=0.8),
        Line2D([], [], ls="", marker="^", color="black", ms=6),
    ]
    labels = [
        "difference and its repeated interval at a look",
        "the look that decided",
        "claimed difference",
        "zero",
        "interval cut at the axis",
    ]
    fig.legend(handles, labels, loc="outside lower center", ncols=3, fontsize=7)
    fig.suptitle(f"{env}: the claims' sequential looks", fontsize=10)
    return fig


def _draw_seeds(ax: Axes, summary: dict[str, Any], entry: dict[str, Any]) -> None:
    """One claim's panel of the per-seed figure."""
    measure, new, base = entry["measure"], entry["new"], entry["baseline"]
    variants = summary["variants"]
    offsets = {new: 0.12, base: -0.12}
    for variant in (base, new):
        seeds = np.asarray(variants[variant]["seeds"], np.float64)
        values = np.asarray(variants[variant][measure], np.float64)
        ax.plot(seeds + offsets[variant], values, "o", color=COLOURS.get(variant), ms=4, mec="black", mew=0.4,
                gid=f"seeds:{variant}", label=f"{LABELS.get(variant, variant)}: one seed")  # fmt: skip
        if values.size:
            ax.axhline(float(values.mean()), color=COLOURS.get(variant), lw=1.0, ls="--",
                       label=f"{LABELS.get(variant, variant)}: mean of its {values.size} seeds")  # fmt: skip
    if entry["paired"]:
        pairs = min(len(variants[new][measure]), len(variants[base][measure]))
        for i in range(pairs):
            x = variants[new]["seeds"][i]
            ax.plot([x + offsets[base], x + offsets[new]], [variants[base][measure][i], variants[new][measure][i]],
                    color="grey", lw=0.6, zorder=1, gid=f"pair:{i}")  # fmt: skip
    looks = entry["looks"]
    if looks and looks[-1]["verdict"] != NOT_DECIDED:
        n = looks[-1]["n"]
        beyond = [s for v in (new, base) for s in variants[v]["seeds"][n:]]
        if beyond:
            ax.axvspan(min(beyond) - 0.5, max(beyond) + 0.5, color="grey", alpha=0.12, lw=0,
                       label=f"seeds after the look that decided ({n} per variant)")  # fmt: skip
    ax.xaxis.set_major_locator(MaxNLocator(nbins=12, integer=True))
    ax.tick_params(labelsize=6)
    ax.grid(alpha=0.3)
    ax.set_xlabel("training seed", fontsize=7)
    ax.set_ylabel(MEASURES[measure], fontsize=7)
    joined = "lines join seed i of both (paired)" if entry["paired"] else "unpaired"
    ax.set_title(wrap(f"{new} vs {base}, {MEASURES[measure]} per seed; {joined}", 6.6, 8), fontsize=8)
    ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)


def per_seed_figure(env: str, summary: dict[str, Any]) -> Figure:
    """Each claim's primary measure seed by seed, both variants (a panel per claim): every seed drawn.

    :param env: The environment id
    :param summary: The environment's summary, with its ``claims``
    """
    claims = summary["claims"]
    fig = page_figure(9.0, 0.7 + 3.0 * len(claims))
    for i, entry in enumerate(claims.values()):
        _draw_seeds(fig.add_subplot(len(claims), 1, i + 1), summary, entry)
    fig.suptitle(f"{env}: each claim's primary measure, seed by seed", fontsize=10)
    return fig


def claim_figures(env: str, summary: dict[str, Any]) -> dict[str, Figure]:
    """The claims' figures of one environment's section, by name (none where it has no claim)."""
    claims = summary.get("claims") or {}
    if not claims:
        return {}
    return {"looks": looks_figure(env, claims), "seeds": per_seed_figure(env, summary)}
