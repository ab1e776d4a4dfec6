"""A ``--set`` value is validated once, where the registry entry is loaded, and reaches the trainer as it is."""

from __future__ import annotations

import copy
import dataclasses
from typing import Any

import pytest

import sb3_paramact.experiments.common.run_settings
import sb3_paramact.zoo.registry
import sb3_paramact.zoo.settings
from sb3_paramact.experiments.common.progress import StepReporter
from sb3_paramact.experiments.compare.grid import build_grid
from sb3_paramact.experiments.compare.presets import PRESETS
from sb3_paramact.experiments.compare.worker import CompareTask, execute_task
from sb3_paramact.zoo.building import build_model
from sb3_paramact.zoo.registry import load_hyperparams
from sb3_paramact.zoo.settings import Settings


def _count_validations(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    calls: list[str] = []
    original = sb3_paramact.zoo.settings.validate_settings

    def counting(algo: str, settings: dict[str, Any]) -> Settings:
        calls.append(algo)
        return original(algo, settings)

    for module in (sb3_paramact.zoo.settings, sb3_paramact.zoo.registry, sb3_paramact.experiments.common.run_settings):
        monkeypatch.setattr(module, "validate_settings", counting)
    return calls


@pytest.mark.parametrize("variant", ["param", "classic", "mlp", "param-caps", "param-lockstep"])
def test_a_set_value_is_validated_once_from_the_grid_to_the_trained_model(
    variant: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls = _count_validations(monkeypatch)
    preset = dataclasses.replace(PRESETS["quick"], seeds=(0,), n_timesteps=200, eval_freq=100, eval_episodes=1,
                                 trials=1, episodes=1, max_steps=20)  # fmt: skip
    overrides = {"learning_rate": 0.002, "learning_starts": 50}
    (spec,) = build_grid(preset, (variant,), overrides)
    assert len(calls) == 1  # the variant's entry, where it is loaded; checking it is buildable reads it as it is
    assert isinstance(spec.settings, Settings) and spec.settings["learning_rate"] == 0.002
    checked, run_id = copy.deepcopy(dict(spec.settings)), spec.run_id
    output = execute_task(CompareTask(spec), StepReporter(None, spec.run_id))
    assert len(calls) == 1, calls  # the worker built and trained the model from the validated object
    assert dict(spec.settings) == checked and spec.run_id == run_id  # taken as it is, and left as it was
    assert output.record is not None and output.record["config"]["settings"]["learning_rate"] == 0.002


def test_build_model_validates_a_plain_dict_and_not_a_validated_one(monkeypatch: pytest.MonkeyPatch) -> None:
    settings = load_hyperparams("td3", "Pendulum-v1", "param", {"learning_rate": 0.003})
    calls = _count_validations(monkeypatch)
    model = build_model("td3", "Pendulum-v1", settings)
    assert calls == [] and model.learning_rate == 0.003
    model = build_model("td3", "Pendulum-v1", dict(settings))  # a plain dict: checked first
    assert calls == ["td3"]
    with pytest.raises(ValueError, match="learning_rate"):
        build_model("td3", "Pendulum-v1", {**settings, "learning_rate": -1})
    build_model("ddpg", "Pendulum-v1", settings)  # validated for td3, not for ddpg: checked for ddpg
    assert calls == ["td3", "td3", "ddpg"]
