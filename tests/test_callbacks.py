"""ParamActivationCallback: real training runs, event files read back with EventAccumulator."""

from __future__ import annotations

import csv
import importlib.util
import json
import logging
import math
import subprocess
import sys
import warnings
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3 import DDPG, TD3
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import VecNormalize
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

import sb3_paramact  # noqa: F401  (registers the policy names)
from sb3_paramact.common import callbacks as callbacks_module
from sb3_paramact.common.callbacks import CURVES_TAG, SMOOTHNESS_TAGS, ParamActivationCallback, scalar_tags

TINY = dict(net_arch=[8])
NO_HEAD_MESSAGE = "no parameterised activation head"


def events(log_dir: Path) -> EventAccumulator:
    """All event files of one TensorBoard run directory."""
    accumulator = EventAccumulator(str(log_dir), size_guidance={"scalars": 0, "histograms": 0, "images": 0})
    accumulator.Reload()
    return accumulator


def steps(accumulator: EventAccumulator, tag: str) -> list[int]:
    """The steps of a scalar tag, sorted (a run continued by a second learn() call has two event files,
    whose names TensorBoard may not sort in time order)."""
    return sorted(event.step for event in accumulator.Scalars(tag))


def train(
    tmp_path: Path,
    callback: ParamActivationCallback | None,
    policy: str = "ParamTanhPolicy",
    algo: type[TD3] = DDPG,
    total: int = 300,
    log_interval: int = 4,
    env: Any = "Pendulum-v1",
) -> tuple[Any, Path]:
    model = algo(
        policy, env, policy_kwargs=TINY, learning_starts=50, tensorboard_log=str(tmp_path), seed=0, device="cpu"
    )
    model.learn(total, callback=callback, log_interval=log_interval, tb_log_name="run")
    return model, tmp_path / "run_1"


