"""SAC's policies with the stochastic head actors (:mod:`sb3_paramact.heads.stochastic`); TQC shares the actors.

- :class:`StochasticParamTanhActor`: SB3's SAC actor (same trunk ``latent_pi``, ``mu``, ``log_std``, same
  initialisation) whose Gaussian sample ``u`` is squashed by ``tanh(k (u - x0))`` instead of ``tanh(u)``; at
  initialisation (``k = 1``, ``x0 = 0``) it is SB3's SAC actor.
- :class:`StochasticClassicTanhActor`, the matched baseline: the classic head's two layers between ``mu`` and
  the Gaussian mean, then SB3's ``tanh(u)``.
"""

from __future__ import annotations

from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.sac.policies import Actor, SACPolicy

from sb3_paramact.heads.policy import ClassicHeadPolicy, ParamHeadPolicy, observation_forms
from sb3_paramact.heads.stochastic import StochasticClassicHead, StochasticParamHead


class StochasticParamTanhActor(StochasticParamHead, Actor):
    """SAC/TQC actor: ``u ~ N(mu, sigma)``, action ``tanh(k (u - x0))`` with learned ``k`` and ``x0`` per actuator.

    The arguments are SB3's SAC ``Actor``'s, and a parameterised ``head_options``.
    """


class StochasticClassicTanhActor(StochasticClassicHead, Actor):
    """SAC/TQC baseline actor: mean ``W_2 tanh(W_1 mu + c_1) + c_2``, ``u ~ N(mean, sigma)``, action ``tanh(u)``.

    Same parameter count as a :class:`StochasticParamTanhActor` with ``branch_from="pre_action"``.

    The arguments are SB3's SAC ``Actor``'s, and a classic ``head_options``.
    """


class ParamTanhSACPolicy(ParamHeadPolicy, SACPolicy):
    """SAC policy whose actor squashes its Gaussian sample by ``tanh(k (u - x0))`` (:class:`StochasticParamTanhActor`).

    Use it as ``SAC("ParamTanhPolicy", env)`` after ``import sb3_paramact``. The head options go into
    ``policy_kwargs`` and are saved with the model; the arguments are
    :class:`~sb3_paramact.heads.policy.ParamHeadPolicy`'s (``use_sde``, ``log_std_init``, ... among ``kwargs``).
    """

    actor_class = StochasticParamTanhActor
    actor: StochasticParamTanhActor


class ClassicTanhSACPolicy(ClassicHeadPolicy, SACPolicy):
    """SAC policy with the matched baseline :class:`StochasticClassicTanhActor` (``SAC("ClassicTanhPolicy", env)``).

    The arguments are :class:`~sb3_paramact.heads.policy.ClassicHeadPolicy`'s.
    """

    actor_class = StochasticClassicTanhActor
    actor: StochasticClassicTanhActor


SAC_POLICY_ALIASES: dict[str, type[BasePolicy]] = observation_forms(ParamTanhSACPolicy, ClassicTanhSACPolicy)
CnnParamTanhSACPolicy = SAC_POLICY_ALIASES["CnnParamTanhPolicy"]
MultiInputParamTanhSACPolicy = SAC_POLICY_ALIASES["MultiInputParamTanhPolicy"]
CnnClassicTanhSACPolicy = SAC_POLICY_ALIASES["CnnClassicTanhPolicy"]
MultiInputClassicTanhSACPolicy = SAC_POLICY_ALIASES["MultiInputClassicTanhPolicy"]
