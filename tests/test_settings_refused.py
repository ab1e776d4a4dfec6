"""Every setting of ``compare`` and ``adapt`` is applied or refused up front, and bad input is one line."""

from __future__ import annotations

from typing import Any

import pytest

from sb3_paramact.experiments.compare.command import build_parser, grid_from_args
from sb3_paramact.experiments.compare.spec import RunSpec

#: A grid that check_buildable builds in a moment; nothing here trains.
SMALL = [
    "--seeds", "1", "--n-timesteps", "300", "--set", "learning_starts=100", "--set", "policy_kwargs={net_arch: [8]}",
]  # fmt: skip


def compare_grid(*options: str) -> list[RunSpec]:
    return grid_from_args(build_parser().parse_args([*SMALL, *options]))[1]


def test_scientific_notation_is_a_number() -> None:
    specs = compare_grid(
        "--variants", "param",
        "--set", "learning_rate=1e-3",
        "--set", "buffer_size=1e6",
        "--set", "policy_kwargs={net_arch: [8], k_range: [0.1, 1e4]}",
    )  # fmt: skip
    settings: dict[str, Any] = specs[0].settings
    assert settings["learning_rate"] == pytest.approx(1e-3)
    assert settings["buffer_size"] == 1_000_000 and isinstance(settings["buffer_size"], int)
    assert settings["policy_kwargs"]["k_range"] == [0.1, 1e4]
