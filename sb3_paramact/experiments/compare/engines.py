"""Do two engines give the same results in distribution? Each cell's per-seed scores under both, side by side.

``python -m sb3_paramact.experiments.compare.engines FIRST SECOND`` reads the finished runs of two ``compare``
folders (for example a grid trained with ``--engine stacked`` and the same grid trained by SB3), pairs their
cells (everything in a run's configuration but its seed and its engine) and prints, per cell and measure, the
per-seed means under each engine, their difference (first minus second) with its 95 % Welch interval, the
Welch p and its Holm adjustment over every row: "differ" where the adjusted p is below 5 %. The same seed under
the two engines starts from the same numbers but its rollouts part after the first rounding difference, so
the seeds are compared as two samples, not as pairs.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from sb3_paramact.experiments.common.records import open_compare_store
from sb3_paramact.experiments.compare.claims import MEASURES
from sb3_paramact.experiments.compare.rounds import EPISODE_FIELD
from sb3_paramact.experiments.compare.spec import RunSpec
from sb3_paramact.experiments.compare.verdicts import DIGITS
from sb3_paramact.experiments.stats import holm, welch_interval, welch_p_value

#: The per-seed measures compared (the claims' names for them).
COMPARED: tuple[str, ...] = ("seed_scores", "seed_caps_sm")


def _cell(config: dict[str, Any]) -> str:
    """The run's cell with the engine left out, so that the two engines' runs of one cell pair up."""
    return RunSpec.from_dict({**config, "engine": "sb3"}).cell


def _score(record: dict[str, Any], measure: str) -> float:
    """The run's per-seed score: the mean over its test episodes, as the claims take it."""
    return float(np.mean([episode[EPISODE_FIELD[measure]] for episode in record["episodes"]]))


def _cells(folder: Path) -> dict[str, list[dict[str, Any]]]:
    if not (folder / "records").is_dir():
        raise ValueError(f"{folder} is not a compare folder: it has no records/ folder")
    cells: dict[str, list[dict[str, Any]]] = {}
    for record in open_compare_store(folder).records():
        cells.setdefault(_cell(record["config"]), []).append(record)
    if not cells:
        raise ValueError(f"{folder} holds no finished run")
    return cells


def engine_table(first: Path, second: Path) -> str:
    """The markdown table of every cell that both folders hold (see the module's docstring).

    :raises ValueError: for a folder without finished runs, or two folders without a cell in common
    """
    a, b = _cells(first), _cells(second)
    common = [cell for cell in a if cell in b]
    if not common:
        raise ValueError(f"{first} and {second} have no cell in common (the same settings but seed and engine)")
    rows: list[dict[str, Any]] = []
    for cell in common:
        config = json.loads(cell)
        engines = [sorted({r["config"].get("engine", "sb3") for r in runs}) for runs in (a[cell], b[cell])]
        for measure in COMPARED:
            x = [_score(r, measure) for r in a[cell]]
            y = [_score(r, measure) for r in b[cell]]
            difference, low, high = welch_interval(x, y)
            d = DIGITS[measure]
            rows.append(
                {
                    "cell": f"`{config['env_id']}` {config['algo']} {config['variant']}",
                    "engines": " vs ".join("+".join(e) for e in engines),
                    "measure": MEASURES[measure],
                    "first": f"{np.mean(x):.{d}f} (n={len(x)})",
                    "second": f"{np.mean(y):.{d}f} (n={len(y)})",
                    "difference": f"{difference:+.{d}f} [{low:+.{d}f}, {high:+.{d}f}]",
                    "p": welch_p_value(x, y),
                }
            )
    adjusted = holm([row["p"] for row in rows])
    lines = [
        f"First: `{first}`; second: `{second}`. Difference: first minus second, 95 % Welch interval; Holm over "
        f"all {len(rows)} rows.",
        "",
        "| cell | engines | measure | first, mean of seeds | second, mean of seeds | difference [95 % CI] | "
        "Welch p | Holm p | verdict |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for row, p_holm in zip(rows, adjusted, strict=True):
        verdict = "differ" if p_holm < 0.05 else "no difference detected"
        lines.append(
            f"| {row['cell']} | {row['engines']} | {row['measure']} | {row['first']} | {row['second']} | "
            f"{row['difference']} | {row['p']:.3f} | {p_holm:.3f} | {verdict} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Print the table; exit 2 on bad input."""
    parser = argparse.ArgumentParser(prog="python -m sb3_paramact.experiments.compare.engines", description=__doc__)
    parser.add_argument("first", type=Path, help="a compare output folder (e.g. trained with --engine stacked)")
    parser.add_argument("second", type=Path, help="a compare output folder with the same cells (e.g. SB3's)")
    args = parser.parse_args(argv)
    try:
        table = engine_table(args.first, args.second)
    except ValueError as error:
        parser.error(str(error))
    sys.stdout.write(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
