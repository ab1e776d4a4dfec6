"""Scheduled lock/unlock training: which parameters move in each phase, also after a save and a fresh load."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import pytest
import torch as th
from sb3_contrib import CrossQ
from stable_baselines3 import DDPG, SAC, TD3
from stable_baselines3.common.callbacks import BaseCallback
from torch import nn

import sb3_paramact
from sb3_paramact.heads.freezing import frozen_part, head_parameters, trunk_parameters
from sb3_paramact.heads.schedule import LockUnlockSchedule

#: Every family: TD3/DDPG, SAC's stochastic head, and CrossQ (whose trunk has normalisation layers).
MODEL_LIST = [TD3, DDPG, SAC, CrossQ]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}


def make_model(algo: type[TD3], policy: str = "ParamTanhPolicy") -> TD3:
    return algo(
        policy, "Pendulum-v1", policy_kwargs={"net_arch": [8]}, learning_starts=20, batch_size=16, seed=0, device="cpu"
    )


def snapshot(parameters: list[nn.Parameter]) -> list[th.Tensor]:
    return [p.detach().clone() for p in parameters]


def moved(before: list[th.Tensor], parameters: list[nn.Parameter]) -> bool:
    return any(not th.equal(b, p) for b, p in zip(before, parameters, strict=True))


class Snapshots(BaseCallback):
    """Copies of the actor's trunk, head and critic at given ``num_timesteps`` (before that step's training)."""

    def __init__(self, at: set[int]) -> None:
        super().__init__()
        self.at = at
        self.taken: dict[int, dict[str, list[th.Tensor]]] = {}

    def _on_step(self) -> bool:
        if self.num_timesteps in self.at:
            self.taken[self.num_timesteps] = parts(self.model)  # type: ignore[arg-type]
        return True


def parts(model: TD3) -> dict[str, list[th.Tensor]]:
    return {
        "trunk": snapshot(trunk_parameters(model.actor)),
        "head": snapshot(head_parameters(model.actor)),
        "critic": snapshot(list(model.critic.parameters())),
    }


def what_moved(before: dict[str, list[th.Tensor]], model: TD3) -> dict[str, bool]:
    now = {
        "trunk": trunk_parameters(model.actor),
        "head": head_parameters(model.actor),
        "critic": list(model.critic.parameters()),
    }
    return {name: moved(before[name], now[name]) for name in now}


@pytest.mark.parametrize("start_with", ["trunk", "head"])
def test_trained_part_follows_the_schedule(start_with: Any) -> None:
    schedule = LockUnlockSchedule(trunk_steps=3, head_steps=2, start_with=start_with)
    parts_by_step = [schedule.trained_part(n) for n in range(0, 12)]
    if start_with == "trunk":
        expected = ["trunk"] + ["trunk"] * 3 + ["head"] * 2 + ["trunk"] * 3 + ["head"] * 2 + ["trunk"]
    else:
        expected = ["head"] + ["head"] * 2 + ["trunk"] * 3 + ["head"] * 2 + ["trunk"] * 3 + ["head"]
    assert parts_by_step == expected


@pytest.mark.parametrize("algo", MODEL_LIST)
@pytest.mark.parametrize("policy", ["ParamTanhPolicy", "ClassicTanhPolicy"])
def test_each_phase_trains_its_part_and_the_critic(algo: type[TD3], policy: str) -> None:
    model = make_model(algo, policy)
    start = parts(model)
    snapshots = Snapshots(at={61, 101})
    model.learn(140, callback=[LockUnlockSchedule(trunk_steps=60, head_steps=40), snapshots])
    phases = [
        (start, snapshots.taken[61]),  # env steps 1..60: the trunk trains
        (snapshots.taken[61], snapshots.taken[101]),  # 61..100: the head trains
        (snapshots.taken[101], parts(model)),  # 101..140: the trunk again
    ]
    results = []
    for before, after in phases:
        results.append({name: moved(before[name], after[name]) for name in before})  # type: ignore[arg-type]
    assert results == [
        {"trunk": True, "head": False, "critic": True},
        {"trunk": False, "head": True, "critic": True},
        {"trunk": True, "head": False, "critic": True},
    ]
    assert frozen_part(model) == "head"


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="trunk_steps must be a positive integer"):
        LockUnlockSchedule(trunk_steps=0, head_steps=10)
    with pytest.raises(ValueError, match="head_steps must be a positive integer"):
        LockUnlockSchedule(trunk_steps=10, head_steps=2.5)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"start_with must be one of \('trunk', 'head'\)"):
        LockUnlockSchedule(trunk_steps=10, head_steps=10, start_with="critic")  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="action head"):
        make_model(TD3, "MlpPolicy").learn(10, callback=LockUnlockSchedule(5, 5))


RESUME = textwrap.dedent(
    """
    import json, sys
    import gymnasium as gym
    import torch as th
    from sb3_contrib import CrossQ
    from stable_baselines3 import DDPG, SAC, TD3
    import sb3_paramact
    from sb3_paramact.heads.freezing import frozen_part, head_parameters, trunk_parameters
    from sb3_paramact.common.safe_load import safe_load
    from sb3_paramact.heads.schedule import LockUnlockSchedule

    algo = {"TD3": TD3, "DDPG": DDPG, "SAC": SAC, "CrossQ": CrossQ}[sys.argv[2]]
    if sys.argv[3] == "safe":
        model = safe_load(sys.argv[1], algo, "Pendulum-v1", device="cpu", seed=1)
    else:
        model = algo.load(sys.argv[1], env=gym.make("Pendulum-v1"), device="cpu", seed=1)
    report = {"loaded_at": model.num_timesteps, "frozen_after_load": frozen_part(model)}
    schedule = LockUnlockSchedule(trunk_steps=50, head_steps=50)
    for steps in (25, 15):  # env steps 76..100 (the rest of the head phase), then 101..115 (the trunk phase)
        trunk = [p.detach().clone() for p in trunk_parameters(model.actor)]
        head = [p.detach().clone() for p in head_parameters(model.actor)]
        model.learn(steps, reset_num_timesteps=False, callback=schedule)
        report[str(model.num_timesteps)] = {
            "trunk": any(not th.equal(b, p) for b, p in zip(trunk, trunk_parameters(model.actor))),
            "head": any(not th.equal(b, p) for b, p in zip(head, head_parameters(model.actor))),
            "frozen": frozen_part(model),
        }
    print(json.dumps(report))
    """
)


@pytest.mark.parametrize("algo", MODEL_LIST)
@pytest.mark.parametrize("loader", ["sb3", "safe"])
def test_a_model_saved_mid_phase_resumes_in_that_phase_in_a_fresh_process(
    algo: type[TD3], loader: str, tmp_path: Path
) -> None:
    model = make_model(algo)
    model.learn(75, callback=LockUnlockSchedule(trunk_steps=50, head_steps=50))
    assert frozen_part(model) == "trunk"  # env steps 51..100 train the head
    model.save(tmp_path / "mid_phase.zip")
    script = tmp_path / "resume.py"
    script.write_text(RESUME)
    args = [sys.executable, str(script), str(tmp_path / "mid_phase.zip"), algo.__name__, loader]
    result = subprocess.run(args, capture_output=True, text=True, env=ENV, timeout=240, check=False)
    assert result.returncode == 0, result.stderr[-3000:]
    report = json.loads(result.stdout.strip().splitlines()[-1])
    assert report == {
        "loaded_at": 75,
        "frozen_after_load": None,  # the file does not hold the flags; the schedule sets them again
        "100": {"trunk": False, "head": True, "frozen": "trunk"},
        "115": {"trunk": True, "head": False, "frozen": "head"},
    }


ZOO_CONF = """\
Pendulum-v1:
  n_timesteps: 300
  policy: 'ParamTanhPolicy'
  policy_kwargs: "dict(net_arch=[8])"
  learning_starts: 50
  buffer_size: 1000
  batch_size: 32
  callback:
    - sb3_paramact.schedule.LockUnlockSchedule:
        trunk_steps: 100
        head_steps: 100
        verbose: 1
