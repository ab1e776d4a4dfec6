"""The CAPS algorithms from rl-zoo3's command line, through ``sb3-paramact zoo`` (tiny budgets, real subprocesses).

rl-zoo3's own ``python -m rl_zoo3.train`` refuses ``--algo caps_td3`` (its choices are fixed before
``--gym-packages`` is imported); ``sb3-paramact zoo train`` adds the CAPS algorithms, then runs it.
"""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from sb3_paramact.caps import CAPS_ALGOS, CAPS_DEFAULTS
from sb3_paramact.zoo.command import main as zoo_main
from sb3_paramact.zoo.registry import load_hyperparams

ENV_ID = "Pendulum-v1"
CALLBACK = "sb3_paramact.callbacks.ParamActivationCallback"
ENV = {**os.environ, "MPLBACKEND": "Agg", "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
TIMEOUT = 240
# algo -> (how the user starts it, policy switch, one CAPS override)
RUNS: dict[str, tuple[list[str], str, str]] = {
    "caps_ddpg": (
        [sys.executable, "-m", "sb3_paramact.cli", "zoo", "train"],
        "ClassicTanhPolicy",
        "caps_spatial_std:0.2",
    ),
    "caps_td3": ([sys.executable, "-m", "sb3_paramact.zoo.command", "train"], "MlpPolicy", "caps_temporal_weight:3.0"),
}


class _ZooConfigLoader(yaml.SafeLoader):
    """Safe loader that also reads the ``OrderedDict`` rl-zoo3 dumps into ``config.yml``."""


def _ordered_dict(loader: yaml.SafeLoader, node: yaml.SequenceNode) -> dict:
    [pairs] = loader.construct_sequence(node, deep=True)
    return dict(pairs)


_ZooConfigLoader.add_constructor("tag:yaml.org,2002:python/object/apply:collections.OrderedDict", _ordered_dict)


@dataclass
class ZooRuns:
    """The finished ``sb3-paramact zoo train`` processes (by algo) and the folder they wrote in."""

    root: Path
    results: dict[str, subprocess.CompletedProcess[str]]


def _explain(result: subprocess.CompletedProcess[str]) -> str:
    return f"exit code {result.returncode}\n--- stdout\n{result.stdout[-3000:]}\n--- stderr\n{result.stderr[-3000:]}"


def _conf_file(algo: str, cwd: Path) -> str:
    args = [sys.executable, "-m", "sb3_paramact.cli", "hyperparams", algo]
    result = subprocess.run(args, cwd=cwd, env=ENV, capture_output=True, text=True, timeout=TIMEOUT, check=False)
    assert result.returncode == 0, _explain(result)
    return result.stdout.strip()


def _tiny_callback(algo: str) -> str:
    [entry] = load_hyperparams(algo, ENV_ID)["callback"]
    return repr([{CALLBACK: {**entry[CALLBACK], "log_freq": 100, "figure_freq": 300}}])


@pytest.fixture(scope="module")
def zoo_runs(tmp_path_factory: pytest.TempPathFactory) -> ZooRuns:
    root = tmp_path_factory.mktemp("caps_zoo")
    processes = {}
    for algo, (command, policy, override) in RUNS.items():
        params = [
            *("learning_starts:50", "buffer_size:1000", "batch_size:64", 'policy_kwargs:"dict(net_arch=[8])"'),
            *(f"callback:{_tiny_callback(algo)}", f"policy:'{policy}'", override),
        ]
        # sb3-paramact zoo train --algo caps_ddpg --env Pendulum-v1 --conf-file "$(sb3-paramact hyperparams caps_ddpg)"
        args = [
            *(*command, "--algo", algo, "--env", ENV_ID, "--conf-file", _conf_file(algo, root)),
            *("-f", str(root / "logs"), "-tb", str(root / "tb"), "-n", "300", "--seed", "0"),
            *("--eval-freq", "150", "--eval-episodes", "2", "-params", *params),
        ]
        processes[algo] = subprocess.Popen(
            args, cwd=root, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
    results = {}
    for algo, process in processes.items():
        try:
            stdout, stderr = process.communicate(timeout=TIMEOUT)
        except subprocess.TimeoutExpired:
            process.kill()
            stdout, stderr = process.communicate()
        results[algo] = subprocess.CompletedProcess(process.args, process.returncode, stdout, stderr)
    return ZooRuns(root, results)


@pytest.mark.parametrize("algo", sorted(RUNS))
def test_zoo_train_saves_the_caps_model(zoo_runs: ZooRuns, algo: str) -> None:
    result = zoo_runs.results[algo]
    assert result.returncode == 0, _explain(result)
    run_folder = zoo_runs.root / "logs" / algo / f"{ENV_ID}_1"
    model = CAPS_ALGOS[algo].load(run_folder / f"{ENV_ID}.zip", device="cpu")
    assert type(model) is CAPS_ALGOS[algo] and model.num_timesteps == 300
    _, policy, override = RUNS[algo]
    assert type(model.policy).__name__ == {"MlpPolicy": "TD3Policy"}.get(policy, policy)
    name, value = override.split(":")
    expected = {**CAPS_DEFAULTS, name: float(value)}  # the YAML's values, with the -params override
    assert {key: getattr(model, key) for key in CAPS_DEFAULTS} == expected
    saved = yaml.load((run_folder / ENV_ID / "config.yml").read_text(), Loader=_ZooConfigLoader)
    assert {key: saved[key] for key in CAPS_DEFAULTS} == expected

    [log_dir] = (zoo_runs.root / "tb" / ENV_ID).glob(f"{type(model).__name__}_*")
    accumulator = EventAccumulator(str(log_dir), size_guidance={"scalars": 0})
    accumulator.Reload()
    assert {"train/caps_temporal", "train/caps_spatial", "paramact/smoothness/caps_sm"} <= set(
        accumulator.Tags()["scalars"]
    )


def test_zoo_enjoy_plays_the_caps_model(zoo_runs: ZooRuns) -> None:
    trained = zoo_runs.results["caps_ddpg"]
    assert trained.returncode == 0, _explain(trained)
    # sb3-paramact zoo enjoy --algo caps_ddpg --env Pendulum-v1 -f logs --no-render
    args = [sys.executable, "-m", "sb3_paramact.cli", "zoo", "enjoy", "--algo", "caps_ddpg", "--env", ENV_ID]
    args += ["-f", str(zoo_runs.root / "logs"), "--no-render", "-n", "210"]
    result = subprocess.run(args, env=ENV, capture_output=True, text=True, timeout=TIMEOUT, check=False)
    assert result.returncode == 0, _explain(result)
    assert "Episode Reward:" in result.stdout


def test_plain_rl_zoo_refuses_the_caps_algos(tmp_path: Path) -> None:
    """Why ``sb3-paramact zoo`` exists: if this starts to pass the import hook alone, the wrapper can go."""
    args = [
        sys.executable,
        "-m",
        "rl_zoo3.train",
        "--algo",
        "caps_td3",
        "--env",
        ENV_ID,
        "--gym-packages",
        "sb3_paramact",
    ]
    result = subprocess.run(args, cwd=tmp_path, env=ENV, capture_output=True, text=True, timeout=TIMEOUT, check=False)
    assert result.returncode == 2 and "invalid choice: 'caps_td3'" in result.stderr, _explain(result)


def test_zoo_command_usage(capsys: pytest.CaptureFixture[str]) -> None:
    assert zoo_main(["--help"]) == 0
    assert "sb3-paramact zoo {train,enjoy}" in capsys.readouterr().out
    assert zoo_main(["plots"]) == 2
    assert "['caps_ddpg', 'caps_sac', 'caps_td3', 'caps_tqc'] added to --algo" in capsys.readouterr().err
