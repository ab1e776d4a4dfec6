"""What the head policies and actors of every family (TD3/DDPG, SAC, TQC) share, and the spaces they accept."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, CombinedExtractor, FlattenExtractor, NatureCNN
from stable_baselines3.common.type_aliases import Schedule
from torch import nn

from sb3_paramact.heads.layers import ClassicTanh, ParamTanh
from sb3_paramact.heads.layout import upgrade_optimizer_on_load
from sb3_paramact.heads.options import DEFAULT_K_RANGE, HEAD_VARIANTS, HeadOptions, Squash

if TYPE_CHECKING:
    _PolicyBase = BasePolicy
else:
    _PolicyBase = object


def has_param_head(actor: object) -> bool:
    """Whether ``actor`` has a parameterised head: ``activation_parameters(obs) -> (k, x0)`` and ``k_range``.

    The one test every module uses (callback, experiments, examples), so that any actor with these
    members, not only the package's, is treated as parameterised.
    """
    return callable(getattr(actor, "activation_parameters", None)) and hasattr(actor, "k_range")


def check_action_space(action_space: spaces.Space) -> spaces.Box:
    """Return ``action_space`` if it is a ``Box`` of at least one dimension with finite bounds, ``low < high``.

    :raises TypeError: for any other kind of space.
    :raises ValueError: for a ``Box`` with no dimension, an infinite or NaN bound, or ``low >= high`` in a dimension
        (SB3's ``scale_action`` divides by ``high - low``: NaN actions where they are equal).
    """
    if not isinstance(action_space, spaces.Box):
        raise TypeError(f"action_space must be a gymnasium.spaces.Box, got {action_space!r}")
    if action_space.low.size == 0:
        raise ValueError(f"action_space must have at least one dimension, got {action_space!r}")
    low, high = action_space.low, action_space.high
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        raise ValueError(f"action_space must have finite bounds, got low={low}, high={high}")
    bad = np.argwhere(~(low < high))
    if bad.size:
        where = bad[:, 0].tolist() if low.ndim == 1 else [tuple(index) for index in bad.tolist()]
        raise ValueError(
            f"action_space must have low < high in every dimension, got low={low.tolist()}, high={high.tolist()} "
            f"(low >= high in dimensions {where})"
        )
    return action_space


def check_net_arch(net_arch: Any) -> None:
    """Refuse a ``net_arch`` that SB3 would build into a constant actor or fail on with a torch error.

    :param net_arch: None (the family's default), a list of hidden layer sizes (ints >= 1; ``[]``: no hidden
        layer), or ``{"pi": [...], "qf": [...]}`` for the actor and the critic
    :raises ValueError: for anything else (a size of 0 gives an actor whose action is constant)
    """

    def sizes(layers: Any) -> bool:
        return isinstance(layers, list | tuple) and all(
            isinstance(size, int | np.integer) and not isinstance(size, bool) and size >= 1 for size in layers
        )

    if net_arch is None or (isinstance(net_arch, list) and sizes(net_arch)):
        return
    if isinstance(net_arch, dict) and set(net_arch) == {"pi", "qf"} and all(sizes(v) for v in net_arch.values()):
        return
    raise ValueError(
        "net_arch must be a list of hidden layer sizes (ints >= 1) such as [64, 64], or "
        f"dict(pi=[sizes], qf=[sizes]) for the actor and the critic, got {net_arch!r}"
    )


def check_observation_space(
    policy: object, observation_space: spaces.Space, features_extractor_class: type[BaseFeaturesExtractor]
) -> None:
    """Refuse ``Dict`` observations for a policy whose features extractor cannot take them, as SB3 does.

    SB3 refuses ``MlpPolicy`` and ``CnnPolicy`` on a ``Dict`` space (by name, in ``BaseAlgorithm``); the
    package's Mlp and Cnn forms would otherwise build and then fail at the first step. A custom features
    extractor is trusted.

    :param policy: The policy being built (with ``head_options``)
    :param observation_space: Its observation space
    :param features_extractor_class: The features extractor it will use
    :raises ValueError: for a ``Dict`` space with ``FlattenExtractor`` or ``NatureCNN``, naming the MultiInput form
    """
    if not isinstance(observation_space, spaces.Dict) or not issubclass(
        features_extractor_class, (FlattenExtractor, NatureCNN)
    ):
        return
    options = getattr(policy, "head_options", HeadOptions())
    multi_input = "MultiInput" + HEAD_VARIANTS[options.variant]
    raise ValueError(
        f"You must use `{multi_input}` when working with dict observation space, not {type(policy).__name__}"
    )


class HeadOptionAttributes:
    """A head policy's or actor's ``head_options`` as attributes.

    ``k_range``, ``k_init``, ``branch_from`` and ``squash`` exist only with a parameterised head (so
    :func:`has_param_head` tells the two apart); ``weight_norm`` with both.
    """

    head_options: HeadOptions

    def _param_option(self, name: str) -> Any:
        if not self.head_options.parameterised:
            raise AttributeError(f"{type(self).__name__} has a classic head, which has no {name}")
        return getattr(self.head_options, name)

    @property
    def weight_norm(self) -> bool:
        return self.head_options.weight_norm

    @property
    def k_range(self) -> tuple[float, float]:
        return self._param_option("k_range")  # type: ignore[no-any-return]

    @property
    def k_init(self) -> float:
        return self._param_option("k_init")  # type: ignore[no-any-return]

    @property
    def branch_from(self) -> str:
        return self._param_option("branch_from")  # type: ignore[no-any-return]

    @property
    def squash(self) -> str:
        return self._param_option("squash")  # type: ignore[no-any-return]

    @property
    def learned(self) -> str:
        return self._param_option("learned")  # type: ignore[no-any-return]


class HeadPolicyMixin(HeadOptionAttributes, _PolicyBase):
    """A mixin placed before SB3's ``TD3Policy``, ``SACPolicy`` or sb3-contrib's ``TQCPolicy``.

    Those build the actor inside ``__init__`` (through :meth:`make_actor`), so a subclass calls
    :meth:`_take_head_options` before their ``__init__``. The mixin passes the options to the actor, saves
    them with the policy (as ``policy_kwargs`` entries), upgrades optimizer states saved with the layout-1
    heads, and keeps actions inside the bounds.
    """

    actor_class: ClassVar[type[nn.Module]]
    #: The features extractor used when ``features_extractor_class`` is not given.
    default_features_extractor_class: ClassVar[type[BaseFeaturesExtractor]] = FlattenExtractor
    #: The head's options, validated once, passed to the actor (and its target) and saved with the policy.
    head_options: HeadOptions
    actor_kwargs: dict[str, Any]
    actor: Any  # the family's actor (TD3's or SAC's), with its optimizer

    def _take_head_options(
        self,
        options: HeadOptions,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        features_extractor_class: type[BaseFeaturesExtractor] | None,
        net_arch: Any = None,
    ) -> type[BaseFeaturesExtractor]:
        """Keep ``options``, check the spaces and ``net_arch``; return the features extractor class to use."""
        check_action_space(action_space)
        check_net_arch(net_arch)
        self.head_options = options
        features_extractor_class = features_extractor_class or self.default_features_extractor_class
        check_observation_space(self, observation_space, features_extractor_class)
        return features_extractor_class

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> Any:
        actor_kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        return self.actor_class(**actor_kwargs, head_options=self.head_options).to(self.device)

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)  # type: ignore[misc]
        upgrade_optimizer_on_load(self.actor.optimizer, self.actor)  # files saved with the layout-1 heads

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(self.head_options.policy_kwargs())
        return data

    def unscale_action(self, scaled_action: np.ndarray) -> np.ndarray:
        """Map from [-1, 1] to the action bounds, clipping the rounding error of the affine map."""
        assert isinstance(self.action_space, spaces.Box)
        action = super().unscale_action(scaled_action)
        return np.clip(action, self.action_space.low, self.action_space.high)


class ParamHeadPolicy(HeadPolicyMixin):
    """The constructor of every family's ParamTanh policy: placed before ``TD3Policy``, ``SACPolicy`` or ``TQCPolicy``.

    The family's policy sets ``actor_class``; the head options are checked once, here, into ``head_options``.

    :param observation_space: Observation space
    :param action_space: Action space (a ``Box`` of at least one dimension with finite bounds, ``low < high``)
    :param lr_schedule: Learning rate schedule (could be constant)
    :param net_arch: The specification of the policy and value networks (see :func:`check_net_arch`)
    :param k_range: ``(k_min, k_max)``, bounds of the slope ``k``; the paper's limits by default
    :param k_init: Slope at initialisation (1: the actor is SB3's own at initialisation)
    :param branch_from: ``"pre_action"`` (the Gaussian mean) or ``"features"`` (last hidden layer)
    :param squash: ``"tanh"`` or ``"sigmoid"`` (mapped to [-1, 1])
    :param weight_norm: Weight-normalise the two branch layers
    :param learned: ``"both"``, ``"slope"`` (``x0 = 0``) or ``"shift"`` (``k = k_init``): the head taken apart
    :param kwargs: The family's SB3 policy's other arguments (``activation_fn``, ``features_extractor_class``, ...)
    """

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
        learned: str = "both",
        **kwargs: Any,
    ) -> None:
        options = HeadOptions(
            weight_norm=weight_norm,
            k_range=k_range,
            k_init=k_init,
            branch_from=branch_from,
            squash=squash,
            learned=learned,
        )
        kwargs["features_extractor_class"] = self._take_head_options(
            options, observation_space, action_space, kwargs.get("features_extractor_class"), net_arch
        )
        super().__init__(observation_space, action_space, lr_schedule, net_arch, **kwargs)  # type: ignore[call-arg]


class ClassicHeadPolicy(HeadPolicyMixin):
    """The constructor of every family's classic-head policy: placed before the family's SB3 policy.

    :param observation_space: Observation space
    :param action_space: Action space (a ``Box`` of at least one dimension with finite bounds, ``low < high``)
    :param lr_schedule: Learning rate schedule (could be constant)
    :param net_arch: The specification of the policy and value networks (see :func:`check_net_arch`)
    :param weight_norm: Weight-normalise the two head layers
    :param kwargs: The family's SB3 policy's other arguments
    """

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
        kwargs["features_extractor_class"] = self._take_head_options(
            HeadOptions.classic(weight_norm),
            observation_space,
            action_space,
            kwargs.get("features_extractor_class"),
            net_arch,
        )
        super().__init__(observation_space, action_space, lr_schedule, net_arch, **kwargs)  # type: ignore[call-arg]


class HeadActorMixin(HeadOptionAttributes):
    """What the actors of every family do with their ``head_options``: check that they fit the actor's head."""

    #: Whether the actor's head is the parameterised one; its ``head_options`` must say the same.
    parameterised: ClassVar[bool]

    num_actuators: int
    net_arch: list[int]
    features_dim: int

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        *args: Any,
        head_options: HeadOptions,
        **kwargs: Any,
    ) -> None:
        """The family's SB3 actor (its arguments), fitted to the head, then the head of ``head_options``."""
        self._check_variant(head_options)
        super().__init__(observation_space, check_action_space(action_space), *args, **kwargs)  # type: ignore[call-arg]
        self.num_actuators = get_action_dim(action_space)
        self.head_options = head_options
        self._fit_to_head()
        self.head = self._make_head(self.net_arch[-1] if len(self.net_arch) > 0 else self.features_dim)

    def _fit_to_head(self) -> None:
        """What the family's actor changes in SB3's before the head is built (its last tanh, its distribution)."""

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()  # type: ignore[misc]
        data.update(head_options=self.head_options)
        return data  # type: ignore[no-any-return]

    def _make_head(self, hidden_dim: int) -> nn.Module:
        """The action head of ``head_options``, for a trunk whose last hidden layer has ``hidden_dim`` units."""
        if self.head_options.parameterised:
            return ParamTanh.from_options(self.num_actuators, hidden_dim, self.head_options)
        return ClassicTanh(self.num_actuators, weight_norm=self.head_options.weight_norm)

    def _check_variant(self, head_options: HeadOptions) -> None:
        if not isinstance(head_options, HeadOptions) or head_options.parameterised != self.parameterised:
            kind = "a parameterised" if self.parameterised else "a classic"
            raise TypeError(f"{type(self).__name__} needs {kind} HeadOptions, got {head_options!r}")


_FORMS: dict[str, type[BaseFeaturesExtractor]] = {"Cnn": NatureCNN, "MultiInput": CombinedExtractor}


def observation_forms(
    param_policy: type[Any], classic_policy: type[Any], prefixes: tuple[str, ...] = ("Cnn", "MultiInput")
) -> dict[str, Any]:
    """The policy names of a family: the Mlp forms given, and their Cnn and MultiInput forms made here.

    Each made form is a subclass whose only change is its default features extractor (``NatureCNN`` for
    images, ``CombinedExtractor`` for ``Dict`` observations), named ``Cnn<Class>``/``MultiInput<Class>`` in the
    module of its base, where the caller binds it, so that saved models name it as any class.

    :param param_policy: The family's ``ParamTanh`` policy (``ParamTanhPolicy``, ``ParamTanhSACPolicy``, ...)
    :param classic_policy: The family's classic-head policy
    :param prefixes: The forms to make, among ``"Cnn"`` and ``"MultiInput"`` (all six names by default)
    :return: Registered name (``"ParamTanhPolicy"``, ``"CnnParamTanhPolicy"``, ...) -> class
    """
    aliases: dict[str, Any] = {}
    for variant, base in (("param", param_policy), ("classic", classic_policy)):
        name = HEAD_VARIANTS[variant]
        aliases[name] = base
        for prefix in prefixes:
            extractor = _FORMS[prefix]
            form_name = f"{prefix}{base.__name__}"
            doc = f":class:`{base.__name__}` with ``{extractor.__name__}`` as its default features extractor."
            attributes = {"__doc__": doc, "__module__": base.__module__, "__qualname__": form_name,
                          "default_features_extractor_class": extractor}  # fmt: skip
            aliases[f"{prefix}{name}"] = type(form_name, (base,), attributes)
    order = [
        f"{prefix}{HEAD_VARIANTS[v]}"
        for v in ("param", "classic")
        for prefix in ("", *_FORMS)
        if prefix in ("", *prefixes)
    ]
    return {name: aliases[name] for name in order}
