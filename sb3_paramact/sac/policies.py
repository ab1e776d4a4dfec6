"""Stochastic actors (SAC, TQC) whose squash is the parameterised ``tanh(k (u - x0))``, and SAC's policies.

The stochastic counterparts of :mod:`sb3_paramact.td3.policies`:

- :class:`StochasticParamTanhActor`: SB3's SAC actor (same trunk ``latent_pi``, ``mu``, ``log_std``, same
  initialisation) whose Gaussian sample ``u`` is squashed by ``tanh(k (u - x0))`` instead of ``tanh(u)``,
  with ``k`` and ``x0`` from the deterministic head's branches (:class:`~sb3_paramact.heads.layers.ParamTanh`)
  reading the Gaussian mean (``branch_from="pre_action"``) or the last hidden layer (``"features"``). Its
  deterministic action is ``tanh(k (mu - x0))``, the deterministic head applied to ``mu``; at initialisation
  (``k = 1``, ``x0 = 0``) it is SB3's SAC actor.
- :class:`StochasticClassicTanhActor`, the matched baseline: the classic head's two layers
  (``FC -> tanh -> FC``) between ``mu`` and the Gaussian mean, then SB3's ``tanh(u)``. Same parameter count as
  the ``pre_action`` ParamTanh actor, an exact density (the layers act on the mean, not on the sample), and
  its deterministic action is the deterministic classic head applied to ``mu``.

Both log-probabilities are exact (:mod:`sb3_paramact.heads.distributions`). ``log_std`` (a layer, or gSDE's
parameter) belongs to the trunk: the head is the same module as in the deterministic actors, so head-only
fine-tuning (:mod:`sb3_paramact.heads.freezing`) trains the same ``2 (n^2 + n)`` numbers everywhere.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.distributions import StateDependentNoiseDistribution
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import CombinedExtractor, NatureCNN
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.sac.policies import LOG_STD_MAX, LOG_STD_MIN, Actor, SACPolicy
from torch import nn

from sb3_paramact.heads.distributions import ParamSquashedGaussianDistribution, squash_actions
from sb3_paramact.heads.layers import ClassicTanh, ParamTanh
from sb3_paramact.heads.options import DEFAULT_K_RANGE, HeadOptions, Squash
from sb3_paramact.heads.policy import HeadActorMixin, HeadPolicyMixin, check_action_space


class _StochasticHeadActor(HeadActorMixin, Actor):
    """SB3's SAC actor (also TQC's: the two are the same network) with :class:`ParamSquashedGaussianDistribution`.

    gSDE keeps SB3's ``StateDependentNoiseDistribution`` for ``u``, without its tanh. The arguments are those
    of SB3's SAC ``Actor`` and ``squash``, the squash of the distribution (``"tanh"`` or ``"sigmoid"``).
    """

    action_dist: ParamSquashedGaussianDistribution  # type: ignore[assignment]

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        net_arch: list[int],
        features_extractor: nn.Module,
        features_dim: int,
        activation_fn: type[nn.Module] = nn.ReLU,
        use_sde: bool = False,
        log_std_init: float = -3,
        full_std: bool = True,
        use_expln: bool = False,
        clip_mean: float = 2.0,
        normalize_images: bool = True,
        *,
        head_options: HeadOptions,
    ) -> None:
        self._check_variant(head_options)
        super().__init__(
            observation_space,
            check_action_space(action_space),
            net_arch,
            features_extractor,
            features_dim,
            activation_fn,
            use_sde,
            log_std_init,
            full_std,
            use_expln,
            clip_mean,
            normalize_images,
        )
        self.num_actuators = int(np.prod(self.action_space.shape))
        self.head_options = head_options
        squash = head_options.squash if head_options.parameterised else "tanh"
        gaussian = None
        if isinstance(self.action_dist, StateDependentNoiseDistribution):
            gaussian = self.action_dist
            gaussian.bijector = None  # the head squashes instead (SB3 built mu and log_std with it: keep them)
        self.action_dist = ParamSquashedGaussianDistribution(self.num_actuators, squash, gaussian)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(head_options=self.head_options)
        return data

    def get_std(self) -> th.Tensor:
        """The standard deviation of gSDE's exploration weights (as SB3's actor; only with ``use_sde``)."""
        gaussian = self.action_dist.gaussian
        if not isinstance(gaussian, StateDependentNoiseDistribution):
            raise RuntimeError("get_std() is only available when using gSDE")
        return gaussian.get_std(self.log_std)  # type: ignore[arg-type]

    def reset_noise(self, batch_size: int = 1) -> None:
        """Sample new weights for gSDE's exploration matrix (only with ``use_sde``)."""
        gaussian = self.action_dist.gaussian
        if not isinstance(gaussian, StateDependentNoiseDistribution):
            raise RuntimeError("reset_noise() is only available when using gSDE")
        gaussian.sample_weights(self.log_std, batch_size=batch_size)  # type: ignore[arg-type]

    def _latent(self, obs: PyTorchObs) -> th.Tensor:
        return self.latent_pi(self.extract_features(obs, self.features_extractor))

    def _squash_params(self, pre_action: th.Tensor, latent_pi: th.Tensor) -> tuple[th.Tensor, dict[str, th.Tensor]]:
        """The Gaussian mean and the squash's ``k``/``x0`` (distribution keyword arguments) of the head."""
        raise NotImplementedError

    def deterministic_action(self, obs: PyTorchObs) -> th.Tensor:
        """The deterministic action ``actor(obs, deterministic=True)``, computed without the distribution object.

        The squash of the Gaussian mean (``tanh(k (mu - x0))``, or ``tanh`` of the classic head's mean): the
        mode that ``predict(obs, deterministic=True)`` returns, before the map to the action bounds. Export
        (:mod:`sb3_paramact.export`) traces this method.

        :param obs: Observations as the actor's ``forward`` takes them
        :return: Actions in [-1, 1], ``(batch, n_actuators)``
        """
        mean_actions, _, kwargs = self.get_action_dist_params(obs)
        return squash_actions(mean_actions, kwargs.get("k"), kwargs.get("x0"), self.action_dist.squash)

    def get_action_dist_params(self, obs: PyTorchObs) -> tuple[th.Tensor, th.Tensor, dict[str, th.Tensor]]:
        """Return the Gaussian's mean and log standard deviation, and the keyword arguments of the distribution.

        :param obs: Observations
        :return: ``mean``, ``log_std`` and ``k``/``x0`` (and gSDE's ``latent_sde``) as keyword arguments
        """
        latent_pi = self._latent(obs)
        mean_actions, kwargs = self._squash_params(self.mu(latent_pi), latent_pi)
        if self.use_sde:
            return mean_actions, self.log_std, dict(kwargs, latent_sde=latent_pi)  # type: ignore[return-value]
        log_std = th.clamp(self.log_std(latent_pi), LOG_STD_MIN, LOG_STD_MAX)  # type: ignore[operator]
        return mean_actions, log_std, kwargs


