"""What one ``adapt`` experiment is: a frozen, typed configuration, resolved once from the command line.

``config.json`` and every record hold its :meth:`AdaptConfig.to_dict`; :meth:`AdaptConfig.from_dict` rebuilds it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

#: The fine-tuning arms; ``no_adaptation`` comes from the ``baseline`` cell.
FINE_TUNING_ARMS: tuple[str, ...] = ("head_only", "full")
#: Control arm -> the fine-tuning arm whose recipe it runs on the unchanged actuator.
CONTROL_ARMS: dict[str, str] = {"control_head_only": "head_only", "control_full": "full"}
#: The fields a configuration may lack, with the value that lacking them means.
OPTIONAL_DEFAULTS: dict[str, Any] = {
    "grid_models": None,
    "adapt_learning_rate": None,
    "critic_warmup": 0,
    "control": False,
    "fresh_test_episodes": False,
}


@dataclass(frozen=True)
class AdaptConfig:
    """An ``adapt`` experiment, as :func:`~sb3_paramact.experiments.adapt.config.resolve_config` resolves it.

    :param algo: A registry algorithm
    :param env: The gymnasium env id
    :param variants: The head variants adapted
    :param seeds: The seeds adapted, one model per variant and seed
    :param models: Variant -> a ``--model`` file (resolved path)
    :param settings: Variant -> its pre-training settings (rl-zoo3 style, budget in ``n_timesteps``); empty
        when every model is given
    :param response: The actuator change, as :class:`~sb3_paramact.common.wrappers.ActuatorResponseWrapper`
        arguments
    :param adapt_steps: Environment steps of adaptation
    :param eval_every: Adaptation steps between two evaluations
    :param eval_steps: The adaptation steps at which the models are evaluated
    :param adapt_learning_starts: Steps collected before fine-tuning updates begin
    :param eval_episodes: Episodes per evaluation
    :param eval_seeds: Their reset seeds
    :param max_steps: Cap on each evaluation episode
    :param preset: The preset's name
    :param grid_models: Variant -> seed -> ``{"file", "sha256"}`` of ``--models-from``'s model, relative to that
        folder (None without ``--models-from``; an older layout names them by absolute path)
    :param adapt_learning_rate: Learning rate of every optimizer while adapting; None: the model's own
    :param critic_warmup: First adaptation steps in which the actor is held and only the critic learns
    :param control: Whether the control arms run: each fine-tuning arm's recipe on the unchanged actuator
    :param fresh_test_episodes: Whether ``eval_seeds`` are ``adapt``'s own episodes
        (:data:`~sb3_paramact.experiments.common.seeds.ADAPT_TEST_SEED_BASE`), not ``compare``'s test episodes

    The last four left at their defaults are left out of :meth:`to_dict`, so that a configuration from before
    them reads, and reports, as it did.
    """

    algo: str
    env: str
    variants: tuple[str, ...]
    seeds: tuple[int, ...]
    models: Mapping[str, str]
    settings: Mapping[str, dict[str, Any]]
    response: Mapping[str, Any]
    adapt_steps: int
    eval_every: int
    eval_steps: tuple[int, ...]
    adapt_learning_starts: int
    eval_episodes: int
    eval_seeds: tuple[int, ...]
    max_steps: int
    preset: str
    grid_models: Mapping[str, Mapping[str, Any]] | None = None
    adapt_learning_rate: float | None = None
    critic_warmup: int = 0
    control: bool = False
    fresh_test_episodes: bool = False

    @property
    def designed(self) -> bool:
        """Whether any of the fine-tuning recipe, the control arms or the fresh test episodes is asked for: the
        report then gives the paired analysis and the declared contrast's verdict."""
        return any(
            getattr(self, name) != default for name, default in OPTIONAL_DEFAULTS.items() if name != "grid_models"
        )

    @property
    def cell_arms(self) -> tuple[str, ...]:
        """The cells of each variant and seed: ``baseline``, the fine-tuning arms, then the control arms if any."""
        return ("baseline", *FINE_TUNING_ARMS, *(CONTROL_ARMS if self.control else ()))

    def to_dict(self) -> dict[str, Any]:
        """The JSON form of ``config.json`` and the records (lists for sequences; no optional field at its default)."""
        data: dict[str, Any] = {}
        for item in fields(self):
            value = getattr(self, item.name)
            if item.name in OPTIONAL_DEFAULTS and value == OPTIONAL_DEFAULTS[item.name]:
                continue
            data[item.name] = list(value) if isinstance(value, tuple) else value
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> AdaptConfig:
        """The configuration a ``config.json`` or a record's ``config`` describes.

        :raises ValueError: naming the keys that are missing or unknown
        """
        names = {item.name for item in fields(cls)}
        missing = sorted(names - set(data) - set(OPTIONAL_DEFAULTS))
        unknown = sorted(set(data) - names)
        if missing or unknown:
            raise ValueError(f"an adapt configuration lacks {missing} or has unknown keys {unknown}")
        sequences = ("variants", "seeds", "eval_steps", "eval_seeds")
        given: dict[str, Any] = {key: tuple(value) if key in sequences else value for key, value in data.items()}
        return cls(**given)

    def pretraining(self, variant: str | None = None) -> dict[str, Any]:
        """The pre-training settings of ``variant``, else of the first variant (for env settings; empty if none)."""
        if variant is not None and variant in self.settings:
            return self.settings[variant]
        return next(iter(self.settings.values()), {})

    def given_model(self, variant: str, seed: int, models_from: Path | None = None) -> str | None:
        """The model file given for ``variant`` and ``seed`` (``--models-from``, else ``--model``); None: train one.

        :param models_from: The ``--models-from`` folder, which :attr:`grid_models` names its models in
        """
        entry = (self.grid_models or {}).get(variant, {}).get(str(seed))
        if isinstance(entry, dict):
            if models_from is None:
                raise ValueError("a configuration with --models-from's models needs its --models-from folder")
            return str(Path(models_from) / entry["file"])
        return entry or self.models.get(variant)
