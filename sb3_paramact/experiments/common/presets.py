"""The one preset type of ``compare`` and ``adapt``: named settings, each replaceable on the command line."""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Any


@dataclass(frozen=True)
class Preset:
    """Named settings of an experiment; a field left ``None`` takes the command's default.

    Shared by both commands:

    :param description: One line for ``--help`` and the report
    :param envs: Environments (keys of the hyperparameter registry); ``adapt`` takes the first
    :param algo: A key of :data:`sb3_paramact.zoo.settings.ALGO_CLASSES`
    :param seeds: Training seeds, one model per variant and seed
    :param n_timesteps: Training budget; None takes the registry's budget of each env
    :param eval_episodes: Episodes per evaluation during training (compare) or adaptation (adapt)
    :param max_steps: Cap on each evaluation and test episode; None: 500 in ``compare`` (the project's
        test protocol, modelled on the paper's), the env's time limit in ``adapt`` (1000 for an env without one)
    :param train_episode_steps: Cap on each *training* episode, a time limit (SB3 bootstraps through the
        cut, it is not a terminal state); None: the env's own limit. The paper trains with 200-step episodes.
    :param train_episode_cut: How that cut ends a training episode (``compare``): ``"time-limit"`` (SB3
        bootstraps through it) or ``"terminal"`` (``done=True`` at the cut, as a 2020 DDPG loop most likely did)
    :param engine: What trains the runs (``compare``): ``"sb3"``, SB3's ``learn`` one seed at a time, or
        ``"stacked"``, the seeds of each cell together (:mod:`sb3_paramact.stacked`)
    :param overrides: Registry settings replaced for every env (e.g. a smaller network)
    :param env_overrides: Env id -> registry settings replaced for that env only (over ``overrides``),
        e.g. a per-task budget ``{"n_timesteps": 200_000}``

    Read by ``compare`` only:

    :param trials: Test trials of each run's best checkpoint
    :param episodes: Episodes per test trial
    :param eval_freq: Environment steps between two checkpoint evaluations; None: a twentieth of the budget
        (21 checkpoints with the untrained one at step 0)
    :param conf_entries: ``(env id, policy name)`` -> the entry of a ``--conf-file`` (rl-zoo3's format, e.g.
        written by ``sb3-paramact tuned``) that replaces the registry's entry for the variants of that policy
        (not the CAPS ones, whose entries hold the CAPS settings); of :attr:`overrides` and
        :attr:`env_overrides`, only ``n_timesteps`` (a budget) applies over such an entry, ``--set`` does

    Read by ``adapt`` only:

    :param adapt_steps: Environment steps of adaptation
    :param eval_every: Adaptation steps between two evaluations
    :param adapt_learning_starts: Steps collected before fine-tuning updates begin
    """

    description: str
    envs: tuple[str, ...] = ("Pendulum-v1",)
    algo: str = "ddpg"
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    n_timesteps: int | None = None
    eval_episodes: int = 5
    max_steps: int | None = 500
    train_episode_steps: int | None = None
    engine: str = "sb3"
    train_episode_cut: str = "time-limit"
    overrides: dict[str, Any] = field(default_factory=dict)
    env_overrides: dict[str, dict[str, Any]] = field(default_factory=dict)
    trials: int = 20
    episodes: int = 10
    eval_freq: int | None = None
    conf_entries: dict[tuple[str, str], dict[str, Any]] = field(default_factory=dict)
    adapt_steps: int = 5000
    eval_every: int = 1000
    adapt_learning_starts: int = 500

    def overrides_for(self, env_id: str, overrides: dict[str, Any]) -> dict[str, Any]:
        """The settings ``env_id`` runs with over the registry's: the preset's, its own, then ``overrides``."""
        return {**self.overrides, **self.env_overrides.get(env_id, {}), **overrides}

    def with_changes(self, **changes: Any) -> Preset:
        """A copy with the given fields replaced; ``None`` values leave a field as it is.

        :raises ValueError: naming an unknown field
        """
        names = {f.name for f in fields(self)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise ValueError(f"unknown preset fields {unknown}; known: {sorted(names)}")
        return replace(self, **{key: value for key, value in changes.items() if value is not None})

    def changed_by(self, args: Any, names: tuple[str, ...]) -> Preset:
        """A copy with the fields ``names`` taken from the parsed options ``args`` where given (not ``None``).

        Sequences (``--envs``) become tuples, as the preset keeps them.
        """
        changes = {name: getattr(args, name) for name in names}
        return self.with_changes(**{k: tuple(v) if isinstance(v, list) else v for k, v in changes.items()})
