"""sb3-contrib's TQC with the stochastic head actors of :mod:`sb3_paramact.sac.policies`.

Imports ``sb3_contrib`` (the ``contrib`` extra: ``pip install "sb3-paramact[contrib]"``); ``import
sb3_paramact`` imports this module only when sb3-contrib is installed. TQC's actor is the same network as
SAC's (``latent_pi``, ``mu``, ``log_std``, the squashed Gaussian), so the actors are shared; only the
critic (quantile critics) differs, and it is TQC's own.
"""

from __future__ import annotations

from sb3_contrib.tqc.policies import TQCPolicy
from stable_baselines3.common.policies import BasePolicy

from sb3_paramact.heads.policy import ClassicHeadPolicy, ParamHeadPolicy, observation_forms
from sb3_paramact.sac.policies import StochasticClassicTanhActor, StochasticParamTanhActor


class ParamTanhTQCPolicy(ParamHeadPolicy, TQCPolicy):  # type: ignore[misc]
    """TQC policy whose actor squashes its Gaussian sample by ``tanh(k (u - x0))`` (``TQC("ParamTanhPolicy", env)``).

    The arguments are :class:`~sb3_paramact.heads.policy.ParamHeadPolicy`'s (``n_quantiles``, ``n_critics``
    and TQC's other arguments among ``kwargs``).
    """

    actor_class = StochasticParamTanhActor
    actor: StochasticParamTanhActor  # type: ignore[assignment]


class ClassicTanhTQCPolicy(ClassicHeadPolicy, TQCPolicy):  # type: ignore[misc]
    """TQC policy with the matched baseline actor (``TQC("ClassicTanhPolicy", env)``).

    The arguments are :class:`~sb3_paramact.heads.policy.ClassicHeadPolicy`'s.
    """

    actor_class = StochasticClassicTanhActor
    actor: StochasticClassicTanhActor  # type: ignore[assignment]


TQC_POLICY_ALIASES: dict[str, type[BasePolicy]] = observation_forms(ParamTanhTQCPolicy, ClassicTanhTQCPolicy)
CnnParamTanhTQCPolicy = TQC_POLICY_ALIASES["CnnParamTanhPolicy"]
MultiInputParamTanhTQCPolicy = TQC_POLICY_ALIASES["MultiInputParamTanhPolicy"]
CnnClassicTanhTQCPolicy = TQC_POLICY_ALIASES["CnnClassicTanhPolicy"]
MultiInputClassicTanhTQCPolicy = TQC_POLICY_ALIASES["MultiInputClassicTanhPolicy"]
