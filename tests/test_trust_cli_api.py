"""Issue 48 at the command line and the API: one-line usage errors, the pip line of a missing algorithm, no
warning for the classic head, and head policies that refuse sizes and bounds they cannot train with."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import warnings
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3 import DDPG

from sb3_paramact.algorithms import ALGORITHMS, BASE_ALGORITHMS
from sb3_paramact.common import callbacks
from sb3_paramact.common.callbacks import ParamActivationCallback
from tests.blocking import run_command_without

# -- usage errors: one line and where the help is -------------------------------------------------------------

# (command line, the start of the error after "PROG: error: ")
USAGE_ERRORS: list[tuple[list[str], str]] = [
    (["compare", "--no-such-option"], "unrecognized arguments: --no-such-option"),
    (["compare", "--algo", "nosuch"], "argument --algo: invalid choice: 'nosuch'"),
    (["adapt", "--seeds", "x"], "argument --seeds: --seeds takes a count N"),
    (["export", "model.zip", "--format", "onnx"], "the following arguments are required: --out"),
    (["tuned", "--no-such-option"], "the following arguments are required"),
    (["hyperparams", "--variant", "param"], "--variant only applies with --env"),
]


def _run_cli(argv: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
    return subprocess.run(
        [sys.executable, "-m", "sb3_paramact", *argv], capture_output=True, text=True, timeout=300, cwd=cwd, env=env
    )


@pytest.mark.parametrize(("argv", "error"), USAGE_ERRORS, ids=[" ".join(argv) for argv, _ in USAGE_ERRORS])
def test_a_usage_error_is_one_line_that_points_to_help(argv: list[str], error: str, tmp_path: Path) -> None:
    result = _run_cli(argv, tmp_path)
    assert result.returncode == 2, result.stderr
    prog = f"sb3-paramact {argv[0]}"
    [line] = result.stderr.strip().splitlines()
    assert line.startswith(f"{prog}: error: {error}"), line
    assert line.endswith(f"; see '{prog} --help'"), line


def test_an_unknown_command_is_one_line_that_points_to_help(tmp_path: Path) -> None:
    result = _run_cli(["comparee"], tmp_path)
    assert result.returncode == 2
    [line] = result.stderr.strip().splitlines()
    assert line.startswith("sb3-paramact: error: unknown command 'comparee'; choose one of ['adapt', 'compare'")
    assert line.endswith("; see 'sb3-paramact --help'")


# -- an algorithm whose extra is missing ----------------------------------------------------------------------


@pytest.mark.parametrize(("command", "algo"), [("compare", "tqc"), ("adapt", "crossq")])
def test_an_algorithm_without_sb3_contrib_names_the_pip_line(command: str, algo: str, tmp_path: Path) -> None:
    result = run_command_without(["sb3_contrib"], [command, "--algo", algo, "--out", "out"], cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    [line] = result.stderr.strip().splitlines()
    assert line.startswith(
        f"sb3-paramact {command}: error: argument --algo: {algo} needs sb3_contrib: "
        "pip install 'sb3-paramact[contrib]' (from a clone: pip install -e '.[contrib]')"
    ), line
    assert not (tmp_path / "out").exists()


# -- the callback on a policy without a parameterised head ----------------------------------------------------


def test_the_classic_head_gets_no_warning_and_one_info_line_per_process(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture, capfd: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(callbacks, "_REPORTED_NO_HEAD", set())
    caplog.set_level(logging.INFO, logger=callbacks.__name__)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for seed in (0, 1):  # two models, two callbacks: as compare trains seeds in one worker
            model = DDPG("ClassicTanhPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[4]), learning_starts=50,
                         seed=seed)  # fmt: skip
            model.learn(60, callback=ParamActivationCallback(log_freq=50, figure_freq=50, max_episode_steps=5))
    assert [str(w.message) for w in caught if "ParamActivationCallback" in str(w.message)] == []
    assert "parameterised" not in capfd.readouterr().err
    infos = [record for record in caplog.records if "no parameterised activation head" in record.getMessage()]
    assert len(infos) == 1 and infos[0].levelno == logging.INFO
    assert "ClassicTanhPolicy" in infos[0].getMessage()


# -- head policies: sizes and bounds refused at construction -------------------------------------------------

OBS_SPACES: dict[str, spaces.Space] = {
    "": spaces.Box(-1, 1, (3,), np.float32),
    "Cnn": spaces.Box(0, 255, (40, 40, 1), np.uint8),
    "MultiInput": spaces.Dict({"vec": spaces.Box(-1, 1, (3,), np.float32)}),
}
GOOD_ACTIONS = spaces.Box(-1, 1, (2,), np.float32)


class SpacesEnv(gym.Env[Any, np.ndarray]):
    """An env that has only its spaces (models are built, never trained, on it)."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Box) -> None:
        self.observation_space = observation_space
        self.action_space = action_space

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action: np.ndarray) -> tuple[Any, float, bool, bool, dict]:
        return self.observation_space.sample(), 0.0, False, False, {}


