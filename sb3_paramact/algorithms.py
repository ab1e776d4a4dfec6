"""The one table of algorithms: each name the package knows, the SB3 class it means, its head policies.

Every place that maps a name to SB3 classes reads :data:`ALGORITHMS`: the policy aliases registered on import,
the registry (``compare``, ``adapt``), ``export``, ``sb3-paramact zoo`` and the tuner. SB3's classes and the
package's own are imported normally; sb3-contrib's (the ``contrib`` extra) by a ``module:Name`` string on first
use, which ``tests/test_layering.py`` reads as an import.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from stable_baselines3 import DDPG, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import BasePolicy

from sb3_paramact.caps.sac import CAPSSAC
from sb3_paramact.caps.td3 import CAPSDDPG, CAPSTD3
from sb3_paramact.common.extras import MissingExtraError, missing_extra_message
from sb3_paramact.heads.options import HEAD_VARIANTS
from sb3_paramact.sac.policies import SAC_POLICY_ALIASES
from sb3_paramact.td3.policies import POLICY_ALIASES


@dataclass(frozen=True)
class Algorithm:
    """One algorithm: where its class is, and where the head policies registered on it are.

    :param name: The name in the registry, the YAML files and ``--algo`` (``td3``, ``caps_sac``, ...)
    :param target: The algorithm class, or ``module:Class`` for one of an extra
    :param policies: The head policies' alias dict (or ``module:ALIASES``), for a base algorithm; None for CAPS
        (a CAPS algorithm subclasses a base one and so has its aliases)
    :param extra: The package extra it needs (``contrib``: sb3-contrib), or None
    :param base: For a CAPS algorithm, the name of the algorithm it extends (whose search space it takes)
    :param packaged: Whether ``hyperparams/`` has its YAML file (the registry's algorithms)
    """

    name: str
    target: type[Any] | str
    policies: Mapping[str, type[BasePolicy]] | str | None = None
    extra: str | None = None
    base: str | None = None
    packaged: bool = True

    @property
    def caps(self) -> bool:
        """Whether this is a CAPS algorithm (:mod:`sb3_paramact.caps`)."""
        return self.base is not None

    def load(self) -> type[Any]:
        """The algorithm class. :raises ImportError: if its extra is not installed"""
        return _resolve(self.target)  # type: ignore[no-any-return]

    def head_policies(self) -> dict[str, type[BasePolicy]]:
        """The head policy names -> classes (six; CrossQ's four). :raises ImportError: without its extra"""
        if self.policies is None:
            raise ValueError(f"{self.name} has the policies of the algorithm it extends")
        return dict(_resolve(self.policies))


def _resolve(target: Any) -> Any:
    if not isinstance(target, str):
        return target
    module, name = target.split(":")
    return getattr(importlib.import_module(module), name)


ALGORITHMS: dict[str, Algorithm] = {
    algorithm.name: algorithm
    for algorithm in (
        Algorithm("ddpg", DDPG, POLICY_ALIASES),
        Algorithm("td3", TD3, POLICY_ALIASES),
        Algorithm("sac", SAC, SAC_POLICY_ALIASES),
        Algorithm("tqc", "sb3_contrib:TQC", "sb3_paramact.tqc.policies:TQC_POLICY_ALIASES", extra="contrib"),
        Algorithm(
            "crossq", "sb3_contrib:CrossQ", "sb3_paramact.crossq.policies:CROSSQ_POLICY_ALIASES", extra="contrib"
        ),
        Algorithm("caps_ddpg", CAPSDDPG, base="ddpg"),
        Algorithm("caps_td3", CAPSTD3, base="td3"),
        Algorithm("caps_sac", CAPSSAC, base="sac", packaged=False),
        Algorithm("caps_tqc", "sb3_paramact.caps.tqc:CAPSTQC", extra="contrib", base="tqc", packaged=False),
    )
}
"""Name -> :class:`Algorithm`, for every algorithm the package supports."""

BASE_ALGORITHMS: tuple[str, ...] = tuple(name for name, algorithm in ALGORITHMS.items() if not algorithm.caps)
"""The algorithms the heads are written for (the others are their CAPS versions)."""

PACKAGED_ALGORITHMS: tuple[str, ...] = tuple(name for name, algorithm in ALGORITHMS.items() if algorithm.packaged)
"""The algorithms with a YAML file in ``hyperparams/`` (the registry's)."""


def base_algorithm(name: str) -> str:
    """The algorithm that ``name`` extends (``td3`` for ``caps_td3``), else ``name`` itself."""
    algorithm = ALGORITHMS.get(name)
    return algorithm.base if algorithm is not None and algorithm.base is not None else name


def caps_algorithm_of(names: tuple[str, ...] = PACKAGED_ALGORITHMS) -> dict[str, str]:
    """Base algorithm -> the name of its CAPS version, among ``names``."""
    return {a.base: a.name for a in ALGORITHMS.values() if a.base is not None and a.name in names}


def algorithm_extra_error(name: str) -> MissingExtraError | None:
    """The :class:`~sb3_paramact.common.extras.MissingExtraError` for an algorithm whose extra is not installed.

    ``tqc`` without sb3-contrib gives one; any other name gives None.

    :param name: An algorithm name, e.g. the value of ``--algo``
    """
    algorithm = ALGORITHMS.get(name)
    if algorithm is None or algorithm.extra is None:
        return None
    try:
        algorithm.load()
    except ModuleNotFoundError as error:
        missing = (error.name or "").split(".")[0]
        return MissingExtraError(missing_extra_message(name, missing, algorithm.extra), name=error.name)
    return None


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
