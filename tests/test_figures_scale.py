"""The report figures fit a page at any seed count and action dimension, with no text over other text; the
claims' looks and per-seed figures show what the verdicts read (issue #47)."""

from __future__ import annotations

import io
import itertools
import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from matplotlib.figure import Figure
from matplotlib.text import Text
from PIL import Image

from sb3_paramact.common.plotting import png_bytes
from sb3_paramact.experiments.common.variants import VARIANTS
from sb3_paramact.experiments.compare.claim_figures import claim_figures, looks_figure, per_seed_figure
from sb3_paramact.experiments.compare.figures import (
    MAX_PIXELS,
    actions_figure,
    activation_figure,
    drawn_seeds,
    rewards_figure,
    seeds_caption,
    training_figure,
)
from sb3_paramact.experiments.compare.verdicts import judge
from sb3_paramact.experiments.sequential import Design, looks_of

PAPER_LITE = Path(__file__).resolve().parents[1] / "results" / "paper-lite"
LUNAR = "LunarLanderContinuous-v3"


def _size(fig: Figure) -> tuple[int, int]:
    """The pixel size of the PNG the report writes (this also lays the figure out and draws it)."""
    with Image.open(io.BytesIO(png_bytes(fig))) as image:
        return image.size


def _shown(text: Text) -> bool:
    return text.get_visible() and bool(text.get_text().strip())


def _drawn_texts(fig: Figure) -> list[Text]:
    """Every visible non-empty text the figure draws: titles, suptitle, axis labels, ticks in view, legends."""
    ticks: set[int] = set()
    texts = []
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            low, high = sorted(axis.get_view_interval())
            tolerance = 1e-9 * max(1.0, high - low)
            for tick in [*axis.get_major_ticks(), *axis.get_minor_ticks()]:
                ticks.update({id(tick.label1), id(tick.label2)})
                if low - tolerance <= tick.get_loc() <= high + tolerance:
                    texts += [label for label in (tick.label1, tick.label2) if _shown(label)]
    others = [t for t in fig.findobj(Text) if id(t) not in ticks and _shown(t)]
    return texts + list({id(t): t for t in others}.values())


def _overlaps(fig: Figure) -> list[tuple[str, str]]:
    """Pairs of drawn texts whose boxes overlap, and texts that reach past the canvas (by their text), as
    the last draw laid them out."""
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    boxes = [(t.get_text(), t.get_window_extent(renderer)) for t in _drawn_texts(fig)]
    width, height = fig.bbox.width, fig.bbox.height
    found = [
        (text, "past the canvas")
        for text, box in boxes
        if box.x0 < -1 or box.y0 < -1 or box.x1 > width + 1 or box.y1 > height + 1
    ]
    for (a, box_a), (b, box_b) in itertools.combinations(boxes, 2):
        across = min(box_a.x1, box_b.x1) - max(box_a.x0, box_b.x0)
        up = min(box_a.y1, box_b.y1) - max(box_a.y0, box_b.y0)
        if across > 0.5 and up > 0.5:
            found.append((a, b))
    return found


def _assert_fits(fig: Figure) -> None:
    width, height = _size(fig)
    assert width <= MAX_PIXELS[0] and height <= MAX_PIXELS[1], (width, height)
    assert not _overlaps(fig), _overlaps(fig)[:5]


def _score(seed: int) -> float:
    return float(100 + 37 * np.sin(seed))


def _run(seed: int, n_act: int) -> dict[str, Any]:
    episodes = [{"reward": _score(seed) + e, "mean_abs_delta": 0.01 * (seed % 7)} for e in range(2)]
    return {"config": {"seed": seed, "settings": {}}, "episodes": episodes}


def _trace(seed: int, n_act: int, steps: int = 120) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "actions": rng.uniform(-1, 1, (steps, n_act)).astype(np.float32),
        "k": rng.uniform(0.5, 2, (steps, n_act)),
        "x0": rng.normal(0, 0.5, (steps, n_act)),
        "k_range": np.array([0.1, 10.0]),
    }


