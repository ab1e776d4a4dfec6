"""Parameterised activation for DDPG/TD3 actors (Hossny et al.) as Stable-Baselines3 policies; SAC/TQC/CrossQ too.

Importing the package registers the policy names on ``TD3``, ``DDPG`` and ``SAC`` (and so on the CAPS
algorithms, which share their aliases), and on sb3-contrib's ``TQC`` and ``CrossQ`` when sb3-contrib is
installed (their policies are in :mod:`sb3_paramact.tqc.policies` and :mod:`sb3_paramact.crossq.policies`).
Imported by rl-zoo3 (``--gym-packages sb3_paramact``), it also gives rl-zoo3's ``--optimize`` the head's
search space (:mod:`sb3_paramact.zoo.tuning`). ``CAPSTQC`` is imported on first use, as it needs sb3-contrib
(the ``contrib`` extra). The module paths of releases 0.1.0 and 0.2.0 (``sb3_paramact.policies``, ...),
which saved model files name, stay importable (:mod:`sb3_paramact._moved`).

The package by concern: ``heads`` (the layers, their options, freezing, the lock/unlock schedule), ``td3``,
``sac``, ``tqc``, ``crossq`` (each family's policies), ``caps``, ``common`` (callback, evaluation, safe
loading, actuator wrappers), ``export``, ``zoo`` (registry, rl-zoo3), ``experiments`` (``compare``,
``adapt``, statistics); ``algorithms`` is the one table of algorithm names, ``cli`` the ``sb3-paramact``
command.
"""

import sys
from typing import Any

# First: in the command's process, Ctrl-C while the rest imports gives one line, not a traceback.
from sb3_paramact import _starting  # noqa: F401

# isort: split
from sb3_paramact import _moved
from sb3_paramact.algorithms import register_policies
from sb3_paramact.caps import CAPSDDPG, CAPSSAC, CAPSTD3
from sb3_paramact.heads.layers import ClassicTanh, ParamTanh, param_sigmoid, param_tanh
from sb3_paramact.heads.options import HeadOptions
from sb3_paramact.heads.schedule import LockUnlockSchedule
from sb3_paramact.sac.policies import (
    SAC_POLICY_ALIASES,
    ClassicTanhSACPolicy,
    ParamTanhSACPolicy,
    StochasticClassicTanhActor,
    StochasticParamTanhActor,
)
from sb3_paramact.td3.policies import (
    POLICY_ALIASES,
    ClassicTanhActor,
    ClassicTanhPolicy,
    CnnClassicTanhPolicy,
    CnnParamTanhPolicy,
    MultiInputClassicTanhPolicy,
    MultiInputParamTanhPolicy,
    ParamTanhActor,
    ParamTanhPolicy,
)

__version__ = "0.2.0"

_moved.install()
register_policies()
if "rl_zoo3.hyperparams_opt" in sys.modules:  # rl-zoo3 imports this package (--gym-packages): its tuner learns the head
    from sb3_paramact.zoo.tuning import install_samplers

    install_samplers()


def __getattr__(name: str) -> Any:
    if name == "CAPSTQC":
        from sb3_paramact.common.extras import import_extra

        return import_extra("sb3_paramact.caps.tqc", "contrib", "CAPSTQC").CAPSTQC
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "CAPSDDPG",
    "CAPSSAC",
    "CAPSTD3",
    "POLICY_ALIASES",
    "SAC_POLICY_ALIASES",
    "ClassicTanh",
    "ClassicTanhActor",
    "ClassicTanhPolicy",
    "ClassicTanhSACPolicy",
    "CnnClassicTanhPolicy",
    "CnnParamTanhPolicy",
    "HeadOptions",
    "LockUnlockSchedule",
    "MultiInputClassicTanhPolicy",
    "MultiInputParamTanhPolicy",
    "ParamTanh",
    "ParamTanhActor",
    "ParamTanhPolicy",
    "ParamTanhSACPolicy",
    "StochasticClassicTanhActor",
    "StochasticParamTanhActor",
    "__version__",
    "param_sigmoid",
    "param_tanh",
    "register_policies",
]
