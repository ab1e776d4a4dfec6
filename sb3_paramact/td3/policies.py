"""TD3/DDPG actors and policies whose last activation is the parameterised tanh or the classic baseline."""

from __future__ import annotations

from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, CombinedExtractor, NatureCNN
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.td3.policies import Actor, TD3Policy
from torch import nn

from sb3_paramact.heads.layers import ClassicTanh, ParamTanh
from sb3_paramact.heads.options import DEFAULT_K_RANGE, HeadOptions, Squash
from sb3_paramact.heads.policy import HeadActorMixin, HeadPolicyMixin, check_action_space


class _HeadActor(HeadActorMixin, Actor):
    """SB3's TD3 actor with its final ``nn.Tanh`` replaced by an action head.

    ``mu`` is SB3's own MLP (same layers, same initialisation) without the final ``Tanh``, so it produces
    the pre-action ``x`` and its weights are interchangeable with those of an ``MlpPolicy`` actor.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        net_arch: list[int],
        features_extractor: nn.Module,
        features_dim: int,
        activation_fn: type[nn.Module] = nn.ReLU,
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
            normalize_images,
        )
        # Drop the final nn.Tanh that create_mlp(squash_output=True) appended: the head replaces it.
        self.mu = nn.Sequential(*list(self.mu)[:-1])
        self.num_actuators = get_action_dim(self.action_space)
        self.head_options = head_options

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(head_options=self.head_options)
        return data


class ParamTanhActor(_HeadActor):
    """TD3/DDPG actor whose action is ``tanh(k * x - k * x0)`` with learned ``k`` and ``x0`` per actuator.

    :param observation_space: Observation space
    :param action_space: Action space (a ``Box`` with finite bounds)
    :param net_arch: Hidden layer sizes of the trunk
    :param features_extractor: Network to extract features
    :param features_dim: Number of features
    :param activation_fn: Activation function of the hidden layers
    :param normalize_images: Whether to divide images by 255
    :param head_options: The head's options (a parameterised :class:`~sb3_paramact.heads.options.HeadOptions`)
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
            normalize_images,
            head_options=head_options,
        )
        hidden_dim = net_arch[-1] if len(net_arch) > 0 else features_dim
        self.head = ParamTanh.from_options(self.num_actuators, hidden_dim, head_options)

    def _pre_action_and_branch_input(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        if self.branch_from == "pre_action":
            x = self.mu(features)
            return x, x
        hidden = features
        for layer in list(self.mu)[:-1]:
            hidden = layer(hidden)
        return self.mu[-1](hidden), hidden

    def forward(self, obs: th.Tensor) -> th.Tensor:
        features = self.extract_features(obs, self.features_extractor)
        x, branch_input = self._pre_action_and_branch_input(features)
        return self.head(x, branch_input)

    def activation_parameters(self, obs: PyTorchObs) -> tuple[th.Tensor, th.Tensor]:
        """Return the learned ``(k, x0)`` for a batch of (preprocessed) observations.

        :param obs: Observations as the actor's ``forward`` takes them
        :return: Two tensors of shape ``(batch, n_actuators)``
        """
        features = self.extract_features(obs, self.features_extractor)  # type: ignore[arg-type]
        _, branch_input = self._pre_action_and_branch_input(features)
        return self.head.activation_parameters(branch_input)


class ClassicTanhActor(_HeadActor):
    """TD3/DDPG actor with the paper's baseline head: ``x -> FC(n, n) -> tanh -> FC(n, n) -> tanh``.

    It has exactly as many parameters as a :class:`ParamTanhActor` with ``branch_from="pre_action"``.
    The arguments are :class:`ParamTanhActor`'s, with a classic ``head_options``.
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
            normalize_images,
            head_options=head_options,
        )
        self.head = ClassicTanh(self.num_actuators, weight_norm=head_options.weight_norm)

    def forward(self, obs: th.Tensor) -> th.Tensor:
        features = self.extract_features(obs, self.features_extractor)
        return self.head(self.mu(features))


class _HeadPolicy(HeadPolicyMixin, TD3Policy):
    """``TD3Policy`` whose actor (and target) is ``actor_class``, built from the policy's ``head_options``."""

    actor: _HeadActor
    actor_target: _HeadActor

    def _init_td3(
        self,
        options: HeadOptions,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None,
        activation_fn: type[nn.Module],
        features_extractor_class: type[BaseFeaturesExtractor] | None,
        features_extractor_kwargs: dict[str, Any] | None,
        normalize_images: bool,
        optimizer_class: type[th.optim.Optimizer],
        optimizer_kwargs: dict[str, Any] | None,
        n_critics: int,
        share_features_extractor: bool,
    ) -> None:
        TD3Policy.__init__(
            self,
            observation_space,
            action_space,
            lr_schedule,
            net_arch,
            activation_fn,
            self._take_head_options(options, observation_space, action_space, features_extractor_class),
            features_extractor_kwargs,
            normalize_images,
            optimizer_class,
            optimizer_kwargs,
            n_critics,
            share_features_extractor,
        )


class ParamTanhPolicy(_HeadPolicy):
    """TD3/DDPG policy whose actor ends in the parameterised activation ``tanh(k * x - k * x0)``.

    Use it as ``TD3("ParamTanhPolicy", env)`` or ``DDPG("ParamTanhPolicy", env)`` after
    ``import sb3_paramact``. The head options below go into ``policy_kwargs`` and are saved with the model.

    :param observation_space: Observation space
    :param action_space: Action space (a ``Box`` with finite bounds)
    :param lr_schedule: Learning rate schedule (could be constant)
    :param net_arch: The specification of the policy and value networks
    :param activation_fn: Activation function of the hidden layers
    :param features_extractor_class: Features extractor to use (default: ``default_features_extractor_class``)
    :param features_extractor_kwargs: Keyword arguments to pass to the features extractor
    :param normalize_images: Whether to divide images by 255
    :param optimizer_class: The optimizer to use, ``th.optim.Adam`` by default
    :param optimizer_kwargs: Additional keyword arguments, excluding the learning rate, for the optimizer
    :param n_critics: Number of critic networks to create
    :param share_features_extractor: Whether to share the features extractor between actor and critic
    :param k_range: ``(k_min, k_max)``, bounds of the slope ``k``; the paper's limits by default
    :param k_init: Slope at initialisation, where the head equals ``tanh(k_init * x)``
    :param branch_from: ``"pre_action"`` (the paper's equations) or ``"features"`` (last hidden layer)
    :param squash: ``"tanh"`` or ``"sigmoid"`` (mapped to [-1, 1])
    :param weight_norm: Weight-normalise the two branch layers
    """

    actor_class = ParamTanhActor
    actor: ParamTanhActor
    actor_target: ParamTanhActor

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] | None = None,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        n_critics: int = 2,
        share_features_extractor: bool = False,
        k_range: tuple[float, float] = DEFAULT_K_RANGE,
        k_init: float = 1.0,
        branch_from: str = "pre_action",
        squash: Squash = "tanh",
        weight_norm: bool = False,
    ) -> None:
        self._init_td3(
            HeadOptions(
                parameterised=True,
                weight_norm=weight_norm,
                k_range=k_range,
                k_init=k_init,
                branch_from=branch_from,
                squash=squash,
            ),
            observation_space,
            action_space,
            lr_schedule,
            net_arch,
            activation_fn,
            features_extractor_class,
            features_extractor_kwargs,
            normalize_images,
            optimizer_class,
            optimizer_kwargs,
            n_critics,
            share_features_extractor,
        )


