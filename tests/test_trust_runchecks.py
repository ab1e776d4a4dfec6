"""Issue 48, trust at every door: a setting a report claims is the one that applied, and every run is checked
before the first one starts (both engines alike); a run that turns NaN stops, naming the step."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch as th
from stable_baselines3 import DDPG, TD3
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.utils import LinearSchedule

import sb3_paramact  # noqa: F401  (registers the policy names)
from sb3_paramact.common.wrappers import NonFiniteError
from sb3_paramact.experiments.common.progress import StepReporter
from sb3_paramact.experiments.compare.command import build_parser, grid_from_args
from sb3_paramact.experiments.compare.spec import RunSpec
from sb3_paramact.experiments.compare.stacked_worker import StackedTask, execute_stacked
from sb3_paramact.experiments.compare.worker import CompareTask, execute_task, training_env
from sb3_paramact.stacked import StackedEngine
from sb3_paramact.zoo.building import build_model
from sb3_paramact.zoo.settings import validate_settings

#: A grid of one tiny run that builds in a moment.
TINY = [
    "--seeds", "0,", "--variants", "param", "--n-timesteps", "300", "--trials", "1", "--episodes", "1",
    "--max-steps", "60", "--set", "learning_starts=100", "--set", "policy_kwargs={net_arch: [8]}",
]  # fmt: skip


def tiny_spec(*options: str) -> RunSpec:
    [spec] = grid_from_args(build_parser().parse_args([*TINY, *options]))[1]
    return spec


def refused_by_the_cli(options: list[str], tmp_path: Path) -> str:
    """Run ``compare`` as a user types it; return its one error line, having checked rc 2 and that nothing ran."""
    out = tmp_path / "out"
    command = [sys.executable, "-m", "sb3_paramact.experiments.compare", *TINY, *options, "--out", str(out)]
    done = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr
    assert not out.exists(), "a refused grid created its folder"
    line = done.stderr.strip().splitlines()[-1]
    assert line.startswith("sb3-paramact compare: error: ")
    return line


# 1. --train-episode-steps is the cut that applies, also above the env's own time limit.


def test_a_training_cut_above_the_env_s_own_limit_applies() -> None:
    spec = tiny_spec("--train-episode-steps", "250", "--set", "learning_starts=290")  # Pendulum's own limit: 200
    model = build_model(spec.algo, training_env(spec), spec.settings, seed=0)
    model.learn(260)
    assert [info["l"] for info in model.ep_info_buffer] == [250]
    buffer = model.replay_buffer
    assert list(np.flatnonzero(buffer.timeouts[: buffer.pos, 0])) == [249]  # a truncation, as below the limit


# 2. The stacked engine refuses seeds whose settings differ, naming the setting and the seeds.


def _noise(sigma: float) -> NormalActionNoise:
    return NormalActionNoise(np.zeros(1), np.full(1, sigma))


DIFFERING: dict[str, Any] = {
    "learning_rate": lambda s: {"learning_rate": 1e-3 * (1 + s)},
    "learning_rate schedule": lambda s: {"learning_rate": LinearSchedule(1e-3, 1e-4 * (1 + s), 1.0)},
    "policy.k_range": lambda s: {"policy_kwargs": {"net_arch": [8], "k_range": (0.1, 5.0 * (1 + s))}},
    "policy.optimizer_kwargs": lambda s: {"policy_kwargs": {"net_arch": [8], "optimizer_kwargs": {"eps": 1e-8 + s}}},
    "policy.net_arch": lambda s: {"policy_kwargs": {"net_arch": [8 + s]}},
    "action_noise": lambda s: {"action_noise": _noise(0.1 * (1 + s))},
    "buffer_size": lambda s: {"buffer_size": 1000 + s},
    "target_policy_noise": lambda s: {"target_policy_noise": 0.2 * (1 + s)},
}


def _make(changes: Any, algo: type = TD3) -> Any:
    def make(seed: int) -> Any:
        settings: dict[str, Any] = {"learning_starts": 100, "policy_kwargs": {"net_arch": [8]}, **changes(seed)}
        return algo("ParamTanhPolicy", "Pendulum-v1", seed=seed, **settings)

    return make


@pytest.mark.parametrize("setting", list(DIFFERING))
def test_the_stacked_engine_refuses_seeds_whose_settings_differ(setting: str) -> None:
    name = setting.split(" ")[0]
    with pytest.raises(ValueError, match=rf"^{name} differs between seed 3 \(.*\) and seed 5 "):
        StackedEngine.build(_make(DIFFERING[setting]), [3, 5])


def test_seeds_built_alike_stack_whatever_their_logs(tmp_path: Path) -> None:
    def make(seed: int) -> Any:
        noise = _noise(0.1)  # a noise of its own per seed, of the same settings
        tensorboard = str(tmp_path / str(seed))
        return DDPG("ParamTanhPolicy", "Pendulum-v1", seed=seed, action_noise=noise, tensorboard_log=tensorboard)

    engine = StackedEngine.build(make, [0, 1])
    assert len(engine.models) == 2


# 3. Class-valued settings are resolved or refused up front.


def test_a_replay_buffer_named_as_rl_zoo3_names_it_is_built() -> None:
    spec = tiny_spec("--set", "replay_buffer_class=ReplayBuffer", "--set", "replay_buffer_kwargs=dict()")
    model = build_model(spec.algo, training_env(spec), spec.settings, seed=0)
    assert type(model.replay_buffer) is ReplayBuffer


def test_replay_buffer_kwargs_are_read_as_rl_zoo3_reads_them_and_nothing_is_evaluated() -> None:
    settings = validate_settings("td3", {"policy": "MlpPolicy", "replay_buffer_kwargs": "dict(n_sampled_goal=4)"})
    assert settings["replay_buffer_kwargs"] == {"n_sampled_goal": 4}
    with pytest.raises(ValueError, match=r"^replay_buffer_kwargs 'dict\(x=os.system\)': 'os.system' is not allowed"):
        validate_settings("td3", {"policy": "MlpPolicy", "replay_buffer_kwargs": "dict(x=os.system)"})


@pytest.mark.parametrize("engine", ["sb3", "stacked"])
@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("HerReplayBuffer", "replay_buffer_class=HerReplayBuffer needs a goal-conditioned env"),
        ("NoSuchBuffer", "replay_buffer_class must be one of ['DictReplayBuffer', 'HerReplayBuffer'"),
    ],
)
def test_a_replay_buffer_that_cannot_be_built_is_refused_in_one_line(
    engine: str, value: str, message: str, tmp_path: Path
) -> None:
    line = refused_by_the_cli(["--engine", engine, "--set", f"replay_buffer_class={value}"], tmp_path)
    assert message in line


# 4. Both engines check every run before the first one starts.


def test_a_seed_out_of_numpy_s_range_is_refused_before_any_run(tmp_path: Path) -> None:
    line = refused_by_the_cli(["--seeds", "4294967296,"], tmp_path)
    assert "--seeds must lie in 0..4294967295" in line and "[4294967296]" in line


def test_a_conf_file_s_env_kwargs_that_break_the_env_are_refused_before_any_run(tmp_path: Path) -> None:
    conf = tmp_path / "tuned.yml"
    conf.write_text(
        "Pendulum-v1:\n  n_timesteps: 300\n  policy: ParamTanhPolicy\n  learning_starts: 100\n"
        "  env_kwargs: {g: ten}\n  policy_kwargs: 'dict(net_arch=[8])'\n"
    )
    line = refused_by_the_cli(["--conf-file", str(conf)], tmp_path)
    assert "Pendulum-v1 param (seed 0): the training env (env_kwargs={'g': 'ten'}) fails its first step" in line


def test_a_cut_given_twice_is_refused() -> None:
    with pytest.raises(ValueError, match="both cut Pendulum-v1's training episodes"):
        tiny_spec("--train-episode-steps", "50", "--set", "env_kwargs={max_episode_steps: 80}")


# 5. A run that turns NaN stops, naming the step.


class PoisonActor(BaseCallback):
    """Fills the actor's weights with NaN after step ``at``: a run whose training diverged."""

    def __init__(self, at: int) -> None:
        super().__init__()
        self.at = at

    def _on_step(self) -> bool:
        if self.num_timesteps == self.at:
            with th.no_grad():
                for param in self.model.actor.parameters():
                    param.fill_(float("nan"))
        return True


@pytest.mark.parametrize("engine", ["sb3", "stacked"])
def test_a_run_that_turns_nan_stops_naming_the_step(engine: str) -> None:
    spec = tiny_spec("--engine", engine, "--set", "learning_starts=20")
    poison = [{f"{__name__}.PoisonActor": {"at": 37}}]  # pytest imports this file as a top-level module
    poisoned = RunSpec.from_dict({**spec.to_dict(), "settings": {**spec.settings, "callback": poison}})
    task = CompareTask(poisoned)
    with pytest.raises(NonFiniteError) as error:
        if engine == "sb3":
            execute_task(task, StepReporter(None, task.run_id))
        else:
            execute_stacked(StackedTask((task,)), StepReporter(None, task.run_id))
    assert str(error.value) == "training step 38: found nan in actions (from the model)"
