"""The comparison's figures, drawn from the summary, the per-episode rows and the runs' traces (no pyplot)."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from sb3_paramact.experiments.common.variants import VARIANTS
from sb3_paramact.layers import SQUASH_FUNCTIONS
from sb3_paramact.plotting import draw_activation_curves

NEW, BASELINE = "param", "classic"
LABELS = {name: variant.label for name, variant in VARIANTS.items()}
#: Report order: the paper's pair first (baseline, then param), then the others as :data:`VARIANTS` lists them.
ORDER: tuple[str, ...] = (BASELINE, NEW, *(v for v in VARIANTS if v not in (NEW, BASELINE)))
_PALETTE = ("tab:orange", "tab:blue", "tab:gray", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink")
COLOURS = dict(zip(ORDER, _PALETTE))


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


def png_bytes(figure: Figure) -> bytes:
    FigureCanvasAgg(figure)
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=100)
    return buffer.getvalue()


def training_figure(env: str, summary: dict[str, Any]) -> Figure:
    fig = Figure(figsize=(6, 3.6), layout="constrained")
    ax = fig.add_subplot()
    for variant, data in summary["variants"].items():
        curve = data["curve"]
        ax.plot(curve["timestep"], curve["mean"], color=COLOURS.get(variant), label=f"{LABELS[variant]} (mean)")
        low, high = np.array(curve["low"], float), np.array(curve["high"], float)
        if np.isfinite(low).all():
            ax.fill_between(curve["timestep"], low, high, color=COLOURS.get(variant), alpha=0.2, label="95 % CI")
    ax.set(xlabel="environment steps", ylabel="evaluation episode reward", title=f"{env}: sample efficiency")
    ax.legend(fontsize=7)
    return fig


def rewards_figure(env: str, rows: list[dict[str, Any]]) -> Figure:
    fig = Figure(figsize=(8, 3.2), layout="constrained")
    for i, (key, label) in enumerate((("reward", "episode reward"), ("step_reward", "step reward"))):
        ax = fig.add_subplot(1, 2, i + 1)
        values = {v: [r[key] for r in rows if r["variant"] == v] for v in ORDER}
        finite = [x for vs in values.values() for x in vs]
        bins: Any = np.linspace(min(finite), max(finite), 31) if finite and min(finite) < max(finite) else 10
        for variant, data in values.items():
            if data:
                ax.hist(data, bins=bins, alpha=0.5, color=COLOURS[variant], label=LABELS[variant])
        ax.set(xlabel=label, ylabel="test episodes", title=f"{env}: {label}")
        ax.legend(fontsize=7)
    return fig


def best_run(runs: list[dict[str, Any]]) -> dict[str, Any]:
    return max(runs, key=lambda run: run["test_mean_reward"])


def load_trace(out_dir: Path, run_id: str) -> dict[str, np.ndarray]:
    with np.load(out_dir / "runs" / run_id / "trace.npz") as data:
        return {key: data[key] for key in data.files}


def actions_figure(env: str, traces: dict[str, tuple[dict[str, Any], dict[str, np.ndarray]]]) -> Figure:
    n = next(iter(traces.values()))[1]["actions"].shape[1]
    names = actuator_names(next(iter(traces.values()))[0]["config"]["settings"], n)
    fig = Figure(figsize=(7, 1.2 + 1.6 * n), layout="constrained")
    for i, name in enumerate(names):
        ax = fig.add_subplot(n, 1, i + 1)
        for variant, (run, trace) in traces.items():
            label = f"{LABELS[variant]}, seed {run['config']['seed']} (episode reward {trace['rewards'].sum():.1f})"
            ax.plot(trace["actions"][:, i], color=COLOURS[variant], lw=1, label=label)
        ax.set(ylabel=name)
        if i == 0:
            ax.set_title(f"{env}: actions of the best models on the same test episode", fontsize=9)
            ax.legend(fontsize=7)
    ax.set(xlabel="step")
    return fig


def activation_figure(env: str, run: dict[str, Any], trace: dict[str, np.ndarray], n_states: int = 40) -> Figure:
    k, x0 = trace["k"], trace["x0"]
    names = actuator_names(run["config"]["settings"], k.shape[1])
    squash_name = run["config"]["settings"].get("policy_kwargs", {}).get("squash", "tanh")
    picks = np.unique(np.linspace(0, len(k) - 1, n_states).round().astype(int))
    n_cols = min(len(names), 4)
    fig = Figure(figsize=(max(5.0, 2.8 * n_cols + 0.5), 0.4 + 2.8 * -(-len(names) // n_cols)), layout="constrained")
    draw_activation_curves(
        fig,
        names,
        k[picks],
        x0[picks],
        picks / max(len(k) - 1, 1),
        SQUASH_FUNCTIONS[squash_name],
        (float(trace["k_range"][0]), float(trace["k_range"][1])),
    )
    fig.suptitle(
        f"{env}: learned activation along test episode 0, seed {run['config']['seed']}\n"
        "bright = start, dark = end; dashed: tanh(x); dotted: k_min and k_max",
        fontsize=8,
    )
    return fig
