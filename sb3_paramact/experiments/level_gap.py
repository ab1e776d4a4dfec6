"""The level gap read from committed compare records: the final model, the best checkpoint and the paper's levels.

A compare record holds each checkpoint's mean on the selection episodes (``curve``) and the best checkpoint's
test episodes (``episodes``). From these alone, per head: the final model's score (the last checkpoint's
evaluation), the best checkpoint's score on the episodes that chose it and on the test episodes, set against
the paper's levels and against each other, with intervals over the seeds. No record holds training episode
returns, so a selection by the best training return cannot be read from them (:data:`TRAINING_RETURNS_NOTE`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sb3_paramact.experiments.common.records import open_compare_store
from sb3_paramact.experiments.stats import t_interval, welch_interval

#: Hossny et al., Table 1: mean episode reward on LunarLanderContinuous per head.
PAPER_LUNAR = {"classic": 114.25, "param": 140.69}
#: What the records lack for the paper-like selection, said where the tables are.
TRAINING_RETURNS_NOTE = (
    "No committed record holds training episode returns: a record keeps the checkpoint evaluations and the "
    "best checkpoint's test episodes, and the TensorBoard logs are not committed. So the paper-like "
    "selection (the checkpoint with the best training episode return) cannot be read from them. It needs "
    "each run's training episodes with their steps (a per-run monitor.csv), and that checkpoint's own test "
    "episodes, or at least its evaluation in `curve` (10 selection episodes, not chosen on them)."
)


@dataclass(frozen=True)
class SeedScores:
    """One head's per-seed scores, in seed order.

    :param seeds: The training seeds
    :param final: The last checkpoint's mean on its selection episodes (the final model)
    :param best_selection: The best checkpoint's mean on those episodes (the score that chose it)
    :param best_test: The best checkpoint's mean on the test episodes (the reports' per-seed score)
    """

    seeds: tuple[int, ...]
    final: np.ndarray
    best_selection: np.ndarray
    best_test: np.ndarray


def seed_scores(records: Sequence[dict[str, Any]], env_id: str, variant: str) -> SeedScores:
    """The per-seed scores of ``variant`` on ``env_id`` in ``records`` (plain DDPG/TD3 compare records).

    :raises ValueError: if no record matches, or a record's last checkpoint is not at its budget's end
    """
    runs = sorted(
        (r for r in records if (r["config"]["env_id"], r["config"]["variant"]) == (env_id, variant)),
        key=lambda r: r["config"]["seed"],
    )
    if not runs:
        raise ValueError(f"no record of variant {variant!r} on {env_id!r}")
    for run in runs:
        if run["curve"][-1]["timestep"] != run["config"]["n_timesteps"]:
            raise ValueError(f"record {run['run_id']}: the last checkpoint is not at n_timesteps (not a final model)")
    return SeedScores(
        seeds=tuple(run["config"]["seed"] for run in runs),
        final=np.array([run["curve"][-1]["mean"] for run in runs]),
        best_selection=np.array([max(p["mean"] for p in run["curve"]) for run in runs]),
        best_test=np.array([np.mean([e["reward"] for e in run["episodes"]]) for run in runs]),
    )


def _cell(point: float, low: float, high: float) -> str:
    return f"{point:.1f} [{low:.1f}, {high:.1f}]"


def _signed(point: float, low: float, high: float) -> str:
    return f"{point:+.1f} [{low:+.1f}, {high:+.1f}]"


def level_gap_tables(
    records: Sequence[dict[str, Any]], env_id: str, paper: dict[str, float], heads: Sequence[str] = ("classic", "param")
) -> list[str]:
    """Markdown tables of the level gap: each head's scores and their differences, with 95 % t intervals over
    seeds (paired over a seed's own scores, Welch between the heads).

    :param paper: The paper's level per head
    """
    scores = {head: seed_scores(records, env_id, head) for head in heads}
    lines = [
        "| head | seeds | final model | best checkpoint, on its selection episodes | best checkpoint, on the test "
        "episodes | paper |",
        "|---|---|---|---|---|---|",
    ]
    for head, s in scores.items():
        lines.append(
            f"| {head} | {len(s.seeds)} | {_cell(*t_interval(s.final))} | {_cell(*t_interval(s.best_selection))} "
            f"| {_cell(*t_interval(s.best_test))} | {paper[head]:.2f} |"
        )
    lines += [
        "",
        "| head | final minus paper | best (test) minus paper | final minus best (test), paired | final "
        "minus best (selection), paired |",
        "|---|---|---|---|---|",
    ]
    for head, s in scores.items():
        final, best = t_interval(s.final), t_interval(s.best_test)
        lines.append(
            f"| {head} | {_signed(*(v - paper[head] for v in final))} | {_signed(*(v - paper[head] for v in best))} "
            f"| {_signed(*t_interval(s.final - s.best_test))} | {_signed(*t_interval(s.final - s.best_selection))} |"
        )
    new, base = heads[-1], heads[0]
    a, b = scores[new], scores[base]
    lines += [
        "",
        f"| {new} minus {base} | final model | best checkpoint (test episodes) | paper |",
        "|---|---|---|---|",
        f"| difference [95 % Welch CI] | {_signed(*welch_interval(a.final, b.final))} | "
        f"{_signed(*welch_interval(a.best_test, b.best_test))} | {paper[new] - paper[base]:+.2f} |",
    ]
    return lines


def main(argv: Sequence[str] | None = None) -> None:
    """Print the LunarLander level-gap tables of a compare folder (default ``results/paper-lite``)."""
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("results/paper-lite"), help="the compare folder")
    parser.add_argument("--env", default="LunarLanderContinuous-v3")
    args = parser.parse_args(argv)
    print("\n".join(level_gap_tables(open_compare_store(args.out).records(), args.env, PAPER_LUNAR)))
    print()
    print(TRAINING_RETURNS_NOTE)
