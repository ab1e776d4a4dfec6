"""sb3-contrib's TQC with the stochastic head actors of :mod:`sb3_paramact.sac_policies`.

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

from sb3_paramact.layers import Squash
from sb3_paramact.policies import check_action_space
from sb3_paramact.sac_policies import (
    StochasticClassicTanhActor,
    StochasticHeadPolicy,
    StochasticParamTanhActor,
    classic_head_options,
    param_head_options,
)


class ParamTanhTQCPolicy(StochasticHeadPolicy, TQCPolicy):  # type: ignore[misc]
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
        k_range: tuple[float, float] = (0.1, 25.0),
        k_init: float = 1.0,
        branch_from: str = "pre_action",
        squash: Squash = "tanh",
        weight_norm: bool = False,
        **kwargs: Any,
    ) -> None:
        check_action_space(action_space)
        self.head_options = param_head_options(k_range, k_init, branch_from, squash, weight_norm)
        super().__init__(
            observation_space, action_space, lr_schedule, net_arch, **self._policy_kwargs(observation_space, kwargs)
        )


class ClassicTanhTQCPolicy(StochasticHeadPolicy, TQCPolicy):  # type: ignore[misc]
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
        check_action_space(action_space)
        self.head_options = classic_head_options(weight_norm)
        super().__init__(
            observation_space, action_space, lr_schedule, net_arch, **self._policy_kwargs(observation_space, kwargs)
        )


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