def _traces(n_seeds: int, n_act: int) -> dict[str, list[tuple[dict[str, Any], dict[str, np.ndarray]]]]:
    return {v: [(_run(s, n_act), _trace(s, n_act)) for s in range(n_seeds)] for v in ("param", "classic")}


def _rows(n_seeds: int) -> list[dict[str, Any]]:
    rng = np.random.default_rng(n_seeds)
    return [
        {"variant": v, "seed": s, "reward": float(r), "step_reward": float(r) / 200}
        for v in ("param", "classic")
        for s in range(n_seeds)
        for r in rng.normal(_score(s), 20, 3)
    ]


def _curve_summary(n_seeds: int) -> dict[str, Any]:
    steps = list(range(0, 100_001, 5000))
    mean = np.linspace(-200, 150, len(steps))
    curve = {"timestep": steps, "mean": list(mean), "low": list(mean - 30), "high": list(mean + 30)}
    return {"variants": {v: {"runs": n_seeds, "curve": curve} for v in ("param", "classic")}}


# Each seed count with each action dimension once, and the committed grids' shapes (Pendulum 1, LunarLander 2).
@pytest.mark.parametrize(("n_seeds", "n_act"), [(1, 1), (5, 2), (40, 4), (100, 8), (40, 1), (100, 2)])
def test_actions_and_activation_figures_fit_a_page_with_no_text_overprinted(n_seeds: int, n_act: int) -> None:
    traces = _traces(n_seeds, n_act)
    _assert_fits(actions_figure("Env-v0", traces))
    _assert_fits(activation_figure("Env-v0", traces["param"]))


@pytest.mark.parametrize("n_seeds", [1, 5, 40, 100])
def test_training_and_rewards_figures_fit_a_page_with_no_text_overprinted(n_seeds: int) -> None:
    _assert_fits(training_figure("Env-v0", _curve_summary(n_seeds)))
    _assert_fits(rewards_figure("Env-v0", _rows(n_seeds)))


def test_every_variant_side_by_side_fits_a_page() -> None:
    variants = list(VARIANTS)
    traces = {v: _traces(40, 2)["param"] for v in variants}
    _assert_fits(actions_figure("Env-v0", traces))
    rows = [{**row, "variant": v} for v in variants for row in _rows(40) if row["variant"] == "param"]
    _assert_fits(rewards_figure("Env-v0", rows))
    summary = _curve_summary(40)["variants"]["param"]
    _assert_fits(training_figure("Env-v0", {"variants": dict.fromkeys(variants, summary)}))


def test_many_actuators_draw_the_first_eight_and_say_so() -> None:
    fig = actions_figure("Env-v0", _traces(1, 17))
    _assert_fits(fig)
    assert len(fig.axes) == 8 * 2 and "actuators 0-7 of 17" in fig.get_suptitle()
    fig = activation_figure("Env-v0", _traces(1, 17)["param"])
    _assert_fits(fig)
    assert "actuators 0-7 of 17" in fig.get_suptitle()


def test_many_seeds_draw_those_at_the_quantiles_of_the_test_reward_and_name_them() -> None:
    seeds = list(range(40))
    scores = [_score(s) for s in seeds]
    picks = drawn_seeds(seeds, scores)
    ranked = sorted(seeds, key=lambda s: (scores[s], s))
    assert picks == dict(
        sorted({ranked[0]: "min", ranked[10]: "Q1", ranked[20]: "median", ranked[29]: "Q3", ranked[39]: "max"}.items())
    )
    assert drawn_seeds([3, 1], [0.0, 1.0]) == {3: "", 1: ""}
    assert seeds_caption([3, 1], [0.0, 1.0]) == "all 2 seeds"
    assert seeds_caption(seeds, scores).startswith("5 of 40 seeds") and f"{ranked[20]} (median)" in seeds_caption(
        seeds, scores
    )
    fig = actions_figure("Env-v0", _traces(40, 2))
    lanes = [t.get_text() for t in fig.axes[0].get_yticklabels()]
    assert lanes == [f"seed {s} ({role})" for s, role in picks.items()]
    assert "Learnable Tanh (param) 5 of 40" in fig.get_suptitle() and "quartiles" in fig.get_suptitle()
    titles = [ax.get_title() for ax in activation_figure("Env-v0", _traces(40, 2)["param"]).axes if ax.get_title()]
    assert titles == [f"a{i}, seed {s} ({role})" for s, role in picks.items() for i in range(2)]


