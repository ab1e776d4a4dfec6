"""What one ``adapt`` experiment is: a frozen, typed configuration, resolved once from the command line.

``config.json`` and every record hold its :meth:`AdaptConfig.to_dict`; :meth:`AdaptConfig.from_dict` rebuilds it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any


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

    def to_dict(self) -> dict[str, Any]:
        """The JSON form of ``config.json`` and the records (lists for the sequences; no ``grid_models`` when None)."""
        data: dict[str, Any] = {}
        for item in fields(self):
            value = getattr(self, item.name)
            if item.name == "grid_models" and value is None:
                continue
            data[item.name] = list(value) if isinstance(value, tuple) else value
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> AdaptConfig:
        """The configuration a ``config.json`` or a record's ``config`` describes.

        :raises ValueError: naming the keys that are missing or unknown
        """
        names = {item.name for item in fields(cls)}
        missing = sorted(names - set(data) - {"grid_models"})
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
