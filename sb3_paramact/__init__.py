"""Parameterised activation for DDPG/TD3 actors (Hossny et al.) as Stable-Baselines3 policies, and for SAC/TQC.

Importing the package registers the policy names on ``TD3``, ``DDPG`` and ``SAC`` (and so on the CAPS
algorithms, which share their aliases), and on sb3-contrib's ``TQC`` when sb3-contrib is installed (its
policies are in :mod:`sb3_paramact.tqc_policies`). ``CAPSTQC`` is imported on first use, as it needs
sb3-contrib (the ``contrib`` extra).
"""

from typing import Any

from sb3_paramact.aliases import register_policies
from sb3_paramact.caps import CAPSDDPG, CAPSSAC, CAPSTD3
from sb3_paramact.layers import ClassicTanh, ParamTanh, param_sigmoid, param_tanh
from sb3_paramact.policies import (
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
from sb3_paramact.sac_policies import (
    SAC_POLICY_ALIASES,
    ClassicTanhSACPolicy,
    ParamTanhSACPolicy,
    StochasticClassicTanhActor,
    StochasticParamTanhActor,
)
from sb3_paramact.schedule import LockUnlockSchedule

__version__ = "0.2.0"

register_policies()


def __getattr__(name: str) -> Any:
    if name == "CAPSTQC":
        from sb3_paramact.extras import import_extra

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