def _claim_summary(new: list[float], base: list[float], env: str = LUNAR) -> dict[str, Any]:
    """A one-env summary with the declared claim of ``env`` judged by the report's own code."""
    variants = {
        v: {"seeds": list(range(len(scores))), "seed_scores": scores, "seed_caps_sm": scores}
        for v, scores in (("param", new), ("classic", base))
    }
    measure = "seed_caps_sm" if env == "Pendulum-v1" else "seed_scores"
    summary = {"variants": variants, "comparisons": {"param vs classic": {measure: {"welch_p": 0.5}}}}
    judge({env: summary})
    return summary


def _spread(n: int, centre: float, sd: float) -> list[float]:
    return list(centre + sd * np.random.default_rng(int(centre) + n).standard_normal(n))


def test_looks_figure_marks_the_look_that_decided_and_the_claim() -> None:
    # LunarLander's claim: +26.44, looks at 5, 10, ..., 40; a clear win whose first look is too wide to decide.
    summary = _claim_summary(_spread(10, 200.0, 10.0), _spread(10, 100.0, 10.0))
    entry = summary["claims"]["param vs classic"]
    assert [look["verdict"] == "not decided" for look in entry["looks"]] == [True, False]
    assert entry["verdict"] != "not decided"
    fig = looks_figure(LUNAR, summary["claims"])
    _assert_fits(fig)
    ax = fig.axes[0]
    assert "at look 2 of 8 (10 seeds per variant)" in ax.get_title() and entry["verdict"] in ax.get_title()
    levels = sorted(line.get_ydata()[0] for line in ax.get_lines() if len(set(line.get_ydata())) == 1)
    assert 0.0 in levels and pytest.approx(26.44) in levels  # zero and the claimed difference
    intervals = {line.get_gid(): line for line in ax.get_lines() if str(line.get_gid()).startswith("interval:")}
    assert set(intervals) == {"interval:5", "interval:10"}
    assert intervals["interval:10"].get_color() != intervals["interval:5"].get_color()  # the deciding look
    second = entry["looks"][1]
    assert list(intervals["interval:10"].get_ydata()) == pytest.approx([second["low"], second["high"]])
    ticks = [t.get_text() for t in ax.get_xticklabels()]
    assert ticks[:2] == [f"{n}\nz {bound:.2f}" for n, bound in zip((5, 10), entry["bounds"])]
    assert any(line.get_gid() == "cut" for line in ax.get_lines())  # the first look's interval runs off the axis


def test_looks_figure_of_a_claim_not_decided_says_so() -> None:
    summary = _claim_summary(_spread(15, 110.0, 60.0), _spread(15, 100.0, 60.0))
    entry = summary["claims"]["param vs classic"]
    assert entry["verdict"] == "not decided" and len(entry["looks"]) == 3
    fig = looks_figure(LUNAR, summary["claims"])
    _assert_fits(fig)
    assert "not decided after look 3 of 8 (15 seeds per variant)" in fig.axes[0].get_title()
    colours = {line.get_color() for line in fig.axes[0].get_lines() if str(line.get_gid()).startswith("interval:")}
    assert colours == {"black"}


def test_looks_figure_of_many_looks_labels_some_and_still_fits() -> None:
    design = Design(first=5, round=5, max_seeds=400, level=0.025)
    new, base = _spread(30, 110.0, 60.0), _spread(30, 100.0, 60.0)
    looks = looks_of(design, +1, 26.44, new, base)
    entry = {
        "new": "param",
        "baseline": "classic",
        "measure": "seed_scores",
        "direction": 1,
        "size": 26.44,
        "paired": True,
        "planned_looks": list(design.looks),
        "bounds": list(design.bounds),
        "looks": [asdict(look) for look in looks],
        "verdict": looks[-1].verdict,
    }
    fig = looks_figure("Env-v0", {"param vs classic": entry, "param-caps vs classic": entry})
    _assert_fits(fig)
    assert len(fig.axes[0].get_xticklabels()) == 10 and fig.axes[0].get_xticklabels()[-1].get_text().startswith("400")


