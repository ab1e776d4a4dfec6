"""TD3/DDPG actors and policies whose last activation is the parameterised tanh or the classic baseline."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, CombinedExtractor, FlattenExtractor, NatureCNN
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.td3.policies import Actor, TD3Policy
from torch import nn

from sb3_paramact.layers import SQUASHES, ClassicTanh, ParamTanh, Squash, check_k_range
from sb3_paramact.layout import upgrade_optimizer_on_load

BRANCH_FROM: tuple[str, ...] = ("pre_action", "features")
#: Variant name (``compare``, ``adapt``, the registry) -> the policy name registered by ``import sb3_paramact``.
VARIANTS: dict[str, str] = {"param": "ParamTanhPolicy", "classic": "ClassicTanhPolicy"}


def has_param_head(actor: object) -> bool:
    """Whether ``actor`` has a parameterised head: ``activation_parameters(obs) -> (k, x0)`` and ``k_range``.

    The one test every module uses (callback, experiments, examples), so that any actor with these
    members, not only :class:`ParamTanhActor`, is treated as parameterised.
    """
    return callable(getattr(actor, "activation_parameters", None)) and hasattr(actor, "k_range")


def check_action_space(action_space: spaces.Space) -> spaces.Box:
    """Return ``action_space`` if it is a ``Box`` with finite bounds.

    :raises TypeError: for any other kind of space.
    :raises ValueError: for a ``Box`` with an infinite or NaN bound.
    """
    if not isinstance(action_space, spaces.Box):
        raise TypeError(f"action_space must be a gymnasium.spaces.Box, got {action_space!r}")
    if not (np.all(np.isfinite(action_space.low)) and np.all(np.isfinite(action_space.high))):
        raise ValueError(f"action_space must have finite bounds, got low={action_space.low}, high={action_space.high}")
    return action_space


def check_observation_space(
    policy: object, observation_space: spaces.Space, features_extractor_class: type[BaseFeaturesExtractor]
) -> None:
    """Refuse ``Dict`` observations for a policy whose features extractor cannot take them, as SB3 does.

    SB3 refuses ``MlpPolicy`` and ``CnnPolicy`` on a ``Dict`` space (by name, in ``BaseAlgorithm``); the
    package's Mlp and Cnn forms would otherwise build and then fail at the first step. A custom features
    extractor is trusted.

    :param policy: The policy being built (an instance of a head policy, with ``actor_class``)
    :param observation_space: Its observation space
    :param features_extractor_class: The features extractor it will use
    :raises ValueError: for a ``Dict`` space with ``FlattenExtractor`` or ``NatureCNN``, naming the MultiInput form
    """
    if not isinstance(observation_space, spaces.Dict) or not issubclass(
        features_extractor_class, (FlattenExtractor, NatureCNN)
    ):
        return
    param = callable(getattr(getattr(policy, "actor_class", None), "activation_parameters", None))
    multi_input = "MultiInput" + VARIANTS["param" if param else "classic"]
    raise ValueError(
        f"You must use `{multi_input}` when working with dict observation space, not {type(policy).__name__}"
    )


class _HeadActor(Actor):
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
    ) -> None:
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


class ParamTanhActor(_HeadActor):
    """TD3/DDPG actor whose action is ``tanh(k * x - k * x0)`` with learned ``k`` and ``x0`` per actuator.

    :param observation_space: Observation space
    :param action_space: Action space (a ``Box`` with finite bounds)
    :param net_arch: Hidden layer sizes of the trunk
    :param features_extractor: Network to extract features
    :param features_dim: Number of features
    :param activation_fn: Activation function of the hidden layers
    :param normalize_images: Whether to divide images by 255
    :param k_range: ``(k_min, k_max)``, bounds of the slope ``k``
    :param k_init: Slope at initialisation, where the head equals ``tanh(k_init * x)``
    :param branch_from: ``"pre_action"`` (the paper's equations: the branches read ``x``) or
        ``"features"`` (they read the last hidden layer)
    :param squash: ``"tanh"`` or ``"sigmoid"`` (mapped to [-1, 1])
    :param weight_norm: Weight-normalise the two branch layers
    """

    head: ParamTanh

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        net_arch: list[int],
        features_extractor: nn.Module,
        features_dim: int,
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_images: bool = True,
        k_range: tuple[float, float] = (0.1, 25.0),
        k_init: float = 1.0,
        branch_from: str = "pre_action",
        squash: Squash = "tanh",
        weight_norm: bool = False,
    ) -> None:
        check_branch_from(branch_from)
        check_weight_norm(weight_norm)
        super().__init__(
            observation_space, action_space, net_arch, features_extractor, features_dim, activation_fn, normalize_images
        )
        hidden_dim = net_arch[-1] if len(net_arch) > 0 else features_dim
        # The head validates k_range, k_init and squash (once, where they are used).
        self.head = ParamTanh(
            self.num_actuators,
            branch_features=self.num_actuators if branch_from == "pre_action" else hidden_dim,
            k_range=k_range,
            k_init=k_init,
            squash=squash,
            weight_norm=weight_norm,
        )
        self.k_range = (self.head.k_min, self.head.k_max)
        self.k_init = self.head.k_init
        self.branch_from = branch_from
        self.squash = squash
        self.weight_norm = weight_norm

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            k_range=self.k_range,
            k_init=self.k_init,
            branch_from=self.branch_from,
            squash=self.squash,
            weight_norm=self.weight_norm,
        )
        return data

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

    :param observation_space: Observation space
    :param action_space: Action space (a ``Box`` with finite bounds)
    :param net_arch: Hidden layer sizes of the trunk
    :param features_extractor: Network to extract features
    :param features_dim: Number of features
    :param activation_fn: Activation function of the hidden layers
    :param normalize_images: Whether to divide images by 255
    :param weight_norm: Weight-normalise the two head layers
    """

    head: ClassicTanh

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        net_arch: list[int],
        features_extractor: nn.Module,
        features_dim: int,
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_images: bool = True,
        weight_norm: bool = False,
    ) -> None:
        check_weight_norm(weight_norm)
        super().__init__(
            observation_space, action_space, net_arch, features_extractor, features_dim, activation_fn, normalize_images
        )
        self.weight_norm = weight_norm
        self.head = ClassicTanh(self.num_actuators, weight_norm=weight_norm)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(weight_norm=self.weight_norm)
        return data

    def forward(self, obs: th.Tensor) -> th.Tensor:
        features = self.extract_features(obs, self.features_extractor)
        return self.head(self.mu(features))


