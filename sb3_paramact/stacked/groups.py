"""The stacked update of each algorithm the engine trains, the one list of them, and the checks built on it.

:data:`GROUPS` names each algorithm's group (:class:`~sb3_paramact.stacked.update.StackedTD3` for TD3 and DDPG,
:class:`~sb3_paramact.stacked.sac_update.StackedSAC` for SAC, :class:`~sb3_paramact.stacked.tqc_update.StackedTQC`
and :class:`~sb3_paramact.stacked.crossq_update.StackedCrossQ` for sb3-contrib's TQC and CrossQ when it is
installed); the engine picks a model's group by its class, and what is not in the
list is refused by name.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th

from sb3_paramact.stacked.modules import NotStackable
from sb3_paramact.stacked.sac_update import StackedSAC
from sb3_paramact.stacked.streams import SeedStreams
from sb3_paramact.stacked.update import StackedGroup, StackedTD3, check_algorithm, check_settings


def _contrib_groups() -> tuple[type[StackedGroup], ...]:
    """TQC's and CrossQ's groups when sb3-contrib (an optional extra) is installed, else none."""
    try:
        from sb3_paramact.stacked.crossq_update import StackedCrossQ
        from sb3_paramact.stacked.tqc_update import StackedTQC
    except ImportError as error:
        if error.name is not None and error.name.split(".")[0] == "sb3_contrib":
            return ()
        raise
    return (StackedTQC, StackedCrossQ)


#: Each algorithm's stacked update, by the algorithm it trains (a subclass, as DDPG of TD3, trains too).
GROUPS: tuple[type[StackedGroup], ...] = (StackedTD3, StackedSAC, *_contrib_groups())


def group_class(model: Any, label: str = "the model") -> type[StackedGroup]:
    """The stacked update of ``model``'s algorithm.

    :param model: A model
    :param label: Its name in the messages, e.g. its seed
    :raises NotStackable: for an algorithm the engine does not train (PPO, ...), or a subclass with a
        ``train`` of its own (CAPS), naming it
    """
    for group in GROUPS:
        if isinstance(model, group.algorithm):
            check_algorithm(model, group.algorithm, label)
            return group
    names = ", ".join(group.algorithm.__name__ for group in GROUPS)
    raise NotStackable(
        f"the stacked engine trains {names} models and their subclasses (DDPG is a TD3); "
        f"got {type(model).__name__} ({label})"
    )


def check_models(models: Sequence[Any], labels: Sequence[str] | None = None) -> None:
    """Raise :class:`NotStackable` (a ``TypeError``) or ``ValueError`` unless ``models`` can train together.

    :param models: The models of one group
    :param labels: A name for each model in the messages (default: ``models[i]``), e.g. its seed
    """
    if not models:
        raise ValueError(f"models must hold at least one model of {[g.algorithm.__name__ for g in GROUPS]}")
    names = list(labels) if labels is not None else [f"models[{i}]" for i in range(len(models))]
    for name, model in zip(names, models, strict=False):
        group_class(model, name)
    check_settings(models, labels)


def make_group(models: Sequence[Any], streams: SeedStreams, seeds: Sequence[int] | None = None) -> StackedGroup:
    """The stacked update of ``models`` (their algorithm's group), from the models as they are now.

    :param models: The models, built alike
    :param streams: Their random streams
    :param seeds: The index in ``streams`` of each model (default: ``i`` for ``models[i]``)
    """
    check_models(models)
    return group_class(models[0])(models, streams, seeds)


def check_stackable(model: Any) -> None:
    """Raise :class:`NotStackable` (naming what) unless the engine can train ``model``: its settings, and one
    stacked pass of its actor and critic."""
    check_models([model])
    streams = SeedStreams()
    with SeedStreams.kept():
        streams.capture()
        group = make_group([model], streams)
        group.close()
        group.probe(th.as_tensor(np.zeros((1, 1, *model.observation_space.shape), np.float32)))