class ClassicTanhPolicy(_HeadPolicy):
    """TD3/DDPG policy with the paper's baseline actor head ``x -> FC -> tanh -> FC -> tanh``.

    Same parameter count as :class:`ParamTanhPolicy` with ``branch_from="pre_action"``.

    :param observation_space: Observation space
    :param action_space: Action space (a ``Box`` with finite bounds)
    :param lr_schedule: Learning rate schedule (could be constant)
    :param net_arch: The specification of the policy and value networks
    :param activation_fn: Activation function of the hidden layers
    :param features_extractor_class: Features extractor to use (default: ``default_features_extractor_class``)
    :param features_extractor_kwargs: Keyword arguments to pass to the features extractor
    :param normalize_images: Whether to divide images by 255
    :param optimizer_class: The optimizer to use, ``th.optim.Adam`` by default
    :param optimizer_kwargs: Additional keyword arguments, excluding the learning rate, for the optimizer
    :param n_critics: Number of critic networks to create
    :param share_features_extractor: Whether to share the features extractor between actor and critic
    :param weight_norm: Weight-normalise the two head layers
    """

    actor_class = ClassicTanhActor
    actor: ClassicTanhActor
    actor_target: ClassicTanhActor

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] | None = None,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        n_critics: int = 2,
        share_features_extractor: bool = False,
        weight_norm: bool = False,
    ) -> None:
        self._init_td3(
            HeadOptions.classic(weight_norm),
            observation_space,
            action_space,
            lr_schedule,
            net_arch,
            activation_fn,
            features_extractor_class,
            features_extractor_kwargs,
            normalize_images,
            optimizer_class,
            optimizer_kwargs,
            n_critics,
            share_features_extractor,
        )


class CnnParamTanhPolicy(ParamTanhPolicy):
    """:class:`ParamTanhPolicy` for image observations (``NatureCNN`` features extractor by default)."""

    default_features_extractor_class = NatureCNN


class MultiInputParamTanhPolicy(ParamTanhPolicy):
    """:class:`ParamTanhPolicy` for ``Dict`` observations (``CombinedExtractor`` by default)."""

    default_features_extractor_class = CombinedExtractor


class CnnClassicTanhPolicy(ClassicTanhPolicy):
    """:class:`ClassicTanhPolicy` for image observations (``NatureCNN`` features extractor by default)."""

    default_features_extractor_class = NatureCNN


class MultiInputClassicTanhPolicy(ClassicTanhPolicy):
    """:class:`ClassicTanhPolicy` for ``Dict`` observations (``CombinedExtractor`` by default)."""

    default_features_extractor_class = CombinedExtractor


POLICY_ALIASES: dict[str, type[TD3Policy]] = {
    "ParamTanhPolicy": ParamTanhPolicy,
    "CnnParamTanhPolicy": CnnParamTanhPolicy,
    "MultiInputParamTanhPolicy": MultiInputParamTanhPolicy,
    "ClassicTanhPolicy": ClassicTanhPolicy,
    "CnnClassicTanhPolicy": CnnClassicTanhPolicy,
    "MultiInputClassicTanhPolicy": MultiInputClassicTanhPolicy,
}
