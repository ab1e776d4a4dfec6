"""What one run of the comparison grid is: a frozen, hashable description, and its seeds."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from typing import Any

from sb3_paramact.experiments.common.seeds import EVAL_SEED_BASE, TEST_SEED_BASE

#: What trains a grid's runs: SB3's ``learn`` (one seed per process), or the stacked engine (a cell's seeds together).
ENGINES: tuple[str, ...] = ("sb3", "stacked")

#: How a training episode cut (``train_episode_steps``) ends: a time limit (SB3 bootstraps through it) or a
#: terminal state (as a loop that sets ``done=True`` at the cut does).
EPISODE_CUTS: tuple[str, ...] = ("time-limit", "terminal")

#: The largest seed: SB3's ``set_random_seed`` seeds numpy's legacy generator, which takes ``0 .. 2**32 - 1``.
MAX_SEED = 2**32 - 1


@dataclass(frozen=True)
class RunSpec:
    """One training run and its test protocol.

    :param env_id: Gymnasium id
    :param algo: ``"ddpg"`` or ``"td3"``
    :param variant: ``"param"`` or ``"classic"``
    :param seed: Training seed
    :param settings: The run's settings, rl-zoo3 style, as
        :func:`~sb3_paramact.experiments.common.run_settings.resolve_settings` gives them; the training budget
        is their ``n_timesteps``
    :param eval_freq: Environment steps between two checkpoint evaluations
    :param eval_episodes: Episodes per checkpoint evaluation
    :param trials: Test trials of the best checkpoint
    :param episodes: Episodes per test trial
    :param max_steps: Cap on every evaluation and test episode's length
    :param train_episode_steps: Cap on every training episode's length (a time limit), or None for the env's
        own; unset, it is left out of :meth:`to_dict`, so the runs made before it existed keep their ids
    :param train_episode_cut: How that cut ends an episode (:data:`EPISODE_CUTS`); ``"time-limit"`` is left out
        of :meth:`to_dict`, so the runs made before it existed keep their ids
    :param engine: What trains it (:data:`ENGINES`): ``"sb3"`` (SB3's ``learn``, one seed per process) or
        ``"stacked"`` (the seeds of a cell together, :mod:`sb3_paramact.stacked`); ``"sb3"`` is left out of
        :meth:`to_dict`, so the runs made before the engines existed keep their ids
    :param name: The name a claims file gives the variant (its ``variant`` is then the base's): how the report
        names the run; not part of the run's id or record, so two names for the same settings share a run
    """

    env_id: str
    algo: str
    variant: str
    seed: int
    settings: dict[str, Any] = field(hash=False, compare=True)
    eval_freq: int
    eval_episodes: int
    trials: int
    episodes: int
    max_steps: int
    train_episode_steps: int | None = None
    engine: str = "sb3"
    train_episode_cut: str = "time-limit"
    name: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        budget = self.settings.get("n_timesteps")
        if not isinstance(budget, int) or isinstance(budget, bool) or budget <= 0:
            raise ValueError(f"settings['n_timesteps'] (the training budget) must be a positive int, got {budget!r}")

    @property
    def n_timesteps(self) -> int:
        """The training budget: the settings' ``n_timesteps``."""
        return int(self.settings["n_timesteps"])

    def to_dict(self) -> dict[str, Any]:
        """The record's form (what run ids hash): the fields, and the budget beside the settings, as 0.2.0 wrote it."""
        data: dict[str, Any] = {}
        for key, value in asdict(self).items():
            data[key] = value
            if key == "settings":
                data["n_timesteps"] = self.n_timesteps
        if data["train_episode_steps"] is None:
            del data["train_episode_steps"]
        if data["engine"] == "sb3":
            del data["engine"]
        if data["train_episode_cut"] == "time-limit":
            del data["train_episode_cut"]
        del data["name"]
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RunSpec:
        """The run a record's ``config`` (:meth:`to_dict`) describes.

        :raises ValueError: if its budget beside the settings differs from theirs
        """
        data = dict(data)
        budget = data.pop("n_timesteps", None)
        if budget is not None and budget != data["settings"].get("n_timesteps"):
            raise ValueError(
                f"n_timesteps={budget!r} differs from the settings' n_timesteps={data['settings'].get('n_timesteps')!r}"
            )
        return cls(**data)

    @property
    def reported_as(self) -> str:
        """The variant's name in the report: the claims file's name, else the built-in variant's."""
        return self.name or self.variant

    @property
    def cell(self) -> str:
        """Everything but the seed: the runs of one cell differ only in their seeds (a stacked engine's group)."""
        data = self.to_dict()
        del data["seed"]
        return json.dumps(data, sort_keys=True, default=str)

    @property
    def config_hash(self) -> str:
        """A short hash of every field: a changed setting makes a new run, an unchanged one is reused."""
        text = json.dumps(self.to_dict(), sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:10]

    @property
    def run_id(self) -> str:
        return f"{self.env_id}__{self.algo}__{self.variant}__seed{self.seed}__{self.config_hash}"

    @property
    def total_steps(self) -> int:
        return self.n_timesteps

    @property
    def eval_seeds(self) -> list[int]:
        return [EVAL_SEED_BASE + i for i in range(self.eval_episodes)]

    def test_seed(self, trial: int, episode: int) -> int:
        """The reset seed of test episode ``episode`` of trial ``trial``: the same for every run."""
        return TEST_SEED_BASE + trial * self.episodes + episode

    @property
    def test_seeds(self) -> list[int]:
        return [self.test_seed(t, e) for t in range(self.trials) for e in range(self.episodes)]
