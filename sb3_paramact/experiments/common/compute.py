"""The compute a grid cost, from its records only (so a rebuilt report states the same): runs, core-hours,
machines and sittings.

A run is counted as one core for its whole time (a worker runs one training at a time). A *sitting* is
one invocation of the command that made runs: records that name the same command and the same
invocation start (records made before invocations were stamped name only the command, so repeated
sittings of one command count once for them).

Runs trained together (``compare --engine stacked``) count their share of the group's training and their own
testing. Their records made before 2026-12-21 lack ``test_seconds`` and hold in ``total_seconds`` the seconds
from the group's start to their own record (the group's whole training, then its members' tests one after the
other); their own testing is read back as the step from the member recorded before them.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from typing import Any


def _hours(seconds: float) -> str:
    return f"{seconds / 3600:.2f}"


def _sitting(record: dict[str, Any]) -> tuple[str, str]:
    return str(record.get("command") or "(not recorded)"), str(record.get("invocation") or "")


def _group_key(record: dict[str, Any]) -> tuple[Any, ...] | None:
    """The group of a run trained with others whose record lacks its own test time; None otherwise."""
    engine = record.get("engine")
    if not isinstance(engine, dict) or "test_seconds" in record or "train_seconds" not in engine:
        return None
    return _sitting(record), tuple(engine.get("seeds") or ()), float(engine["train_seconds"])


def run_seconds(records: Sequence[dict[str, Any]]) -> tuple[list[float], list[float]]:
    """Each record's training and total seconds (training plus its own testing), as the module says."""
    train = [float(r.get("train_seconds") or 0.0) for r in records]
    total = [max(float(r.get("total_seconds") or t), t) for r, t in zip(records, train, strict=True)]
    groups: dict[tuple[Any, ...], list[int]] = {}
    for index, record in enumerate(records):
        key = _group_key(record)
        if key is not None:
            groups.setdefault(key, []).append(index)
    for (_, _, group_train), members in groups.items():
        previous = group_train
        for index in sorted(members, key=lambda i: total[i]):
            since_start = total[index]
            total[index] = train[index] + max(since_start - previous, 0.0)
            previous = since_start
    return train, total


def compute_log(records: Sequence[dict[str, Any]], title: str = "## Compute log") -> list[str]:
    """Markdown lines: totals, machines and one row per sitting of ``records``.

    Training time is a record's ``train_seconds``; evaluation and test time the rest of its
    ``total_seconds`` (checkpoint selection runs inside training and counts there), as ``run_seconds`` reads them.

    :param records: Finished run records (their ``train_seconds``, ``total_seconds``, ``command``,
        ``invocation``, ``machine`` and ``versions``)
    :param title: The section's heading
    """
    train, total = run_seconds(records)
    threads = sorted({str(r["machine"].get("torch_threads", "?")) for r in records})
    lines = [
        title,
        "",
        f"- runs: {len(records)}; core-hours: {_hours(sum(total))} in all, of which training "
        f"{_hours(sum(train))} and final testing {_hours(sum(total) - sum(train))} (sums of the runs' own times, "
        f"one core per run; torch threads per run: {', '.join(threads) or 'n/a'})",
    ]
    machines = Counter(
        f"{r['machine'].get('cpu', '?')} [{r['machine'].get('cpu_capability', '?')}], "
        f"{r['machine'].get('cpu_count', '?')} cores"
        for r in records
    )
    lines.append("- machines: " + "; ".join(f"{name}: {n} runs" for name, n in sorted(machines.items())))
    sittings: dict[tuple[str, str], list[int]] = {}
    for index, record in enumerate(records):
        sittings.setdefault(_sitting(record), []).append(index)
    lines += [
        f"- sittings: {len(sittings)} (distinct invocations named by the records)",
        "",
        "| sitting | command | started | runs | core-hours | sb3-paramact |",
        "|---|---|---|---|---|---|",
    ]
    for number, ((command, started), members) in enumerate(sorted(sittings.items()), start=1):
        versions = sorted({str(records[i]["versions"].get("sb3-paramact", "?")) for i in members})
        lines.append(
            f"| {number} | `{command}` | {started or 'not recorded'} | {len(members)} | "
            f"{_hours(sum(total[i] for i in members))} | {', '.join(versions)} |"
        )
    return [*lines, ""]
