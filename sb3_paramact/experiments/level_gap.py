"""The level gap read from committed compare records: the final model, the best checkpoint and the paper's levels.

A compare record holds each checkpoint's mean on the selection episodes (``curve``) and the best checkpoint's
test episodes (``episodes``). From these alone, per head: the final model's score (the last checkpoint's
evaluation), the best checkpoint's score on the episodes that chose it and on the test episodes, set against
the paper's levels and against each other, with intervals over the seeds. Runs made since 0.2.0's #44 also keep
their training episodes (``zoo/<variant>/<algo>/<run_id>/0.monitor.csv``): for them, the paper-like selection (the
checkpoint after the best training episode, :func:`paper_like_checkpoint`) is read too. Older records hold no
training returns (:data:`TRAINING_RETURNS_NOTE`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sb3_paramact.experiments.common.records import open_compare_store
from sb3_paramact.experiments.compare.field_outputs import MONITOR_FILE, ZOO_FOLDER
from sb3_paramact.experiments.stats import t_interval, welch_interval

#: Hossny et al., Table 1: mean episode reward on LunarLanderContinuous per head.
PAPER_LUNAR = {"classic": 114.25, "param": 140.69}
#: What the records lack for the paper-like selection, said where the tables are.
TRAINING_RETURNS_NOTE = (
    "These records hold no training episode returns (runs made before the per-run Monitor file): a record keeps "
    "the checkpoint evaluations and the best checkpoint's test episodes, and TensorBoard logs are not committed. "
    "So the paper-like selection (the checkpoint after the best training episode) cannot be read from them."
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


def training_episodes(monitor_csv: Path) -> tuple[np.ndarray, np.ndarray]:
    """``(end_steps, returns)``: the step at which each training episode of a ``Monitor`` file ended, and its return.

    :raises ValueError: if the file holds no episode
    """
    lines = monitor_csv.read_text(encoding="utf-8").splitlines()
    rows = [line.split(",") for line in lines[2:] if line.strip()]  # a JSON comment line, then the header r,l,t
    if not rows or lines[1].split(",")[:2] != ["r", "l"]:
        raise ValueError(f"{monitor_csv}: not a Monitor file with episodes (r,l,t)")
    returns = np.array([float(row[0]) for row in rows])
    return np.cumsum([int(row[1]) for row in rows]), returns


def paper_like_checkpoint(curve: Sequence[dict[str, Any]], end_steps: np.ndarray, returns: np.ndarray) -> int:
    """The index in ``curve`` of the paper-like selection: the first checkpoint at or after the end of the best
    training episode (the first of equal returns).

    A 2020 loop saved the model when a training episode beat the best return so far; that model is not stored,
    so the next checkpoint (at most one evaluation interval later) stands in for it.
    """
    best_end = int(end_steps[int(np.argmax(returns))])
    return next((i for i, point in enumerate(curve) if point["timestep"] >= best_end), len(curve) - 1)


def paper_like_scores(out_dir: Path, records: Sequence[dict[str, Any]], env_id: str, variant: str) -> np.ndarray | None:
    """Per seed (in seed order), the paper-like checkpoint's mean on its selection episodes (it was not chosen on
    them); None when a run of ``variant`` on ``env_id`` lacks its ``Monitor`` file."""
    runs = sorted(
        (r for r in records if (r["config"]["env_id"], r["config"]["variant"]) == (env_id, variant)),
        key=lambda r: r["config"]["seed"],
    )
    scores = []
    for run in runs:
        monitor = out_dir / ZOO_FOLDER / variant / run["config"]["algo"] / run["run_id"] / MONITOR_FILE
        if not monitor.is_file():
            return None
        index = paper_like_checkpoint(run["curve"], *training_episodes(monitor))
        scores.append(run["curve"][index]["mean"])
    return np.array(scores)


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


def paper_like_tables(
    out_dir: Path,
    records: Sequence[dict[str, Any]],
    env_id: str,
    paper: dict[str, float],
    heads: Sequence[str] = ("classic", "param"),
) -> list[str]:
    """A Markdown table of each head's paper-like selection against the project's, with 95 % t intervals (Welch
    between the heads); one line of :data:`TRAINING_RETURNS_NOTE` when a run lacks its training episodes."""
    paper_like = {head: paper_like_scores(out_dir, records, env_id, head) for head in heads}
    if any(scores is None for scores in paper_like.values()):
        return [TRAINING_RETURNS_NOTE]
    scores = {head: seed_scores(records, env_id, head) for head in heads}
    lines = [
        "| head | seeds | paper-like checkpoint (best training episode), on its selection episodes | project's best "
        "checkpoint, on the test episodes | paper |",
        "|---|---|---|---|---|",
    ]
    for head in heads:
        chosen = paper_like[head]
        assert chosen is not None
        lines.append(
            f"| {head} | {len(chosen)} | {_cell(*t_interval(chosen))} | {_cell(*t_interval(scores[head].best_test))} "
            f"| {paper[head]:.2f} |"
        )
    new, base = heads[-1], heads[0]
    new_like, base_like = paper_like[new], paper_like[base]
    assert new_like is not None and base_like is not None
    lines += [
        "",
        f"| {new} minus {base} | paper-like selection | project's selection (test episodes) | paper |",
        "|---|---|---|---|",
        f"| difference [95 % Welch CI] | {_signed(*welch_interval(new_like, base_like))} | "
        f"{_signed(*welch_interval(scores[new].best_test, scores[base].best_test))} | "
        f"{paper[new] - paper[base]:+.2f} |",
    ]
    return lines


def main(argv: Sequence[str] | None = None) -> None:
    """Print the LunarLander level-gap tables of a compare folder (default ``results/paper-lite``)."""
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("results/paper-lite"), help="the compare folder")
    parser.add_argument("--env", default="LunarLanderContinuous-v3")
    args = parser.parse_args(argv)
    records = open_compare_store(args.out).records()
    print("\n".join(level_gap_tables(records, args.env, PAPER_LUNAR)))
    print()
    print("\n".join(paper_like_tables(args.out, records, args.env, PAPER_LUNAR)))
