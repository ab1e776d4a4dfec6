"""The report figures' content, read from their matplotlib objects: labels, legends, limits, one mark per seed."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from sb3_paramact.common.plotting import png_bytes, robust_limits
from sb3_paramact.experiments.adapt.adapt_config import AdaptConfig
from sb3_paramact.experiments.adapt.report import adapt_figure
from sb3_paramact.experiments.compare.figures import (
    LABELS,
    actions_figure,
    activation_figure,
    rewards_figure,
    training_figure,
)

SEEDS = (0, 1, 2)


def _legend_labels(fig: Figure) -> list[str]:
    legends = [*fig.legends, *(ax.get_legend() for ax in fig.axes if ax.get_legend() is not None)]
    return [text.get_text() for legend in legends for text in legend.get_texts()]


def _curve(rng: np.random.Generator, outlier: float | None = None) -> dict[str, list[float]]:
    steps = list(range(0, 1100, 100))
    mean = np.linspace(0.0, 100.0, len(steps)) + rng.normal(0, 5, len(steps))
    if outlier is not None:
        mean[0] = outlier
    return {"timestep": steps, "mean": list(mean), "low": list(mean - 10), "high": list(mean + 10)}


def _summary(outlier: float | None = None) -> dict[str, Any]:
    rng = np.random.default_rng(0)
    return {
        "variants": {
            "classic": {"runs": len(SEEDS), "curve": _curve(rng)},
            "param": {"runs": len(SEEDS), "curve": _curve(rng, outlier)},
        }
    }


def test_training_figure_labels_each_band_by_its_variant() -> None:
    fig = training_figure("Pendulum-v1", _summary())
    labels = _legend_labels(fig)
    assert len(labels) == len(set(labels)) == 2
    assert all(any(LABELS[v] in label for label in labels) for v in ("param", "classic"))
    (ax,) = fig.axes
    assert ax.get_xlabel() and ax.get_ylabel()


def test_training_figure_s_y_range_ignores_one_outlier_and_marks_it() -> None:
    fig = training_figure("Pendulum-v1", _summary(outlier=-900.0))
    (ax,) = fig.axes
    low, high = ax.get_ylim()
    assert -60 < low < 0 and 100 < high < 200
    clipped = [line for line in ax.get_lines() if line.get_gid() == "clipped"]
    assert len(clipped) == 1 and len(clipped[0].get_xdata()) == 1
    assert "-900" in " ".join(text.get_text() for text in ax.texts)
    assert not [line for line in training_figure("x", _summary()).axes[0].get_lines() if line.get_gid() == "clipped"]


def test_robust_limits() -> None:
    assert robust_limits([*range(11), -900]) == pytest.approx((-0.6, 10.6))
    assert robust_limits([]) == (-1.0, 1.0)
    low, high = robust_limits([5.0, 5.0])
    assert low < 5.0 < high


def _rows() -> list[dict[str, Any]]:
    rng = np.random.default_rng(1)
    return [
        {"variant": variant, "seed": seed, "reward": float(r), "step_reward": float(r) / 200}
        for variant in ("param", "classic")
        for seed in SEEDS
        for r in rng.normal(100 * seed, 20, 4)
    ]


def test_rewards_figure_shows_one_point_per_seed_beside_the_episodes() -> None:
    rows = _rows()
    fig = rewards_figure("Pendulum-v1", rows)
    assert len(fig.axes) == 2
    for ax, key in zip(fig.axes, ("reward", "step_reward")):
        assert ax.get_ylabel()
        for variant in ("param", "classic"):
            (points,) = [line for line in ax.get_lines() if line.get_gid() == f"seeds:{variant}"]
            expected = [np.mean([r[key] for r in rows if r["variant"] == variant and r["seed"] == s]) for s in SEEDS]
            assert list(points.get_ydata()) == pytest.approx(expected)
    labels = _legend_labels(fig)
    assert len(labels) == len(set(labels)) == 3


def test_rewards_figure_s_y_range_ignores_one_outlying_episode_and_counts_it() -> None:
    rows = _rows()
    rows[0] = {**rows[0], "reward": -5000.0}
    ax = rewards_figure("Pendulum-v1", rows).axes[0]
    low, _ = ax.get_ylim()
    means = next(line for line in ax.get_lines() if line.get_gid() == "seeds:param").get_ydata()
    assert -5000 < low <= min(means)  # the outlier drags its seed's mean down, and that mean stays in view
    assert any("1 of 24 episodes beyond the axis" in text.get_text() for text in ax.texts)


def _run(seed: int, change: float) -> dict[str, Any]:
    settings = {"callback": [{"ParamActivationCallback": {"actuator_names": ["left", "right"]}}]}
    return {"config": {"seed": seed, "settings": settings}, "episodes": [{"mean_abs_delta": change}]}


def _trace(seed: int, steps: int = 300) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "actions": rng.uniform(-1, 1, (steps, 2)).astype(np.float32),
        "k": rng.uniform(0.5, 2, (steps, 2)),
        "x0": rng.normal(0, 0.5, (steps, 2)),
        "k_range": np.array([0.1, 10.0]),
    }


def test_actions_figure_shows_every_seed_in_a_window() -> None:
    traces = {v: [(_run(s, 0.1 * s), _trace(s)) for s in SEEDS] for v in ("param", "classic")}
    fig = actions_figure("Pendulum-v1", traces, window=50)
    assert len(fig.axes) == 2 * 2  # actuators x variants
    for ax in fig.axes:
        lines = [line for line in ax.get_lines() if str(line.get_gid()).startswith("trace:")]
        assert len(lines) == len(SEEDS) and all(len(line.get_xdata()) == 50 for line in lines)
        assert [t.get_text() for t in ax.get_yticklabels()] == [f"seed {s}" for s in SEEDS]
    assert all(ax.get_ylabel() for ax in fig.axes[::2]) and all(ax.get_xlabel() for ax in fig.axes[2:])
    assert "0.20" in fig.axes[0].get_title()  # seed 2's mean abs action change


def test_activation_figure_has_a_panel_per_seed_and_actuator_with_labels_and_colour_bar() -> None:
    fig = activation_figure("Pendulum-v1", [(_run(s, 0.0), _trace(s)) for s in SEEDS])
    panels = [ax for ax in fig.axes if ax.get_title()]
    assert [ax.get_title() for ax in panels] == [f"{a}, seed {s}" for s in SEEDS for a in ("left", "right")]
    assert all(ax.get_xlabel() for ax in panels[-2:]) and all(ax.get_ylabel() for ax in panels[::2])
    colour_bars = [ax for ax in fig.axes if ax not in panels]
    assert len(colour_bars) == 1 and colour_bars[0].get_ylabel()


def test_adapt_figure_labels_its_bands() -> None:
    config = AdaptConfig(
        algo="ddpg",
        env="E",
        variants=("param", "classic"),
        seeds=tuple(SEEDS),
        models={},
        settings={},
        response={},
        adapt_steps=10,
        eval_every=10,
        eval_steps=(10,),
        adapt_learning_starts=0,
        eval_episodes=1,
        eval_seeds=(0,),
        max_steps=10,
        preset="default",
    )
    rows = [
        {"variant": v, "seed": s, "arm": arm, "adapt_step": step, "reward_mean": float(s + step)}
        for v in config.variants
        for s in SEEDS
        for arm, steps in (
            ("before_change", [0]),
            ("no_adaptation", [0, 10]),
            ("head_only", [0, 10]),
            ("full", [0, 10]),
        )
        for step in steps
    ]
    fig = adapt_figure(config, rows)
    labels = _legend_labels(fig)
    assert len(labels) == len(set(labels)) == 4
    assert sum("band" in label for label in labels) == 3
    assert all(ax.get_xlabel() for ax in fig.axes) and fig.axes[0].get_ylabel()


def test_png_bytes_carry_no_software_version() -> None:
    fig = Figure()
    fig.add_subplot().add_line(Line2D([0, 1], [0, 1]))
    content = png_bytes(fig)
    assert content == png_bytes(fig) and b"Matplotlib" not in content
