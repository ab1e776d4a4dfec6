"""``--train-episode-cut terminal``: training episodes cut at ``--train-episode-steps`` end as terminal states."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from sb3_paramact.common.wrappers import TerminalCut
from sb3_paramact.experiments.compare.command import build_parser, grid_from_args, main
from sb3_paramact.experiments.compare.worker import training_env
from sb3_paramact.zoo.building import build_model

TINY = ["--preset", "quick", "--seeds", "0,", "--variants", "param", "--n-timesteps", "200", "--set",
        "learning_starts=100"]  # fmt: skip


def _specs(*options: str) -> list:
    return grid_from_args(build_parser().parse_args([*TINY, *options]))[1]


def test_the_wrapper_ends_the_episode_as_terminal_at_the_cut() -> None:
    env = TerminalCut(gym.make("Pendulum-v1", max_episode_steps=5), 5)
    env.reset(seed=0)
    ends = [env.step(env.action_space.sample())[2:4] for _ in range(5)]
    assert ends == [(False, False)] * 4 + [(True, False)]
    env.reset(seed=1)  # the count starts again
    assert env.step(env.action_space.sample())[2:4] == (False, False)
    with pytest.raises(ValueError, match="steps must be an integer >= 1, got 0"):
        TerminalCut(env, 0)


@pytest.mark.parametrize("cut, timeout", [("time-limit", 1.0), ("terminal", 0.0)])
def test_the_replay_buffer_bootstraps_through_a_time_limit_and_not_through_a_terminal_cut(
    cut: str, timeout: float
) -> None:
    """Collected through the run's own training env: both ways end the episode (done); only the time limit is
    marked as a timeout, through which SB3 bootstraps."""
    (spec,) = _specs("--train-episode-steps", "5", "--train-episode-cut", cut)
    model = build_model(spec.algo, training_env(spec), spec.settings, seed=0)
    model.learn(12)
    dones, timeouts = model.replay_buffer.dones[:12, 0], model.replay_buffer.timeouts[:12, 0]
    assert np.flatnonzero(dones).tolist() == [4, 9]
    assert timeouts[[4, 9]].tolist() == [timeout, timeout] and not timeouts[np.flatnonzero(dones == 0)].any()


def test_the_cut_way_is_part_of_a_run_s_identity_and_the_default_keeps_old_ids() -> None:
    (plain,) = _specs("--train-episode-steps", "5")
    (limit,) = _specs("--train-episode-steps", "5", "--train-episode-cut", "time-limit")
    (terminal,) = _specs("--train-episode-steps", "5", "--train-episode-cut", "terminal")
    assert "train_episode_cut" not in plain.to_dict() and plain.run_id == limit.run_id
    assert terminal.to_dict()["train_episode_cut"] == "terminal" and terminal.run_id != plain.run_id


def test_a_terminal_cut_without_its_length_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        main([*TINY, "--train-episode-cut", "terminal", "--out", str(tmp_path / "out")])
    assert stop.value.code == 2 and not (tmp_path / "out").exists()
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert "--train-episode-cut terminal needs --train-episode-steps" in line
