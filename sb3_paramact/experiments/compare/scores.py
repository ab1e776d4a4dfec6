"""The report's per-seed scores in the shape rliable takes: ``scores.npz`` and its index ``scores.json``.

``scores.npz`` holds one ``(runs, tasks)`` array per variant, so that ``dict(numpy.load(path))`` is the
``score_dict`` of ``rliable.library.get_interval_estimates``. A score is the one the report's IQM uses: the
mean test reward of a seed's best model. ``scores.json`` states the tasks (the columns, in order) and each
variant's seeds (the rows, ascending); a row is a seed with a run on every task.
"""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from sb3_paramact.common.atomic import atomic_write_bytes, atomic_write_text

SCORES_FILE = "scores.npz"
SCORES_INDEX = "scores.json"
#: A fixed time stamp for each member of the zip file, so that a rebuilt report writes the same bytes.
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)


def score_table(summaries: Mapping[str, Mapping[str, Any]]) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The arrays of ``scores.npz`` and the index of ``scores.json`` for the report's summaries.

    A variant without runs on some task is left out (an array has a column per task); a seed without a run
    on every task of its variant is left out of that variant's rows. The index names both.

    :param summaries: Per env id (the report's order), its summary (``variants`` -> ``seeds``, ``seed_scores``)
    :return: Variant -> ``(runs, tasks)`` float64 array, and the index
    """
    tasks = list(summaries)
    variants = list(dict.fromkeys(v for summary in summaries.values() for v in summary["variants"]))
    arrays: dict[str, np.ndarray] = {}
    seeds_of: dict[str, list[int]] = {}
    left_out: dict[str, str] = {}
    for variant in variants:
        lacking = [task for task in tasks if variant not in summaries[task]["variants"]]
        if lacking:
            left_out[variant] = f"no runs on {', '.join(lacking)}"
            continue
        per_task = [_scores_by_seed(summaries[task]["variants"][variant]) for task in tasks]
        seeds = sorted(set.intersection(*(set(scores) for scores in per_task)))
        dropped = sorted(set().union(*per_task) - set(seeds))
        if dropped:
            left_out[variant] = f"seeds {dropped} have no run on every task"
        seeds_of[variant] = seeds
        arrays[variant] = np.array([[scores[seed] for scores in per_task] for seed in seeds], np.float64).reshape(
            len(seeds), len(tasks)
        )
    index = {
        "score": "mean test reward of each seed's best model (the report's per-seed score)",
        "tasks": tasks,
        "seeds": seeds_of,
        "left_out": left_out,
    }
    return arrays, index


def _scores_by_seed(variant: Mapping[str, Any]) -> dict[int, float]:
    return {int(seed): float(score) for seed, score in zip(variant["seeds"], variant["seed_scores"])}


def npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    """``arrays`` as the bytes of an ``.npz`` file (what ``numpy.savez`` writes), the same bytes each time."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_STORED) as archive:
        for name, array in arrays.items():
            member = io.BytesIO()
            np.lib.format.write_array(member, np.ascontiguousarray(array), allow_pickle=False)
            archive.writestr(zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_TIME), member.getvalue())
    return buffer.getvalue()


def write_scores(report_dir: Path, summaries: Mapping[str, Mapping[str, Any]]) -> None:
    """Write ``scores.npz`` and ``scores.json`` (see the module) into ``report_dir``."""
    arrays, index = score_table(summaries)
    atomic_write_bytes(report_dir / SCORES_FILE, npz_bytes(arrays))
    atomic_write_text(report_dir / SCORES_INDEX, json.dumps(index, indent=1, sort_keys=True) + "\n")