def check_weight_norm(weight_norm: bool) -> None:
    """:raises TypeError: unless ``weight_norm`` is a bool."""
    if not isinstance(weight_norm, bool):
        raise TypeError(f"weight_norm must be True or False, got {weight_norm!r}")


def check_branch_from(branch_from: str) -> None:
    """:raises ValueError: unless ``branch_from`` is one of :data:`BRANCH_FROM`."""
    if branch_from not in BRANCH_FROM:
        raise ValueError(f"branch_from must be one of {BRANCH_FROM}, got {branch_from!r}")


def check_head_options(
    k_range: tuple[float, float], k_init: float, branch_from: str, squash: str, weight_norm: bool
) -> tuple[float, float]:
    """Validate all options of the parameterised head without building it; return ``k_range`` as two floats.

    For callers that check a configuration up front; building a :class:`ParamTanhActor` checks the same.
    """
    k_range = check_k_range(k_range, k_init)
    check_branch_from(branch_from)
    if squash not in SQUASHES:
        raise ValueError(f"squash must be one of {SQUASHES}, got {squash!r}")
    check_weight_norm(weight_norm)
    return k_range


class _HeadPolicy(TD3Policy):
    """``TD3Policy`` whose actor (and target) is ``actor_class``; also keeps actions inside the bounds."""

    actor_class: ClassVar[type[_HeadActor]]
    #: The features extractor used when ``features_extractor_class`` is not given.
    default_features_extractor_class: ClassVar[type[BaseFeaturesExtractor]] = FlattenExtractor
    actor: _HeadActor
    actor_target: _HeadActor

    def _head_kwargs(self) -> dict[str, Any]:
        raise NotImplementedError

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> _HeadActor:
        actor_kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        return self.actor_class(**actor_kwargs, **self._head_kwargs()).to(self.device)

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        upgrade_optimizer_on_load(self.actor.optimizer, self.actor)  # files saved with the layout-1 heads

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(self._head_kwargs())
        return data

    def unscale_action(self, scaled_action: np.ndarray) -> np.ndarray:
        """Map from [-1, 1] to the action bounds, clipping the rounding error of the affine map."""
        assert isinstance(self.action_space, spaces.Box)
        action = super().unscale_action(scaled_action)
        return np.clip(action, self.action_space.low, self.action_space.high)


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
        k_range: tuple[float, float] = (0.1, 25.0),
        k_init: float = 1.0,
        branch_from: str = "pre_action",
        squash: Squash = "tanh",
        weight_norm: bool = False,
    ) -> None:
        check_action_space(action_space)
        # SB3 builds the actor inside TD3Policy.__init__, so the head options must exist before it; the
        # actor's head validates them, and the policy keeps the values the head settled on.
        self.k_range = k_range
        self.k_init = k_init
        self.branch_from = branch_from
        self.squash = squash
        self.weight_norm = weight_norm
        features_extractor_class = features_extractor_class or self.default_features_extractor_class
        check_observation_space(self, observation_space, features_extractor_class)
        super().__init__(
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
        self.k_range, self.k_init = self.actor.k_range, self.actor.k_init

    def _head_kwargs(self) -> dict[str, Any]:
        return dict(
            k_range=self.k_range,
            k_init=self.k_init,
            branch_from=self.branch_from,
            squash=self.squash,
            weight_norm=self.weight_norm,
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
        check_action_space(action_space)
        check_weight_norm(weight_norm)
        self.weight_norm = weight_norm
        features_extractor_class = features_extractor_class or self.default_features_extractor_class
        check_observation_space(self, observation_space, features_extractor_class)
        super().__init__(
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

    def _head_kwargs(self) -> dict[str, Any]:
        return dict(weight_norm=self.weight_norm)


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