"""


def test_rl_zoo3_runs_the_schedule_from_a_yaml_callback_entry(tmp_path: Path) -> None:
    (tmp_path / "lockstep.yml").write_text(ZOO_CONF)
    # python -m rl_zoo3.train --algo td3 --env Pendulum-v1 --conf-file lockstep.yml --gym-packages sb3_paramact
    args = [
        *(sys.executable, "-m", "rl_zoo3.train", "--algo", "td3", "--env", "Pendulum-v1"),
        *("--conf-file", "lockstep.yml", "--gym-packages", "sb3_paramact", "-f", "logs", "--seed", "0"),
        *("--eval-freq", "-1"),
    ]
    result = subprocess.run(args, cwd=tmp_path, capture_output=True, text=True, env=ENV, timeout=240, check=False)
    assert result.returncode == 0, result.stderr[-3000:]
    switches = [line for line in result.stdout.splitlines() if line.startswith("LockUnlockSchedule:")]
    assert switches == [
        "LockUnlockSchedule: from env step 1: training the trunk, the head frozen",
        "LockUnlockSchedule: from env step 101: training the head, the trunk frozen",
        "LockUnlockSchedule: from env step 201: training the trunk, the head frozen",
    ]
    model = TD3.load(tmp_path / "logs" / "td3" / "Pendulum-v1_1" / "Pendulum-v1.zip", device="cpu")
    assert model.num_timesteps == 300 and isinstance(model.actor, sb3_paramact.ParamTanhActor)
