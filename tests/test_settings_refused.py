"""Every setting of ``compare`` and ``adapt`` is applied or refused up front, and bad input is one line."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from stable_baselines3.common.callbacks import BaseCallback

from sb3_paramact.common.smoothness import MIN_STEPS, caps_smoothness, mean_abs_delta
from sb3_paramact.experiments.adapt import command as adapt_command
from sb3_paramact.experiments.adapt.adapt_config import AdaptConfig
from sb3_paramact.experiments.adapt.cells import PretrainTask, execute_pretrain
from sb3_paramact.experiments.adapt.command import build_parser as adapt_parser
from sb3_paramact.experiments.adapt.command import main as adapt_main
from sb3_paramact.experiments.adapt.config import resolve_config
from sb3_paramact.experiments.common import backends
from sb3_paramact.experiments.common.backends import run_tasks as real_run_tasks
from sb3_paramact.experiments.common.progress import StepReporter
from sb3_paramact.experiments.common.records import open_compare_store as open_store
from sb3_paramact.experiments.compare.command import build_parser, grid_from_args
from sb3_paramact.experiments.compare.command import main as compare_main
from sb3_paramact.experiments.compare.spec import RunSpec
from sb3_paramact.experiments.compare.worker import CompareTask, execute_task
from sb3_paramact.zoo import building, registry

#: A grid that check_buildable builds in a moment; nothing here trains.
SMALL = ["--seeds", "1", "--set", "learning_starts=100", "--set", "policy_kwargs={net_arch: [8]}"]
ADAPT = ["--preset", "quick", "--gain", "0.5"]


def compare_grid(*options: str) -> list[RunSpec]:
    return grid_from_args(build_parser().parse_args([*SMALL, *options]))[1]


def adapt_config(*options: str) -> AdaptConfig:
    return resolve_config(adapt_parser().parse_args([*ADAPT, *options]))


def _no_training(*args: Any, **kwargs: Any) -> Any:
    raise AssertionError("the command started training instead of refusing its input")


@pytest.fixture(autouse=True)
def never_train(monkeypatch: pytest.MonkeyPatch) -> None:
    """A command that should refuse its input fails this test at once if it starts its runs instead."""
    monkeypatch.setattr(backends, "run_tasks", _no_training)
    monkeypatch.setattr(adapt_command, "run_tasks", _no_training)


def refused(main: Callable[[list[str]], int], argv: list[str], tmp_path: Path, capsys: Any) -> str:
    """The one-line error of a command refused with exit code 2, having created nothing."""
    with pytest.raises(SystemExit) as exit_info:
        main([*argv, "--out", str(tmp_path / "never")])
    assert exit_info.value.code == 2
    assert not (tmp_path / "never").exists()
    err: str = capsys.readouterr().err
    assert "Traceback" not in err
    return err.strip().splitlines()[-1]


def test_scientific_notation_is_a_number() -> None:
    specs = compare_grid(
        "--variants", "param", "--n-timesteps", "300",
        "--set", "learning_rate=1e-3",
        "--set", "buffer_size=1e6",
        "--set", "policy_kwargs={net_arch: [8], k_range: [0.1, 1e4]}",
    )  # fmt: skip
    settings: dict[str, Any] = specs[0].settings
    assert settings["learning_rate"] == pytest.approx(1e-3)
    assert settings["buffer_size"] == 1_000_000 and isinstance(settings["buffer_size"], int)
    assert settings["policy_kwargs"]["k_range"] == [0.1, 1e4]


def test_set_n_timesteps_is_the_budget_as_in_rl_zoo3() -> None:
    # The quick presets have budgets of their own (compare 20000, adapt 300): --set replaces them.
    assert {(spec.n_timesteps, spec.settings["n_timesteps"]) for spec in compare_grid("--set", "n_timesteps=500")} == {
        (500, 500)
    }
    assert {spec.n_timesteps for spec in compare_grid("--set", "n_timesteps=5e2", "--n-timesteps", "500")} == {500}
    config = adapt_config("--set", "n_timesteps=400")
    assert {settings["n_timesteps"] for settings in config.settings.values()} == {400}


@pytest.mark.parametrize("value", ["0", "-5", "abc", "2.5"])
@pytest.mark.parametrize("command", [compare_main, adapt_main], ids=["compare", "adapt"])
def test_bad_set_n_timesteps_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], command: Callable[[list[str]], int], value: str
) -> None:
    argv = [*(SMALL if command is compare_main else ADAPT), "--set", f"n_timesteps={value}"]
    assert "--set n_timesteps" in refused(command, argv, tmp_path, capsys)


def test_set_n_timesteps_contradicting_the_option_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    line = refused(compare_main, [*SMALL, "--n-timesteps", "300", "--set", "n_timesteps=500"], tmp_path, capsys)
    assert "--set n_timesteps=500 and --n-timesteps 300 disagree" in line


class CountingCallback(BaseCallback):
    """Counts the steps it sees, for checking that a ``callback`` setting is applied."""

    steps = 0

    def _on_step(self) -> bool:
        CountingCallback.steps += 1
        return True


WRAPPING = [
    "normalize=true",
    "normalize=maybe",
    "n_envs=4",
    "frame_stack=4",
    "env_wrapper=gymnasium.wrappers.TimeAwareObservation",
    "vec_env_wrapper=stable_baselines3.common.vec_env.VecMonitor",
    "monitor_kwargs={info_keywords: [is_success]}",
]


@pytest.mark.parametrize("setting", WRAPPING)
def test_wrapping_settings_the_runs_do_not_apply_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], setting: str
) -> None:
    key = setting.split("=")[0]
    line = refused(compare_main, [*SMALL, "--set", setting], tmp_path, capsys)
    assert f"--set {key}=" in line and "does not apply" in line
    if key != "n_envs":  # adapt pre-trains on n_envs envs
        line = refused(adapt_main, [*ADAPT, "--set", setting], tmp_path, capsys)
        assert f"--set {key}=" in line and "does not apply" in line


def test_wrapping_settings_that_are_off_are_accepted() -> None:
    specs = compare_grid("--set", "n_envs=1", "--set", "normalize=false", "--set", "frame_stack=null")
    assert specs[0].settings["normalize"] is False
    assert adapt_config("--set", "n_envs=2").settings["param"]["n_envs"] == 2


def test_a_registry_entry_with_a_wrapper_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    read = registry._read_registry

    def with_normalize(algo: str) -> dict[str, dict[str, Any]]:
        return {env: {**entry, "normalize": True} for env, entry in read(algo).items()}

    monkeypatch.setattr(registry, "_read_registry", with_normalize)
    with pytest.raises(ValueError, match=r"the ddpg settings of Pendulum-v1 .* normalize=True .* does not apply"):
        compare_grid()
    with pytest.raises(ValueError, match=r"normalize=True .* does not apply"):
        adapt_config()


def test_adapt_applies_the_callback_setting_in_pre_training() -> None:
    config = adapt_config("--set", f"callback={__name__}.CountingCallback", "--variants", "param")
    CountingCallback.steps = 0
    task = PretrainTask(config, "param", config.seeds[0])
    output = execute_pretrain(task, StepReporter(None, task.run_id))
    assert output.record is not None
    assert CountingCallback.steps == config.settings["param"]["n_timesteps"]


def test_repeated_envs_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    line = refused(compare_main, [*SMALL, "--envs", "Pendulum-v1", "Pendulum-v1"], tmp_path, capsys)
    assert "--envs must be distinct" in line and "Pendulum-v1" in line


def test_max_steps_below_what_the_smoothness_measure_needs_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    line = refused(compare_main, [*SMALL, "--max-steps", str(MIN_STEPS - 1)], tmp_path, capsys)
    assert f"--max-steps must be at least {MIN_STEPS}" in line
    with pytest.raises(ValueError, match="at least"):
        caps_smoothness(np.zeros(MIN_STEPS - 1))
    assert caps_smoothness(np.zeros(MIN_STEPS)) == 0.0 and mean_abs_delta(np.zeros(MIN_STEPS)) == 0.0
    assert compare_grid("--max-steps", str(MIN_STEPS))[0].max_steps == MIN_STEPS


@pytest.mark.parametrize(
    "net_arch", ["[-1]", "[0]", "[8, -2]", "[a]", "[8.5]", "[true]", "8", "{pi: [8]}", "{pi: [8], qf: [-2]}"]
)
@pytest.mark.parametrize("command", [compare_main, adapt_main], ids=["compare", "adapt"])
def test_bad_net_arch_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], command: Callable[[list[str]], int], net_arch: str
) -> None:
    argv = [*(SMALL if command is compare_main else ADAPT), "--set", f"policy_kwargs={{net_arch: {net_arch}}}"]
    line = refused(command, argv, tmp_path, capsys)
    assert "policy_kwargs net_arch must be a list of hidden layer sizes (ints >= 1)" in line


def test_good_net_arch_forms_are_accepted() -> None:
    for net_arch in ("[]", "[8, 8]", "{pi: [8], qf: [16]}"):
        assert compare_grid("--set", f"policy_kwargs={{net_arch: {net_arch}}}")


@pytest.fixture(scope="module")
def finished_grid(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[str]]:
    """A folder with one finished tiny run, and the options that make its grid."""
    options = [*SMALL, "--variants", "param", "--n-timesteps", "300", "--trials", "1", "--episodes", "1",
               "--max-steps", "20", "--eval-freq", "150", "--eval-episodes", "1", "--bootstrap-reps", "20"]  # fmt: skip
    out = tmp_path_factory.mktemp("grid") / "out"
    specs = grid_from_args(build_parser().parse_args(options))[1]
    result = real_run_tasks([CompareTask(s) for s in specs], execute_task, open_store(out), label="compare")
    assert len(result.finished) == 1, result.failed
    return out, options


def _damage_trace(out: Path) -> str:
    (trace,) = out.glob("runs/*/trace.npz")
    trace.write_bytes(trace.read_bytes() + b"x")
    return f"its file {trace} does not match its checksum"


def _damage_model(out: Path) -> str:
    (model,) = out.glob("runs/*/best_model.zip")
    model.write_bytes(model.read_bytes() + b"x")
    return f"its artifact {model} does not match its checksum"


def _damage_record(out: Path) -> str:
    (record,) = out.glob("records/*.json")
    record.write_text(record.read_text().replace('"best_timestep": ', '"best_timestep": 1'))
    return f"{record}: checksum mismatch (edited or partly written)"


@pytest.mark.parametrize("damage", [_damage_trace, _damage_model, _damage_record], ids=["trace", "model", "record"])
def test_report_only_names_the_file_and_the_reason(
    finished_grid: tuple[Path, list[str]],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    damage: Callable[[Path], str],
) -> None:
    source, options = finished_grid
    out = tmp_path / "out"
    shutil.copytree(source, out)
    reason = damage(out)
    compare_main([*options, "--report-only", "--out", str(out)])
    err = capsys.readouterr().err
    assert reason in err and "not in the report" in err, err


@pytest.mark.parametrize("option", ["--report-dir", None])
def test_report_only_on_a_folder_without_runs_is_refused(
    finished_grid: tuple[Path, list[str]], tmp_path: Path, capsys: pytest.CaptureFixture[str], option: str | None
) -> None:
    extra = [option, str(tmp_path / "reports")] if option else []
    line = refused(compare_main, [*SMALL, "--report-only", *extra], tmp_path, capsys)
    assert "--report-only" in line and "holds no runs" in line
    assert not (tmp_path / "reports").exists()
    source, options = finished_grid
    with pytest.raises(SystemExit):
        compare_main([*options, "--seeds", "9,", "--report-only", "--out", str(source)])
    assert "holds 1 of other settings" in capsys.readouterr().err


@pytest.fixture(scope="module")
def saved_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An untrained ParamTanh DDPG model of Pendulum-v1, saved: adapt checks it and trains nothing here."""
    path = tmp_path_factory.mktemp("model") / "model.zip"
    settings = registry.load_hyperparams("ddpg", "Pendulum-v1", "param", {"policy_kwargs": {"net_arch": [8]}})
    building.build_model("ddpg", "Pendulum-v1", settings, seed=0).save(path)
    return path


@pytest.mark.parametrize(
    ("options", "named"),
    [
        (["--set", "learning_rate=1e-4"], "['learning_rate']"),
        (["--set", "n_timesteps=500"], "['n_timesteps']"),
        (["--n-timesteps", "500"], "['--n-timesteps']"),
    ],
)
def test_adapt_refuses_pre_training_settings_for_a_given_model(
    saved_model: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], options: list[str], named: str
) -> None:
    line = refused(adapt_main, [*ADAPT, "--model", str(saved_model), *options], tmp_path, capsys)
    assert f"--model gives trained models, adapted as they were saved: {named} would not be used" in line


def test_adapt_applies_the_noise_of_a_given_model_s_settings(saved_model: Path) -> None:
    config = adapt_config("--model", str(saved_model), "--set", "noise_type=normal", "--set", "noise_std=0.3")
    assert config.settings["param"]["noise_std"] == 0.3