class StochasticParamTanhActor(_StochasticHeadActor):
    """SAC/TQC actor: ``u ~ N(mu, sigma)``, action ``tanh(k (u - x0))`` with learned ``k`` and ``x0`` per actuator.

    :param observation_space: Observation space
    :param action_space: Action space (a ``Box`` with finite bounds)
    :param net_arch: Hidden layer sizes of the trunk ``latent_pi``
    :param features_extractor: Network to extract features
    :param features_dim: Number of features
    :param activation_fn: Activation function of the hidden layers
    :param use_sde: Draw ``u`` with gSDE
    :param log_std_init: Initial value of the log standard deviation (gSDE)
    :param full_std: gSDE: one standard deviation per (feature, action) pair
    :param use_expln: gSDE: ``expln`` instead of ``exp`` for the standard deviation
    :param clip_mean: gSDE: clip the Gaussian mean to ``[-clip_mean, clip_mean]`` (0: no clip)
    :param normalize_images: Whether to divide images by 255
    :param k_range: ``(k_min, k_max)``, bounds of the slope ``k``
    :param k_init: Slope at initialisation
    :param branch_from: ``"pre_action"`` (the branches read the Gaussian mean) or ``"features"`` (the last
        hidden layer)
    :param squash: ``"tanh"`` or ``"sigmoid"`` (``2 sigmoid(k (u - x0)) - 1``)
    :param weight_norm: Weight-normalise the two branch layers
    """

    head: ParamTanh
    parameterised = True

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        net_arch: list[int],
        features_extractor: nn.Module,
        features_dim: int,
        activation_fn: type[nn.Module] = nn.ReLU,
        use_sde: bool = False,
        log_std_init: float = -3,
        full_std: bool = True,
        use_expln: bool = False,
        clip_mean: float = 2.0,
        normalize_images: bool = True,
        *,
        head_options: HeadOptions,
    ) -> None:
        super().__init__(
            observation_space,
            action_space,
            net_arch,
            features_extractor,
            features_dim,
            activation_fn,
            use_sde,
            log_std_init,
            full_std,
            use_expln,
            clip_mean,
            normalize_images,
            head_options=head_options,
        )
        hidden_dim = net_arch[-1] if len(net_arch) > 0 else features_dim
        self.head = ParamTanh.from_options(self.num_actuators, hidden_dim, head_options)

    def _squash_params(self, pre_action: th.Tensor, latent_pi: th.Tensor) -> tuple[th.Tensor, dict[str, th.Tensor]]:
        k, x0 = self.head.activation_parameters(pre_action if self.branch_from == "pre_action" else latent_pi)
        return pre_action, dict(k=k, x0=x0)

    def activation_parameters(self, obs: PyTorchObs) -> tuple[th.Tensor, th.Tensor]:
        """Return the learned ``(k, x0)`` for a batch of (preprocessed) observations.

        :param obs: Observations as the actor's ``forward`` takes them
        :return: Two tensors of shape ``(batch, n_actuators)``
        """
        latent_pi = self._latent(obs)
        _, kwargs = self._squash_params(self.mu(latent_pi), latent_pi)
        return kwargs["k"], kwargs["x0"]


