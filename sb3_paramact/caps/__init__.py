r"""CAPS action smoothing (Mysore et al., ICRA 2021) for SB3's TD3, DDPG and SAC and sb3-contrib's TQC.

CAPS ("Conditioning for Action Policy Smoothness") adds two terms to the actor's loss:

.. math::
    J = J_{\text{algo}} + \lambda_T L_T + \lambda_S L_S, \qquad
    L_T = \mathbb{E}\,\|\pi(s_t) - \pi(s_{t+1})\|_2, \qquad
    L_S = \mathbb{E}\,\|\pi(s) - \pi(\tilde s)\|_2, \quad \tilde s \sim \mathcal{N}(s, \sigma_S^2),

with ``(s_t, s_{t+1})`` the observations and next observations of the replay batch and ``pi(s)`` the
deterministic action in [-1, 1] (before SB3 maps it to the env's bounds), so distances do not depend on
the action bounds. The critic's loss is untouched; the regulariser's gradient reaches only the actor.

Each algorithm takes its SB3 class's arguments plus ``caps_temporal_weight`` (``lambda_T``),
``caps_spatial_weight`` (``lambda_S``) and ``caps_spatial_std`` (``sigma_S``), saved and loaded with the
model, and shares its SB3 class's ``policy_aliases`` (so ``"ParamTanhPolicy"`` and ``"ClassicTanhPolicy"``
work with :class:`CAPSTD3` and :class:`CAPSDDPG`). :class:`~sb3_paramact.caps.tqc.CAPSTQC` needs
sb3-contrib (the ``contrib`` extra): ``from sb3_paramact.caps import CAPSTQC`` imports it on first use.
"""

from typing import Any

from stable_baselines3 import TD3

from sb3_paramact.caps.common import (
    CAPS_DEFAULTS,
    CAPS_LOG_KEYS,
    CAPSMixin,
    check_caps_arguments,
    mean_action_distance,
    perturb_observations,
)
from sb3_paramact.caps.sac import CAPSSAC
from sb3_paramact.caps.td3 import CAPSDDPG, CAPSTD3

CAPS_ALGOS: dict[str, type[TD3]] = {"caps_ddpg": CAPSDDPG, "caps_td3": CAPSTD3}
"""The CAPS algorithms of the registry (each has a YAML file in ``hyperparams/``), by name."""


def __getattr__(name: str) -> Any:
    if name == "CAPSTQC":
        from sb3_paramact.common.extras import import_extra

        return import_extra("sb3_paramact.caps.tqc", "contrib", "CAPSTQC").CAPSTQC
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "CAPSDDPG",
    "CAPSSAC",
    "CAPSTD3",
    "CAPS_ALGOS",
    "CAPS_DEFAULTS",
    "CAPS_LOG_KEYS",
    "CAPSMixin",
    "check_caps_arguments",
    "mean_action_distance",
    "perturb_observations",
]
