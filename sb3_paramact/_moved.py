"""The module paths of releases 0.1.0 and 0.2.0, which lay the package out flat, kept importable.

A model file names its policy class by module path in a pickle (``sb3_paramact.policies.ParamTanhPolicy``),
and rl-zoo3 YAML files name callbacks the same way; so each old path imports the module that now holds its
code, with a :class:`DeprecationWarning` naming the new path. :func:`current_module` maps a path for
code that reads such references without importing them (:mod:`sb3_paramact.common.safe_load`).

``sb3_paramact.callbacks`` and ``sb3_paramact.schedule`` stay public, without a warning: they are how YAML
files (the packaged ones and users') and ``compare``'s ``param-lockstep`` variant name ``ParamActivationCallback``
and ``LockUnlockSchedule``, and every ``compare`` run's id hashes its settings, these names included, so the
grids recorded before the move resume.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import warnings
from types import ModuleType

MOVED_MODULES: dict[str, str] = {
    "sb3_paramact.policies": "sb3_paramact.td3.policies",
    "sb3_paramact.sac_policies": "sb3_paramact.sac.policies",
    "sb3_paramact.tqc_policies": "sb3_paramact.tqc.policies",
    "sb3_paramact.layers": "sb3_paramact.heads.layers",
    "sb3_paramact.layout": "sb3_paramact.heads.layout",
    "sb3_paramact.distributions": "sb3_paramact.heads.distributions",
    "sb3_paramact.finetune": "sb3_paramact.heads.freezing",
    "sb3_paramact.schedule": "sb3_paramact.heads.schedule",
    "sb3_paramact.aliases": "sb3_paramact.algorithms",
    "sb3_paramact.callbacks": "sb3_paramact.common.callbacks",
    "sb3_paramact.plotting": "sb3_paramact.common.plotting",
    "sb3_paramact.smoothness": "sb3_paramact.common.smoothness",
    "sb3_paramact.evaluation": "sb3_paramact.common.evaluation",
    "sb3_paramact.sb3_compat": "sb3_paramact.common.sb3_compat",
    "sb3_paramact.safe_load": "sb3_paramact.common.safe_load",
    "sb3_paramact.wrappers": "sb3_paramact.common.wrappers",
    "sb3_paramact.extras": "sb3_paramact.common.extras",
    "sb3_paramact.registry": "sb3_paramact.zoo.registry",
    "sb3_paramact.hyperparams_command": "sb3_paramact.zoo.hyperparams_command",
    "sb3_paramact.stats": "sb3_paramact.experiments.stats",
    "sb3_paramact.sequential": "sb3_paramact.experiments.sequential",
}
"""Old module path -> the module that holds its code now."""
#: Old paths that stay public: importing them warns of nothing.
PUBLIC_ALIASES: frozenset[str] = frozenset({"sb3_paramact.callbacks", "sb3_paramact.schedule"})


def current_module(path: str) -> str:
    """The module path of today's layout for ``path`` (``path`` itself if it did not move)."""
    return MOVED_MODULES.get(path, path)


class _Alias(importlib.abc.Loader):
    """Loads an old path as the module at its new path: both names then refer to one module object."""

    def __init__(self, target: str) -> None:
        self.target = target
        self.target_spec: importlib.machinery.ModuleSpec | None = None

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        if spec.name not in PUBLIC_ALIASES:
            warnings.warn(f"{spec.name} moved to {self.target}; import it from there", DeprecationWarning, stacklevel=2)
        module = importlib.import_module(self.target)
        self.target_spec = module.__spec__
        return module

    def exec_module(self, module: ModuleType) -> None:
        """Nothing to run (the target module ran on import); give it back its own spec, which importing replaced."""
        module.__spec__ = self.target_spec


class _MovedFinder(importlib.abc.MetaPathFinder):
    def find_spec(
        self, fullname: str, path: object = None, target: object = None
    ) -> importlib.machinery.ModuleSpec | None:
        if fullname not in MOVED_MODULES:
            return None
        return importlib.machinery.ModuleSpec(fullname, _Alias(MOVED_MODULES[fullname]))


def install() -> None:
    """Let every old path of :data:`MOVED_MODULES` import; calling it again changes nothing."""
    if not any(isinstance(finder, _MovedFinder) for finder in sys.meta_path):
        sys.meta_path.append(_MovedFinder())
