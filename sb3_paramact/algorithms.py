"""The one table of algorithms: each name the package knows, the SB3 class it means, its head policies.

Every place that maps a name to SB3 classes reads :data:`ALGORITHMS`: the policy aliases registered on import,
the registry (``compare``, ``adapt``), ``export`` and ``sb3-paramact zoo``.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import BasePolicy

from sb3_paramact.heads.options import HEAD_VARIANTS


@dataclass(frozen=True)
class Algorithm:
    """One algorithm: where its class is, and where the head policies registered on it are.

    :param name: The name in the registry, the YAML files and ``--algo`` (``td3``, ``caps_sac``, ...)
    :param target: ``module:Class`` of the algorithm
    :param policies: ``module:ALIASES`` of the head policies' alias dict, for a base algorithm; None for CAPS
        (a CAPS algorithm subclasses a base one and so has its aliases)
    :param extra: The package extra it needs (``contrib``: sb3-contrib), or None
    """

    name: str
    target: str
    policies: str | None = None
    extra: str | None = None

    @property
    def caps(self) -> bool:
        """Whether this is a CAPS algorithm (:mod:`sb3_paramact.caps`)."""
        return self.name.startswith("caps_")

    def load(self) -> type[Any]:
        """The algorithm class. :raises ImportError: if its extra is not installed"""
        module, name = self.target.split(":")
        return getattr(importlib.import_module(module), name)  # type: ignore[no-any-return]

    def head_policies(self) -> dict[str, type[BasePolicy]]:
        """The head policy names -> classes (six; CrossQ's four). :raises ImportError: without its extra"""
        if self.policies is None:
            raise ValueError(f"{self.name} has the policies of the algorithm it extends")
        module, name = self.policies.split(":")
        return dict(getattr(importlib.import_module(module), name))


ALGORITHMS: dict[str, Algorithm] = {
    algorithm.name: algorithm
    for algorithm in (
        Algorithm("ddpg", "stable_baselines3:DDPG", "sb3_paramact.td3.policies:POLICY_ALIASES"),
        Algorithm("td3", "stable_baselines3:TD3", "sb3_paramact.td3.policies:POLICY_ALIASES"),
        Algorithm("sac", "stable_baselines3:SAC", "sb3_paramact.sac.policies:SAC_POLICY_ALIASES"),
        Algorithm("tqc", "sb3_contrib:TQC", "sb3_paramact.tqc.policies:TQC_POLICY_ALIASES", extra="contrib"),
        Algorithm(
            "crossq", "sb3_contrib:CrossQ", "sb3_paramact.crossq.policies:CROSSQ_POLICY_ALIASES", extra="contrib"
        ),
        Algorithm("caps_ddpg", "sb3_paramact.caps.td3:CAPSDDPG"),
        Algorithm("caps_td3", "sb3_paramact.caps.td3:CAPSTD3"),
        Algorithm("caps_sac", "sb3_paramact.caps.sac:CAPSSAC"),
        Algorithm("caps_tqc", "sb3_paramact.caps.tqc:CAPSTQC", extra="contrib"),
    )
}
"""Name -> :class:`Algorithm`, for every algorithm the package supports."""

BASE_ALGORITHMS: tuple[str, ...] = tuple(name for name, algorithm in ALGORITHMS.items() if not algorithm.caps)
"""The algorithms the heads are written for (the others are their CAPS versions)."""


def algorithm_classes(names: tuple[str, ...] | None = None) -> dict[str, type[Any]]:
    """Name -> class of ``names`` (all if None), leaving out those whose extra is not installed."""
    classes: dict[str, type[Any]] = {}
    for name in ALGORITHMS if names is None else names:
        try:
            classes[name] = ALGORITHMS[name].load()
        except ImportError:  # an optional extra (sb3-contrib)
            if ALGORITHMS[name].extra is None:
                raise
    return classes


def algorithm_aliases() -> dict[type[BaseAlgorithm], dict[str, type[BasePolicy]]]:
    """Each base algorithm class -> its head policy names (TQC and CrossQ only with sb3-contrib)."""
    table: dict[type[BaseAlgorithm], dict[str, type[BasePolicy]]] = {}
    for name in BASE_ALGORITHMS:
        try:
            table[ALGORITHMS[name].load()] = ALGORITHMS[name].head_policies()
        except ImportError:
            if ALGORITHMS[name].extra is None:
                raise
    return table


def register_policies(algorithms: tuple[type[BaseAlgorithm], ...] | None = None) -> None:
    """Add the head policy names to each algorithm's ``policy_aliases``; calling it again changes nothing.

    ``DDPG`` shares ``TD3``'s alias dict today; each distinct dict is updated, so this keeps working if
    SB3 gives ``DDPG`` its own. A subclass of a supported algorithm gets that algorithm's policies.

    :param algorithms: Algorithms whose ``policy_aliases`` receive the names; None: every supported one
    :raises TypeError: for an algorithm that is none of TD3, DDPG, SAC, TQC, CrossQ (or a subclass)
    """
    table = algorithm_aliases()
    for algorithm in tuple(table) if algorithms is None else algorithms:
        aliases = next((names for base, names in table.items() if issubclass(algorithm, base)), None)
        if aliases is None:
            supported = ", ".join(base.__name__ for base in table)
            raise TypeError(f"algorithms must be subclasses of {supported}, got {algorithm!r}")
        algorithm.policy_aliases.update(aliases)


def policy_variant(policy: object) -> str:
    """The variant (a key of :data:`~sb3_paramact.heads.options.HEAD_VARIANTS`) of a head policy of any algorithm.

    The Cnn and MultiInput forms are subclasses of their Mlp form, so they have its variant.

    :param policy: A policy instance, e.g. ``model.policy``
    :raises ValueError: for a policy that is none of the registered ParamTanh or ClassicTanh policies
    """
    for aliases in algorithm_aliases().values():
        for variant, name in HEAD_VARIANTS.items():
            if isinstance(policy, aliases[name]):
                return variant
    raise ValueError(
        f"the policy {type(policy).__name__} is neither a ParamTanhPolicy nor a ClassicTanhPolicy "
        "(TD3, DDPG, SAC, TQC, CrossQ)"
    )
