"""The settings of a model that a stacked group shares: every constructor setting but the per-seed ones.

The stacked update is one program for all seeds, and it reads its settings from the group's first model. So the
group's models must agree on every setting they were built with: the algorithm's constructor arguments (read back
from the model) and the policy's (:meth:`~stable_baselines3.common.policies.BaseModel._get_constructor_parameters`,
the settings SB3 saves with a model). The list is derived from the classes, not written out, so that a setting
added to SB3 or to a head is compared too.
"""

from __future__ import annotations

import inspect
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.noise import ActionNoise

#: Constructor arguments that differ between the seeds of a group by design, or that only name where a model logs.
PER_SEED: frozenset[str] = frozenset(
    {"self", "policy", "env", "seed", "tensorboard_log", "verbose", "device", "_init_setup_model", "stats_window_size"}
)

#: The progress values (1 at the start of training, 0 at its end) at which a schedule's values are compared.
SCHEDULE_POINTS: tuple[float, ...] = (1.0, 0.75, 0.5, 0.25, 0.0)

#: Parts of an action noise that are its state, not its settings (Ornstein-Uhlenbeck's last value).
_NOISE_STATE: frozenset[str] = frozenset({"noise_prev"})


def _algorithm_arguments(model: BaseAlgorithm) -> list[str]:
    """The constructor arguments of ``model``'s class and its SB3 bases, in the order they are declared."""
    names: list[str] = []
    for klass in type(model).__mro__:
        if isinstance(klass, type) and issubclass(klass, BaseAlgorithm):
            names += [name for name in inspect.signature(klass.__init__).parameters if name not in names]
    return [name for name in names if name not in PER_SEED and hasattr(model, name)]


def comparable(value: Any, depth: int = 0) -> Any:
    """``value`` as plain values that ``==`` compares by content: classes by name, schedules by their values,
    arrays and tensors by their numbers, an action noise by its class and parameters."""
    if depth > 4:
        return repr(value)
    if value is None or isinstance(value, bool | int | float | str | spaces.Space):
        return value
    if isinstance(value, type):
        return f"{value.__module__}.{value.__qualname__}"
    if isinstance(value, np.ndarray | th.Tensor | np.generic):
        array = np.asarray(value.detach().cpu() if isinstance(value, th.Tensor) else value)
        return ("array", str(array.dtype), array.shape, array.tolist())
    if isinstance(value, dict):
        return {str(key): comparable(item, depth + 1) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return tuple(comparable(item, depth + 1) for item in value)
    if isinstance(value, ActionNoise):
        own = {key: item for key, item in vars(value).items() if key not in _NOISE_STATE}
        return (type(value).__qualname__, comparable(own, depth + 1))
    if callable(value):
        try:
            return ("schedule", tuple(float(value(p)) for p in SCHEDULE_POINTS))
        except Exception:  # not a schedule (a function of other arguments): compared by name
            return getattr(value, "__qualname__", repr(value))
    if hasattr(value, "__dict__"):
        return (type(value).__qualname__, comparable(vars(value), depth + 1))
    return repr(value)


def shared_settings(model: BaseAlgorithm) -> dict[str, Any]:
    """Every setting of ``model`` that a stacked group shares, by name, as :func:`comparable` values."""
    settings = {"algorithm": comparable(type(model)), "policy": comparable(type(model.policy))}
    settings.update({name: comparable(getattr(model, name)) for name in _algorithm_arguments(model)})
    policy_arguments = model.policy._get_constructor_parameters()
    settings.update({f"policy.{name}": comparable(value) for name, value in policy_arguments.items()})
    settings["n_envs"] = model.n_envs
    return settings


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def check_alike(models: Sequence[BaseAlgorithm], labels: Sequence[str] | None = None) -> None:
    """Refuse models whose shared settings differ, naming the first differing setting and the two models.

    :param models: The models of one group
    :param labels: A name for each model in the message (default: ``models[i]``)
    :raises ValueError: ``<setting> differs between <label 0> and <label i>``
    """
    names = list(labels) if labels is not None else [f"models[{i}]" for i in range(len(models))]
    if len(names) != len(models):
        raise ValueError(f"labels names {len(names)} models, models holds {len(models)}")
    first = shared_settings(models[0])
    for i in range(1, len(models)):
        other = shared_settings(models[i])
        for name in sorted(first.keys() | other.keys()):
            if first.get(name) != other.get(name):
                raise ValueError(
                    f"{name} differs between {names[0]} ({_short(first.get(name))}) and {names[i]} "
                    f"({_short(other.get(name))}): a stacked group trains every model with {names[0]}'s settings, "
                    "so they must be built alike"
                )