def _head_policies() -> list[tuple[str, str]]:
    pairs = []
    for algo in BASE_ALGORITHMS:
        try:
            names = ALGORITHMS[algo].head_policies()
        except ImportError:  # tqc, crossq without sb3-contrib
            continue
        pairs += [(algo, name) for name in names]
    return pairs


HEAD_POLICIES = _head_policies()


def _build(algo: str, policy: str, action_space: spaces.Box, net_arch: Any = (4,)) -> Any:
    form = next((prefix for prefix in ("Cnn", "MultiInput") if policy.startswith(prefix)), "")
    env = SpacesEnv(OBS_SPACES[form], action_space)
    policy_kwargs = {"net_arch": list(net_arch) if isinstance(net_arch, tuple) else net_arch}
    return ALGORITHMS[algo].load()(policy, env, policy_kwargs=policy_kwargs, buffer_size=64, learning_starts=1)


BAD_NET_ARCHS: list[Any] = [[0], [-3], [8, 2.5], [True], {"pi": [0], "qf": [8]}, {"pi": [8], "qf": [-1]}, {"pi": [8]}]


@pytest.mark.parametrize(("algo", "policy"), HEAD_POLICIES, ids=[f"{a}-{p}" for a, p in HEAD_POLICIES])
def test_head_policies_refuse_sizes_and_bounds_they_cannot_train_with(algo: str, policy: str) -> None:
    model = _build(algo, policy, GOOD_ACTIONS)  # the refusals below are of these values alone
    assert model.policy.action_space == GOOD_ACTIONS
    for net_arch in BAD_NET_ARCHS:
        with pytest.raises(ValueError, match=r"net_arch must be .*ints >= 1.*got"):
            _build(algo, policy, GOOD_ACTIONS, net_arch)
    with pytest.raises(ValueError, match=r"action_space must have at least one dimension, got"):
        _build(algo, policy, spaces.Box(-1, 1, (0,), np.float32))
    degenerate = spaces.Box(np.array([-1, 0.5], np.float32), np.array([1, 0.5], np.float32))
    with pytest.raises(ValueError, match=r"action_space must have low < high in every dimension.*\[1\]"):
        _build(algo, policy, degenerate)


@pytest.mark.parametrize("policy", ["ParamTanhPolicy", "ClassicTanhPolicy"])
def test_no_hidden_layer_is_still_allowed(policy: str) -> None:
    model = _build("td3", policy, GOOD_ACTIONS, net_arch=[])
    action, _ = model.predict(OBS_SPACES[""].sample(), deterministic=True)
    assert action.shape == (2,) and np.all(np.isfinite(action))


def test_a_policy_built_directly_refuses_the_same() -> None:
    policy_class = ALGORITHMS["sac"].head_policies()["ParamTanhPolicy"]
    with pytest.raises(ValueError, match="net_arch must be"):
        policy_class(OBS_SPACES[""], GOOD_ACTIONS, lambda _: 1e-3, net_arch=[0])
    with pytest.raises(ValueError, match="action_space must have low < high"):
        policy_class(OBS_SPACES[""], spaces.Box(1.0, 1.0, (1,), np.float32), lambda _: 1e-3)
