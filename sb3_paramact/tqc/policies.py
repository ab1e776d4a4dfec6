"""sb3-contrib's TQC with the stochastic head actors of :mod:`sb3_paramact.sac.policies`.

Imports ``sb3_contrib`` (the ``contrib`` extra: ``pip install "sb3-paramact[contrib]"``); ``import
sb3_paramact`` imports this module only when sb3-contrib is installed. TQC's actor is the same network as
SAC's (``latent_pi``, ``mu``, ``log_std``, the squashed Gaussian), so the actors are shared; only the
critic (quantile critics) differs, and it is TQC's own.
"""

from __future__ import annotations

from typing import Any

from gymnasium import spaces
from sb3_contrib.tqc.policies import TQCPolicy
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import CombinedExtractor, NatureCNN
from stable_baselines3.common.type_aliases import Schedule

from sb3_paramact.heads.options import DEFAULT_K_RANGE, HeadOptions, Squash
from sb3_paramact.heads.policy import HeadPolicyMixin
from sb3_paramact.sac.policies import StochasticClassicTanhActor, StochasticParamTanhActor, stochastic_head_kwargs


class ParamTanhTQCPolicy(HeadPolicyMixin, TQCPolicy):  # type: ignore[misc]
    """TQC policy whose actor squashes its Gaussian sample by ``tanh(k (u - x0))`` (``TQC("ParamTanhPolicy", env)``).

    :param observation_space: Observation space
    :param action_space: Action space (a ``Box`` with finite bounds)
    :param lr_schedule: Learning rate schedule (could be constant)
    :param net_arch: The specification of the policy and value networks
    :param k_range: ``(k_min, k_max)``, bounds of the slope ``k``; the paper's limits by default
    :param k_init: Slope at initialisation (1: the policy is TQC's actor)
    :param branch_from: ``"pre_action"`` (the Gaussian mean) or ``"features"`` (last hidden layer)
    :param squash: ``"tanh"`` or ``"sigmoid"`` (mapped to [-1, 1])
    :param weight_norm: Weight-normalise the two branch layers
    :param kwargs: ``TQCPolicy``'s other arguments (``n_quantiles``, ``use_sde``, ``features_extractor_class``, ...)
    """

    actor_class = StochasticParamTanhActor
    actor: StochasticParamTanhActor  # type: ignore[assignment]

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        *,
        k_range: tuple[float, float] = DEFAULT_K_RANGE,
        k_init: float = 1.0,
        branch_from: str = "pre_action",
        squash: Squash = "tanh",
        weight_norm: bool = False,
        **kwargs: Any,
    ) -> None:
        options = HeadOptions(
            weight_norm=weight_norm, k_range=k_range, k_init=k_init, branch_from=branch_from, squash=squash
        )
        kwargs = stochastic_head_kwargs(self, observation_space, options, action_space, kwargs)
        super().__init__(observation_space, action_space, lr_schedule, net_arch, **kwargs)


class ClassicTanhTQCPolicy(HeadPolicyMixin, TQCPolicy):  # type: ignore[misc]
    """TQC policy with the matched baseline actor (``TQC("ClassicTanhPolicy", env)``).

    :param observation_space: Observation space
    :param action_space: Action space (a ``Box`` with finite bounds)
    :param lr_schedule: Learning rate schedule (could be constant)
    :param net_arch: The specification of the policy and value networks
    :param weight_norm: Weight-normalise the two head layers
    :param kwargs: ``TQCPolicy``'s other arguments
    """

    actor_class = StochasticClassicTanhActor
    actor: StochasticClassicTanhActor  # type: ignore[assignment]

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        *,
        weight_norm: bool = False,
        **kwargs: Any,
    ) -> None:
        kwargs = stochastic_head_kwargs(self, observation_space, HeadOptions.classic(weight_norm), action_space, kwargs)
        super().__init__(observation_space, action_space, lr_schedule, net_arch, **kwargs)


class CnnParamTanhTQCPolicy(ParamTanhTQCPolicy):
    """:class:`ParamTanhTQCPolicy` for image observations (``NatureCNN`` features extractor by default)."""

    default_features_extractor_class = NatureCNN


class MultiInputParamTanhTQCPolicy(ParamTanhTQCPolicy):
    """:class:`ParamTanhTQCPolicy` for ``Dict`` observations (``CombinedExtractor`` by default)."""

    default_features_extractor_class = CombinedExtractor


class CnnClassicTanhTQCPolicy(ClassicTanhTQCPolicy):
    """:class:`ClassicTanhTQCPolicy` for image observations (``NatureCNN`` features extractor by default)."""

    default_features_extractor_class = NatureCNN


class MultiInputClassicTanhTQCPolicy(ClassicTanhTQCPolicy):
    """:class:`ClassicTanhTQCPolicy` for ``Dict`` observations (``CombinedExtractor`` by default)."""

    default_features_extractor_class = CombinedExtractor


TQC_POLICY_ALIASES: dict[str, type[BasePolicy]] = {
    "ParamTanhPolicy": ParamTanhTQCPolicy,
    "CnnParamTanhPolicy": CnnParamTanhTQCPolicy,
    "MultiInputParamTanhPolicy": MultiInputParamTanhTQCPolicy,
    "ClassicTanhPolicy": ClassicTanhTQCPolicy,
    "CnnClassicTanhPolicy": CnnClassicTanhTQCPolicy,
    "MultiInputClassicTanhPolicy": MultiInputClassicTanhTQCPolicy,
}