class StochasticClassicTanhActor(_StochasticHeadActor):
    """SAC/TQC baseline actor: mean ``W_2 tanh(W_1 mu + c_1) + c_2``, ``u ~ N(mean, sigma)``, action ``tanh(u)``.

    Same parameter count as a :class:`StochasticParamTanhActor` with ``branch_from="pre_action"``.

    :param observation_space: Observation space
    :param action_space: Action space (a ``Box`` with finite bounds)
    :param net_arch: Hidden layer sizes of the trunk ``latent_pi``
    :param features_extractor: Network to extract features
    :param features_dim: Number of features
    :param activation_fn: Activation function of the hidden layers
    :param use_sde: Draw ``u`` with gSDE
    :param log_std_init: Initial value of the log standard deviation (gSDE)
    :param full_std: gSDE: one standard deviation per (feature, action) pair
    :param use_expln: gSDE: ``expln`` instead of ``exp`` for the standard deviation
    :param clip_mean: gSDE: clip ``mu`` (before the classic layers) to ``[-clip_mean, clip_mean]`` (0: no clip)
    :param normalize_images: Whether to divide images by 255
    :param weight_norm: Weight-normalise the two head layers
    """

    head: ClassicTanh
    parameterised = False

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        net_arch: list[int],
        features_extractor: nn.Module,
        features_dim: int,
        activation_fn: type[nn.Module] = nn.ReLU,
        use_sde: bool = False,
        log_std_init: float = -3,
        full_std: bool = True,
        use_expln: bool = False,
        clip_mean: float = 2.0,
        normalize_images: bool = True,
        *,
        head_options: HeadOptions,
    ) -> None:
        super().__init__(
            observation_space,
            action_space,
            net_arch,
            features_extractor,
            features_dim,
            activation_fn,
            use_sde,
            log_std_init,
            full_std,
            use_expln,
            clip_mean,
            normalize_images,
            head_options=head_options,
        )
        self.head = ClassicTanh(self.num_actuators, weight_norm=head_options.weight_norm)

    def _squash_params(self, pre_action: th.Tensor, latent_pi: th.Tensor) -> tuple[th.Tensor, dict[str, th.Tensor]]:
        return self.head.logits(pre_action), {}