def test_per_seed_figure_draws_every_seed_and_joins_the_pairs_of_a_paired_claim() -> None:
    summary = _claim_summary(_spread(100, 200.0, 10.0), _spread(100, 100.0, 10.0))
    fig = per_seed_figure(LUNAR, summary)
    _assert_fits(fig)
    (ax,) = fig.axes
    points = {line.get_gid(): line for line in ax.get_lines() if str(line.get_gid()).startswith("seeds:")}
    assert list(points["seeds:param"].get_ydata()) == pytest.approx(summary["variants"]["param"]["seed_scores"])
    assert len(points["seeds:classic"].get_xdata()) == 100
    assert not [line for line in ax.get_lines() if str(line.get_gid()).startswith("pair:")]
    assert "unpaired" in ax.get_title()
    paired = json.loads(json.dumps(summary))
    paired["claims"]["param vs classic"]["paired"] = True
    lines = per_seed_figure(LUNAR, paired).axes[0].get_lines()
    pairs = [line for line in lines if str(line.get_gid()).startswith("pair:")]
    assert len(pairs) == 100 and list(pairs[3].get_ydata()) == pytest.approx(
        [summary["variants"]["classic"]["seed_scores"][3], summary["variants"]["param"]["seed_scores"][3]]
    )


def test_no_claim_draws_no_claim_figures() -> None:
    assert claim_figures("Env-v0", {"variants": {}}) == {}


@pytest.mark.skipif(not (PAPER_LITE / "summary.json").is_file(), reason="needs the committed results/paper-lite")
def test_the_committed_40_seed_lunar_lander_grid_fits_a_page() -> None:
    """The 40 LunarLander seeds of ``results/paper-lite``, read only: its summary, episodes and traces."""
    from sb3_paramact.experiments.common.records import open_compare_store
    from sb3_paramact.experiments.compare.figures import env_figures
    from sb3_paramact.experiments.compare.report import episode_rows

    summary = json.loads((PAPER_LITE / "summary.json").read_text())[LUNAR]
    store = open_compare_store(PAPER_LITE)
    listed = [json.loads(line) for line in (PAPER_LITE / "runs.jsonl").read_text().splitlines()]
    by_variant: dict[str, list[dict[str, Any]]] = {}
    for run in listed:
        if run["config"]["env_id"] == LUNAR and run["config"]["variant"] in ("param", "classic"):
            by_variant.setdefault(run["config"]["variant"], []).append(store.load(run["run_id"]))
    by_variant = {v: sorted(runs, key=lambda r: r["config"]["seed"]) for v, runs in by_variant.items()}
    assert len(by_variant["param"]) == 40
    rows = episode_rows([r for runs in by_variant.values() for r in runs])
    figures = {**env_figures(PAPER_LITE, LUNAR, by_variant, summary, rows), **claim_figures(LUNAR, summary)}
    assert set(figures) == {"training", "rewards", "actions", "activation", "looks", "seeds"}
    for fig in figures.values():
        _assert_fits(fig)


def test_the_report_says_under_each_figure_of_seeds_one_by_one_which_seeds_it_draws() -> None:
    from sb3_paramact.experiments.compare.report import _figure_lines

    scores = [_score(s) for s in range(40)]
    variants = {v: {"runs": 40, "seeds": list(range(40)), "seed_scores": scores} for v in ("param", "classic")}
    lines = _figure_lines("Env-v0", {"variants": variants})
    caption = seeds_caption(list(range(40)), scores)
    assert f"Action traces: Classic Tanh, {caption}; Learnable Tanh (param), {caption}." in lines
    assert f"Learned activation curves of Learnable Tanh (param): {caption}." in lines
    assert not any("_looks.png" in line for line in lines)
    few = {v: {"runs": 3, "seeds": [0, 1, 2], "seed_scores": scores[:3]} for v in ("param", "classic")}
    assert "Action traces: every seed of each variant." in _figure_lines("Env-v0", {"variants": few})
