"""A run's settings are resolved once, in the documented order, and the record rebuilds the run it describes."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import pytest

from sb3_paramact.experiments.adapt.adapt_config import AdaptConfig
from sb3_paramact.experiments.common.presets import Preset
from sb3_paramact.experiments.common.run_settings import SettingSources, resolve_settings
from sb3_paramact.experiments.compare.command import build_parser, grid_from_args
from sb3_paramact.experiments.compare.spec import RunSpec
from sb3_paramact.zoo.registry import load_hyperparams

PRESET = Preset(
    description="test",
    algo="td3",
    envs=("Pendulum-v1",),
    overrides={"learning_rate": 0.01, "gamma": 0.9, "batch_size": 64},
    env_overrides={"Pendulum-v1": {"gamma": 0.95, "n_timesteps": 4000}},
)


def _resolve(preset: Preset, variant: str = "param", option: int | None = None, **given: Any) -> dict[str, Any]:
    return dict(resolve_settings(SettingSources.of(preset, given, option), "Pendulum-v1", variant))


def test_each_source_replaces_the_ones_below_it() -> None:
    registry = load_hyperparams("td3", "Pendulum-v1", "param")
    settings = _resolve(PRESET)
    assert settings["tau"] == registry["tau"]  # 1. the registry's entry where nothing replaces it
    assert settings["learning_rate"] == 0.01 and settings["batch_size"] == 64  # 2. the preset's overrides
    assert settings["gamma"] == 0.95 and settings["n_timesteps"] == 4000  # 2. then its overrides of the env
    budget = dataclasses.replace(PRESET, n_timesteps=3000)
    assert _resolve(budget)["n_timesteps"] == 3000  # 3. the budget (--n-timesteps or the preset's own)
    assert _resolve(budget, gamma=0.5, n_timesteps=2000)["gamma"] == 0.5  # 4. --set over everything
    assert _resolve(budget, n_timesteps=2000)["n_timesteps"] == 2000
    assert _resolve(PRESET, "classic")["policy"] == "ClassicTanhPolicy"  # 5. the variant's policy


def test_over_a_conf_file_entry_only_the_preset_budget_and_set_apply() -> None:
    entry = {"policy": "ParamTanhPolicy", "n_timesteps": 9000, "learning_rate": 0.0005, "gamma": 0.8}
    preset = dataclasses.replace(PRESET, conf_entries={("Pendulum-v1", "ParamTanhPolicy"): entry})
    settings = _resolve(preset, batch_size=32)
    assert settings["learning_rate"] == 0.0005 and settings["gamma"] == 0.8  # the entry's, not the preset's
    assert settings["n_timesteps"] == 4000 and settings["batch_size"] == 32  # the preset's budget, and --set
    assert "tau" not in settings  # the entry replaces the registry's entry as a whole
    assert _resolve(preset, "classic")["gamma"] == 0.95  # another policy's variants keep the registry's


def test_the_lockstep_phases_follow_the_resolved_budget() -> None:
    settings = _resolve(PRESET, "param-lockstep", n_timesteps=2000)
    (schedule,) = [c for c in settings["callback"] if "sb3_paramact.schedule.LockUnlockSchedule" in c]
    assert schedule["sb3_paramact.schedule.LockUnlockSchedule"] == {"trunk_steps": 200, "head_steps": 200}


@pytest.mark.parametrize(
    "given, option, message",
    [
        ({"n_timesteps": 0}, None, "--set n_timesteps (the training budget, as --n-timesteps) must be a positive"),
        ({"n_timesteps": 500}, 300, "--set n_timesteps=500 and --n-timesteps 300 disagree"),
        ({"normalize": True}, None, "--set normalize=True is an rl-zoo3 setting that this command does not apply"),
    ],
)
def test_the_command_line_sources_are_checked_once_up_front(
    given: dict[str, Any], option: int | None, message: str
) -> None:
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        SettingSources.of(PRESET, given, option)


@pytest.mark.parametrize(
    "options",
    [["--n-timesteps", "1500"], ["--set", "n_timesteps=1500"], ["--set", "n_timesteps=1.5e3", "--n-timesteps", "1500"]],
)
def test_the_budget_goes_from_the_command_line_to_the_run_in_one_place(options: list[str]) -> None:
    """The budget of every source lands in the settings' ``n_timesteps``; the run reads it there, and the
    record's form (the 0.2.0 layout, with the budget beside the settings too) rebuilds the same run."""
    args = build_parser().parse_args(["--preset", "quick", "--seeds", "0,", *options])
    _, specs = grid_from_args(args)
    for spec in specs:
        assert spec.settings["n_timesteps"] == spec.n_timesteps == 1500
        record = spec.to_dict()
        assert record["n_timesteps"] == 1500 and list(record).index("n_timesteps") == list(record).index("settings") + 1
        assert RunSpec.from_dict(record) == spec and RunSpec.from_dict(record).run_id == spec.run_id


def test_a_record_whose_two_budgets_differ_is_refused() -> None:
    args = build_parser().parse_args(["--preset", "quick", "--seeds", "0,", "--variants", "param"])
    (spec,) = grid_from_args(args)[1]
    with pytest.raises(ValueError, match="n_timesteps=7 differs from the settings' n_timesteps=20000"):
        RunSpec.from_dict({**spec.to_dict(), "n_timesteps": 7})


def test_every_committed_adapt_configuration_rebuilds_as_it_was_written() -> None:
    """``config.json`` and each adapt record's ``config`` are an :class:`AdaptConfig`'s ``to_dict``, both ways."""
    files = sorted(Path(__file__).parents[1].glob("results/*/config.json"))
    assert files, "no committed adapt folder"
    for path in files:
        data = json.loads(path.read_text())
        assert AdaptConfig.from_dict(data).to_dict() == data
        for record in sorted((path.parent / "records").glob("*.json"))[:3]:
            config = json.loads(record.read_text())["config"]
            assert AdaptConfig.from_dict(config).to_dict() == config
    with pytest.raises(ValueError, match=r"lacks \['adapt_steps'\]"):
        AdaptConfig.from_dict({k: v for k, v in data.items() if k != "adapt_steps"})