def stochastic_head_kwargs(
    head: HeadPolicyMixin,
    observation_space: spaces.Space,
    options: HeadOptions,
    action_space: spaces.Space,
    kwargs: dict[str, Any],
) -> dict[str, Any]:
    """``SACPolicy``'s or ``TQCPolicy``'s other arguments, with the head's features extractor class settled."""
    features_extractor_class = head._take_head_options(
        options, observation_space, action_space, kwargs.get("features_extractor_class")
    )
    return dict(kwargs, features_extractor_class=features_extractor_class)


class ParamTanhSACPolicy(HeadPolicyMixin, SACPolicy):
    """SAC policy whose actor squashes its Gaussian sample by ``tanh(k (u - x0))`` (:class:`StochasticParamTanhActor`).

    Use it as ``SAC("ParamTanhPolicy", env)`` after ``import sb3_paramact``. The head options go into
    ``policy_kwargs`` and are saved with the model.

    :param observation_space: Observation space
    :param action_space: Action space (a ``Box`` with finite bounds)
    :param lr_schedule: Learning rate schedule (could be constant)
    :param net_arch: The specification of the policy and value networks
    :param k_range: ``(k_min, k_max)``, bounds of the slope ``k``; the paper's limits by default
    :param k_init: Slope at initialisation (1: the policy is SB3's SAC actor)
    :param branch_from: ``"pre_action"`` (the Gaussian mean) or ``"features"`` (last hidden layer)
    :param squash: ``"tanh"`` or ``"sigmoid"`` (mapped to [-1, 1])
    :param weight_norm: Weight-normalise the two branch layers
    :param kwargs: ``SACPolicy``'s other arguments (``use_sde``, ``log_std_init``, ``features_extractor_class``, ...)
    """

    actor_class = StochasticParamTanhActor
    actor: StochasticParamTanhActor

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


class ClassicTanhSACPolicy(HeadPolicyMixin, SACPolicy):
    """SAC policy with the matched baseline :class:`StochasticClassicTanhActor` (``SAC("ClassicTanhPolicy", env)``).

    :param observation_space: Observation space
    :param action_space: Action space (a ``Box`` with finite bounds)
    :param lr_schedule: Learning rate schedule (could be constant)
    :param net_arch: The specification of the policy and value networks
    :param weight_norm: Weight-normalise the two head layers
    :param kwargs: ``SACPolicy``'s other arguments
    """

    actor_class = StochasticClassicTanhActor
    actor: StochasticClassicTanhActor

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


class CnnParamTanhSACPolicy(ParamTanhSACPolicy):
    """:class:`ParamTanhSACPolicy` for image observations (``NatureCNN`` features extractor by default)."""

    default_features_extractor_class = NatureCNN


class MultiInputParamTanhSACPolicy(ParamTanhSACPolicy):
    """:class:`ParamTanhSACPolicy` for ``Dict`` observations (``CombinedExtractor`` by default)."""

    default_features_extractor_class = CombinedExtractor


class CnnClassicTanhSACPolicy(ClassicTanhSACPolicy):
    """:class:`ClassicTanhSACPolicy` for image observations (``NatureCNN`` features extractor by default)."""

    default_features_extractor_class = NatureCNN


class MultiInputClassicTanhSACPolicy(ClassicTanhSACPolicy):
    """:class:`ClassicTanhSACPolicy` for ``Dict`` observations (``CombinedExtractor`` by default)."""

    default_features_extractor_class = CombinedExtractor


SAC_POLICY_ALIASES: dict[str, type[BasePolicy]] = {
    "ParamTanhPolicy": ParamTanhSACPolicy,
    "CnnParamTanhPolicy": CnnParamTanhSACPolicy,
    "MultiInputParamTanhPolicy": MultiInputParamTanhSACPolicy,
    "ClassicTanhPolicy": ClassicTanhSACPolicy,
    "CnnClassicTanhPolicy": CnnClassicTanhSACPolicy,
    "MultiInputClassicTanhPolicy": MultiInputClassicTanhSACPolicy,
}