class DictPendulum(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Pendulum with a ``Dict`` observation ``{"angle": (cos, sin), "velocity": (omega,)}``, recreatable from a spec."""

    def __init__(self, env: gym.Env) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.ObservationWrapper.__init__(self, env)
        self.observation_space = spaces.Dict(
            angle=spaces.Box(-1.0, 1.0, (2,), np.float32), velocity=spaces.Box(-8.0, 8.0, (1,), np.float32)
        )

    def observation(self, observation: np.ndarray) -> dict[str, np.ndarray]:
        return {"angle": observation[:2], "velocity": observation[2:]}


class OpaqueDictPendulum(DictPendulum):
    """The same, but gymnasium cannot recreate it from the spec (no constructor arguments recorded)."""

    def __init__(self, env: gym.Env) -> None:
        gym.ObservationWrapper.__init__(self, env)
        self.observation_space = DictPendulum(env).observation_space


# -- the main run: every tag, at its step, SB3's own records unchanged ------------------------------------


@pytest.fixture(scope="module")
def main_runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, EventAccumulator, EventAccumulator]:
    tmp = tmp_path_factory.mktemp("main")
    callback = ParamActivationCallback(log_freq=100, figure_freq=150, actuator_names=["torque"])
    model, run = train(tmp / "with", callback, total=400, log_interval=1)
    _, baseline = train(tmp / "without", None, total=400, log_interval=1)
    return model, events(run), events(baseline)


def test_every_tag_with_finite_values_inside_k_range(main_runs) -> None:
    model, acc, _ = main_runs
    k_min, k_max = model.actor.k_range
    for tag in scalar_tags(["torque"]):
        values = [event.value for event in acc.Scalars(tag)]
        assert steps(acc, tag) == [100, 200, 300, 400], tag
        assert all(math.isfinite(v) for v in values), tag
        if "/k_mean/" in tag:
            assert all(k_min <= v <= k_max for v in values), values
        if tag.endswith("_std/torque"):
            assert all(v >= 0 for v in values)
    # k moves away from its initial value 1 as the head learns.
    assert any(abs(event.value - 1.0) > 1e-3 for event in acc.Scalars("paramact/k_mean/torque"))
    for tag in ("paramact/k/torque", "paramact/x0/torque"):
        histograms = acc.Histograms(tag)
        assert [h.step for h in histograms] == [100, 200, 300, 400]
        # SB3 calls the callback before storing the step's transition: 99 observations at step 100.
        assert histograms[0].histogram_value.num == 99
        assert histograms[-1].histogram_value.num == 256
    for tag in SMOOTHNESS_TAGS:
        assert steps(acc, tag) == [150, 300]
        assert all(math.isfinite(event.value) and event.value >= 0 for event in acc.Scalars(tag))
    images = acc.Images(CURVES_TAG)
    assert [image.step for image in images] == [150, 300]
    assert images[0].width > 100 and images[0].height > 100
    assert images[0].encoded_image_string[:4] == b"\x89PNG"


def test_sb3_records_unchanged(main_runs) -> None:
    _, acc, baseline = main_runs
    sb3_tags = [tag for tag in baseline.Tags()["scalars"] if tag.startswith(("rollout/", "train/"))]
    assert {"rollout/ep_rew_mean", "train/actor_loss", "train/critic_loss"} <= set(sb3_tags)
    for tag in sb3_tags:
        assert steps(acc, tag) == steps(baseline, tag) == [200, 400], tag
        # The callback draws no random numbers from training's generators: the very same values.
        assert [e.value for e in acc.Scalars(tag)] == [e.value for e in baseline.Scalars(tag)], tag


def test_short_run_and_several_learn_calls(tmp_path: Path) -> None:
    # 150 + 150 steps, shorter than SB3's own logging interval (4 episodes of 200 steps).
    model = DDPG("ParamTanhPolicy", "Pendulum-v1", policy_kwargs=TINY, learning_starts=50, seed=0)
    model.tensorboard_log = str(tmp_path)
    callback = ParamActivationCallback(log_freq=100, figure_freq=150)
    model.learn(150, callback=callback, tb_log_name="run")
    model.learn(150, callback=callback, tb_log_name="run", reset_num_timesteps=False)
    acc = events(tmp_path / "run_1")
    assert "rollout/ep_rew_mean" not in acc.Tags()["scalars"]
    assert steps(acc, "paramact/k_mean/a0") == [100, 200, 300]
    assert steps(acc, SMOOTHNESS_TAGS[0]) == [150, 300]
    assert sorted(image.step for image in acc.Images(CURVES_TAG)) == [150, 300]


def test_dict_observations_and_several_envs(tmp_path: Path) -> None:
    env = make_vec_env("Pendulum-v1", n_envs=2, seed=0, wrapper_class=DictPendulum)
    callback = ParamActivationCallback(log_freq=100, figure_freq=200, batch_size=64)
    _, run = train(tmp_path, callback, policy="MultiInputParamTanhPolicy", algo=TD3, env=env)
    acc = events(run)
    assert steps(acc, "paramact/x0_mean/a0") == [100, 200, 300]
    assert acc.Histograms("paramact/k/a0")[-1].histogram_value.num == 64
    assert steps(acc, SMOOTHNESS_TAGS[1]) == [200]
    assert len(acc.Images(CURVES_TAG)) == 1


def test_vec_normalize(tmp_path: Path) -> None:
    env = VecNormalize(make_vec_env("Pendulum-v1", n_envs=1, seed=0))
    callback = ParamActivationCallback(log_freq=100, figure_freq=100, max_episode_steps=50)
    model, run = train(tmp_path, callback, env=env, total=200)
    acc = events(run)
    assert steps(acc, "paramact/k_mean/a0") == steps(acc, SMOOTHNESS_TAGS[0]) == [100, 200]
    assert len(acc.Images(CURVES_TAG)) == 2
    # k and x0 are evaluated on observations normalised as for training, not on the raw buffer contents.
    buffer = model.replay_buffer
    newest_raw = buffer.observations[buffer.pos - 1]
    recent = callback._recent_observations().numpy()
    np.testing.assert_allclose(recent[0], env.normalize_obs(newest_raw)[0], rtol=1e-5)
    assert not np.allclose(recent[0], newest_raw[0])


def test_env_not_recreatable_warns_and_eval_env_fixes_it(tmp_path: Path) -> None:
    env = make_vec_env("Pendulum-v1", n_envs=1, seed=0, wrapper_class=OpaqueDictPendulum)
    callback = ParamActivationCallback(log_freq=100, figure_freq=100)
    with pytest.warns(UserWarning, match="no smoothness episode.*pass eval_env"):
        _, run = train(tmp_path / "a", callback, policy="MultiInputParamTanhPolicy", env=env, total=200)
    tags = events(run).Tags()["scalars"]
    assert "paramact/k_mean/a0" in tags and SMOOTHNESS_TAGS[0] not in tags

    eval_env = OpaqueDictPendulum(gym.make("Pendulum-v1"))
    callback = ParamActivationCallback(log_freq=100, figure_freq=100, eval_env=eval_env, max_episode_steps=30)
    _, run = train(tmp_path / "b", callback, policy="MultiInputParamTanhPolicy", env=env, total=200)
    assert steps(events(run), SMOOTHNESS_TAGS[0]) == [100, 200]


# -- loggers without TensorBoard --------------------------------------------------------------------------


def test_stdout_csv_json_only(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    model = DDPG("ParamTanhPolicy", "Pendulum-v1", policy_kwargs=TINY, learning_starts=50, seed=0)
    model.set_logger(configure(str(tmp_path), ["stdout", "csv", "json"]))
    callback = ParamActivationCallback(log_freq=100, figure_freq=150, actuator_names=["torque"])
    model.learn(400, callback=callback, log_interval=1)
    with open(tmp_path / "progress.csv") as file:
        rows = list(csv.DictReader(file))
    assert len(rows) == 2  # SB3's own two dumps, nothing added
    for tag in [*scalar_tags(["torque"]), *SMOOTHNESS_TAGS]:
        assert all(math.isfinite(float(row[tag])) for row in rows), tag
    assert not any(key.startswith(("paramact/k/", "paramact/x0/", CURVES_TAG)) for key in rows[0])
    lines = [json.loads(line) for line in (tmp_path / "progress.json").read_text().splitlines()]
    assert all("paramact/k_mean/torque" in line and "paramact/smoothness/caps_sm" in line for line in lines)
    assert "k_mean/torque" in capsys.readouterr().out


# -- models without a parameterised head ------------------------------------------------------------------


@pytest.mark.parametrize("policy", ["ClassicTanhPolicy", "MlpPolicy"])
def test_classic_policy_logs_smoothness_without_a_warning(
    tmp_path: Path, policy: str, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setattr(callbacks_module, "_REPORTED_NO_HEAD", set())
    caplog.set_level(logging.INFO, logger=callbacks_module.__name__)
    model = DDPG(policy, "Pendulum-v1", policy_kwargs=TINY, learning_starts=50, seed=0)
    model.tensorboard_log = str(tmp_path)
    callback = ParamActivationCallback(log_freq=50, figure_freq=100, max_episode_steps=50)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model.learn(100, callback=callback, tb_log_name="run")
        model.learn(100, callback=callback, tb_log_name="run", reset_num_timesteps=False)
    assert not [w for w in caught if NO_HEAD_MESSAGE in str(w.message)]  # a supported policy: no warning
    messages = [record.getMessage() for record in caplog.records if NO_HEAD_MESSAGE in record.getMessage()]
    assert len(messages) == 1 and policy in messages[0]
    acc = events(tmp_path / "run_1")
    for tag in SMOOTHNESS_TAGS:
        assert steps(acc, tag) == [100, 200]
    assert not any(tag.startswith(("paramact/k", "paramact/x0")) for tag in acc.Tags()["scalars"])
    assert acc.Tags()["histograms"] == [] and acc.Tags()["images"] == []


# -- rl-zoo3 ------------------------------------------------------------------------------------------------


def test_rl_zoo3_yaml_callback(tmp_path: Path) -> None:
    config = tmp_path / "ddpg.yml"
    config.write_text(
        "Pendulum-v1:\n"
        "  n_timesteps: 300\n"
        "  policy: 'ParamTanhPolicy'\n"
        '  policy_kwargs: "dict(net_arch=[8])"\n'
        "  learning_starts: 50\n"
        "  callback:\n"
        "    - sb3_paramact.callbacks.ParamActivationCallback: {actuator_names: [torque], log_freq: 100, "
        "figure_freq: 150}\n"
    )
    command = [
        sys.executable, "-m", "rl_zoo3.train", "--algo", "ddpg", "--env", "Pendulum-v1", "--conf-file", str(config),
        "--gym-packages", "sb3_paramact", "-tb", str(tmp_path / "tb"), "-n", "300",
        "--log-folder", str(tmp_path / "logs"), "--seed", "0", "--eval-freq", "-1",
    ]  # fmt: skip
    result = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-3000:]
    (run,) = (tmp_path / "tb" / "Pendulum-v1").iterdir()
    acc = events(run)
    for tag in scalar_tags(["torque"]):
        assert steps(acc, tag) == [100, 200, 300], tag
    for tag in SMOOTHNESS_TAGS:
        assert steps(acc, tag) == [150, 300], tag
    assert set(acc.Tags()["histograms"]) == {"paramact/k/torque", "paramact/x0/torque"}
    assert len(acc.Images(CURVES_TAG)) == 2


# -- arguments ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        (dict(log_freq=0), ValueError, "log_freq"),
        (dict(log_freq=True), ValueError, "log_freq"),
        (dict(figure_freq=-5), ValueError, "figure_freq"),
        (dict(batch_size=1.5), ValueError, "batch_size"),
        (dict(max_episode_steps=0), ValueError, "max_episode_steps"),
        (dict(actuator_names="torque"), TypeError, "actuator_names"),
        (dict(actuator_names=["a", ""]), TypeError, "actuator_names"),
        (dict(actuator_names=["hip", "hip"]), ValueError, "unique"),
        (dict(actuator_names=["x" * 30 + "1", "x" * 30 + "2"]), ValueError, "truncated"),
        (dict(eval_env="Pendulum-v1"), TypeError, "eval_env"),
        (dict(episode_seed=1.0), TypeError, "episode_seed"),
    ],
)
def test_bad_arguments(kwargs: dict[str, Any], error: type[Exception], match: str) -> None:
    with pytest.raises(error, match=match):
        ParamActivationCallback(**kwargs)


def test_actuator_names_must_match_action_dims() -> None:
    model = DDPG("ParamTanhPolicy", "Pendulum-v1", policy_kwargs=TINY)
    callback = ParamActivationCallback(actuator_names=["hip", "knee"])
    with pytest.raises(ValueError, match="2 names but the action space has 1"):
        callback.init_callback(model)


def test_example_runs(tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    path = Path(__file__).parents[1] / "examples" / "tensorboard_inspect.py"
    spec = importlib.util.spec_from_file_location("tensorboard_inspect", path)
    assert spec is not None and spec.loader is not None
    example = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, spec.name, example)  # dataclasses look their module up
    spec.loader.exec_module(example)
    arguments = ["--steps", "200", "--log-freq", "100", "--figure-freq", "200", "--log-dir", str(tmp_path)]
    run_dir = example.main(arguments)
    assert steps(events(run_dir), "paramact/k_mean/torque") == [100, 200]
    out = capsys.readouterr().out
    assert "image     paramact/curves" in out and "tensorboard --logdir" in out
