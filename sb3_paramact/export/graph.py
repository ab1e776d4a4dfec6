"""The exportable deterministic actor: everything between an observation and the action the env receives.

:class:`DeployedActor` is a plain ``nn.Module`` (tensors in, tensors out, no numpy, no SB3 at run time)
that reproduces ``policy.predict(obs, deterministic=True)`` for a batch of observations:

1. ``VecNormalize`` observation normalisation, when given (in float64, as numpy computes it);
2. SB3's preprocessing (``preprocess_obs``: image scaling, ``Dict`` observations), which the actor's
   ``extract_features`` applies;
3. the deterministic actor: TD3/DDPG ``actor(obs)``, or the mode of a SAC/TQC/CrossQ actor's distribution;
4. the affine map from [-1, 1] to the action bounds (``unscale_action``) and the clipping that ``predict``
   applies (the package's policies clip after unscaling; a policy without a squashed output is clipped).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.distributions import (
    DiagGaussianDistribution,
    SquashedDiagGaussianDistribution,
    StateDependentNoiseDistribution,
)
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import is_image_space, is_image_space_channels_first
from stable_baselines3.common.vec_env import VecNormalize
from stable_baselines3.sac.policies import Actor as SACActor
from stable_baselines3.td3.policies import TD3Policy
from torch import nn

from sb3_paramact.common.sb3_compat import copy_without_samples
from sb3_paramact.heads.policy import has_param_head

ACTION_OUTPUT = "action"
ACTIVATION_OUTPUTS: tuple[str, str] = ("k", "x0")


@dataclass(frozen=True)
class InputSpec:
    """One input of the exported graph.

    :param name: Input name in the ONNX graph (``obs``, or ``obs_<key>`` for a ``Dict`` observation)
    :param key: ``Dict`` key of the observation, ``None`` for a ``Box`` observation
    :param shape: Shape of one observation (the graph takes ``(batch, *shape)``)
    :param dtype: numpy dtype name of the observation space (``float32``, ``uint8``, ...)
    :param channels_last: The input is an image ``(H, W, C)`` that the graph transposes to the policy's
        ``(C, H, W)``, as ``predict`` does for an image in the env's own layout
    """

    name: str
    key: str | None
    shape: tuple[int, ...]
    dtype: str
    channels_last: bool = False


def _transposable(space: spaces.Space) -> bool:
    return isinstance(space, spaces.Box) and is_image_space(space) and is_image_space_channels_first(space)


def transposable_images(observation_space: spaces.Space) -> list[str]:
    """The inputs that ``channels_last`` takes as ``(H, W, C)``: the channel-first image spaces, by input name.

    :param observation_space: The policy's observation space
    """
    if isinstance(observation_space, spaces.Dict):
        return [spec.name for spec in input_specs(observation_space) if _transposable(observation_space[str(spec.key)])]
    return ["obs"] if _transposable(observation_space) else []


def _spec(name: str, key: str | None, space: spaces.Box, channels_last: bool) -> InputSpec:
    if channels_last and _transposable(space):
        channels, height, width = space.shape
        return InputSpec(name, key, (height, width, channels), space.dtype.name, channels_last=True)
    return InputSpec(name, key, tuple(space.shape), space.dtype.name)


def input_specs(observation_space: spaces.Space, channels_last: bool = False) -> list[InputSpec]:
    """Return the graph inputs for ``observation_space``: one for a ``Box``, one per key of a ``Dict``.

    :param observation_space: The policy's observation space
    :param channels_last: Take channel-first image observations as ``(H, W, C)`` instead
    :raises TypeError: for a space that is neither a ``Box`` nor a ``Dict`` of ``Box`` spaces
    :raises ValueError: for ``channels_last`` without a channel-first image in the space (it would do nothing)
    """
    if isinstance(observation_space, spaces.Box):
        specs = [_spec("obs", None, observation_space, channels_last)]
    elif isinstance(observation_space, spaces.Dict):
        specs = []
        for index, (key, space) in enumerate(observation_space.spaces.items()):
            if not isinstance(space, spaces.Box):
                raise TypeError(f"export supports Dict observations of Box spaces only; key {key!r} is {space!r}")
            name = f"obs_{key}" if re.fullmatch(r"\w+", key) else f"obs_{index}"
            specs.append(_spec(name, key, space, channels_last))
    else:
        raise TypeError(f"export supports Box and Dict observation spaces, got {observation_space!r}")
    if channels_last and not any(spec.channels_last for spec in specs):
        raise ValueError(
            "channels_last=True applies to image observations only (channel-first uint8 images, taken as "
            f"(H, W, C)); the observation space {observation_space} has none"
        )
    return specs


class _ObsNormalizer(nn.Module):
    """``clip((obs - mean) / sqrt(var + epsilon), -clip_obs, clip_obs)`` in float64, then float32, as VecNormalize."""

    mean: th.Tensor
    std: th.Tensor

    def __init__(self, mean: np.ndarray, var: np.ndarray, epsilon: float, clip_obs: float) -> None:
        super().__init__()
        self.register_buffer("mean", th.as_tensor(np.asarray(mean, np.float64)))
        self.register_buffer("std", th.as_tensor(np.sqrt(np.asarray(var, np.float64) + epsilon)))
        self.clip_obs = float(clip_obs)

    def forward(self, obs: th.Tensor) -> th.Tensor:
        normalized = (obs.double() - self.mean) / self.std
        return th.clamp(normalized, -self.clip_obs, self.clip_obs).float()


class _Mode(nn.Module):
    """Base of the deterministic paths: holds a CPU copy of the actor (typed ``Any``: its methods vary)."""

    actor: Any

    def __init__(self, actor: nn.Module) -> None:
        super().__init__()
        self.actor = actor


class _TD3Mode(_Mode):
    """TD3/DDPG: the actor itself is deterministic (``TD3Policy._predict`` is ``actor(obs)``)."""

    def forward(self, obs: Any) -> th.Tensor:
        return self.actor(obs)


class _GaussianMode(_Mode):
    """SAC/TQC: the mode of the actor's distribution, ``tanh(mean)`` when squashed, computed without it.

    ``actor(obs, deterministic=True)`` builds a ``torch.distributions.Normal`` (argument checks, and the
    ``broadcast_tensors`` that made SAC's ONNX export fail in SB3 issue #383) only to return its mean;
    this module returns the same tensor from ``get_action_dist_params``.
    """

    def __init__(self, actor: nn.Module, squash: bool) -> None:
        super().__init__(actor)
        self.squash = squash

    def forward(self, obs: Any) -> th.Tensor:
        mean_actions = self.actor.get_action_dist_params(obs)[0]
        return th.tanh(mean_actions) if self.squash else mean_actions


class _CustomMode(_Mode):
    """An actor that states its deterministic action itself, as ``deterministic_action(obs)``."""

    def forward(self, obs: Any) -> th.Tensor:
        return self.actor.deterministic_action(obs)


def _cpu_copy(actor: nn.Module) -> nn.Module:
    """A CPU copy of ``actor`` in eval mode (running normalisation statistics), without its last sample's state."""
    return copy_without_samples(actor).cpu().eval()


def deterministic_actor(policy: BasePolicy) -> _Mode:
    """Return a module mapping observation tensors (as ``obs_to_tensor`` makes them) to ``policy._predict(obs, True)``.

    The result works on a CPU copy of the actor; ``policy`` itself is not changed.

    - An actor with a ``deterministic_action(obs)`` method (the extension point for new actors) uses it.
    - A ``TD3Policy`` (TD3, DDPG, the package's policies) uses ``actor(obs)``.
    - SB3's SAC actor and sb3-contrib's TQC and CrossQ actors (their own ``forward`` and a Gaussian ``action_dist`` of
      SB3's classes) use the mode of that distribution; a subclass that changes either must define
      ``deterministic_action``.

    :param policy: The policy to export
    :raises TypeError: if the policy has no ``actor`` or its deterministic path is not one of the above
    """
    actor = getattr(policy, "actor", None)
    if not isinstance(actor, nn.Module):
        raise TypeError(
            f"export needs a policy with an actor network (TD3, DDPG, SAC, TQC, CrossQ), got {type(policy).__name__}"
        )
    actor = _cpu_copy(actor)
    if callable(getattr(actor, "deterministic_action", None)):
        return _CustomMode(actor)
    if isinstance(policy, TD3Policy):
        return _TD3Mode(actor)
    dist = getattr(actor, "action_dist", None)
    # Only SB3's own forward and distributions: a subclass may squash differently, and must say how.
    if type(actor).forward in _gaussian_forwards():
        if type(dist) is SquashedDiagGaussianDistribution:
            return _GaussianMode(actor, squash=True)
        if type(dist) is StateDependentNoiseDistribution:
            return _GaussianMode(actor, squash=dist.bijector is not None)
        if type(dist) is DiagGaussianDistribution:
            return _GaussianMode(actor, squash=False)
    raise TypeError(
        f"cannot export the deterministic path of {type(policy).__name__} (actor {type(actor).__name__}): it is "
        "neither a TD3Policy nor SB3's SAC/TQC/CrossQ actor with its own forward and Gaussian action_dist; give the "
        "actor a deterministic_action(obs) method returning what policy._predict(obs, deterministic=True) returns"
    )


def _gaussian_forwards() -> set[Any]:
    """The ``forward`` of SB3's SAC actor and sb3-contrib's TQC and CrossQ actors (``mean`` -> distribution -> mode)."""
    forwards: set[Any] = {SACActor.forward}
    try:
        from sb3_contrib.crossq.policies import Actor as CrossQActor
        from sb3_contrib.tqc.policies import Actor as TQCActor
    except ImportError:
        pass
    else:
        forwards.update((TQCActor.forward, CrossQActor.forward))
    return forwards


def check_finite(module: nn.Module, prefix: str = "") -> None:
    """Refuse a module whose weights or saved buffers hold NaN or inf: its actions would be NaN or saturated.

    :param module: The network to check (its ``state_dict``: parameters and persistent buffers)
    :param prefix: Put before each tensor's name in the message (``"actor."``: the name in the policy's state dict)
    :raises ValueError: naming the first non-finite tensor and how many others there are
    """
    broken = [(name, tensor) for name, tensor in module.state_dict().items() if not bool(th.isfinite(tensor).all())]
    if broken:
        name, tensor = broken[0]
        bad = int((~th.isfinite(tensor)).sum())
        others = f", and {len(broken) - 1} other tensors too" if len(broken) > 1 else ""
        raise ValueError(
            f"cannot export a model with non-finite weights: {prefix}{name} holds {bad} NaN or inf values of "
            f"{tensor.numel()}{others} (a diverged or corrupt model)"
        )


def clips_after_unscale(policy: BasePolicy) -> bool:
    """Whether ``predict`` clips the unscaled action of this squashed policy to the bounds.

    SB3's own ``unscale_action`` does not clip; the package's policies override it to clip the rounding
    error of the affine map. Any override is taken to clip (the export's check against ``predict`` would
    catch an override that does something else).
    """
    return type(policy).unscale_action is not BasePolicy.unscale_action


class DeployedActor(nn.Module):
    """The deterministic actor of ``policy`` with its preprocessing and action mapping, for export.

    ``forward(*obs)`` takes one tensor per :func:`input_specs` entry, each ``(batch, *shape)`` of the
    observation space's dtype, and returns the action ``(batch, *action_shape)`` in float32, equal to
    ``policy.predict(obs, deterministic=True)`` (on ``vec_normalize.normalize_obs(obs)`` when given);
    with ``activation_params`` it returns ``(action, k, x0)``, the learned slope and shift per actuator
    ``(batch, n_actuators)`` of a parameterised head (in the actor's pre-action units, before the map to
    the action bounds).

    :param policy: A policy of TD3, DDPG, SAC, TQC or CrossQ with a ``Box`` action space
    :param vec_normalize: The ``VecNormalize`` the model was trained with; its observation statistics are
        baked into the graph (reward normalisation is not involved in acting)
    :param activation_params: Also output ``k`` and ``x0`` (needs a parameterised head)
    :param channels_last: Take image observations as ``(H, W, C)``, the layout of an env that SB3 wrapped
        in ``VecTransposeImage``, and transpose them in the graph (``predict`` accepts both layouts)
    :raises TypeError: for an unsupported policy, observation or action space
    :raises ValueError: for ``activation_params`` without a parameterised head, a ``VecNormalize``
        whose statistics do not fit the observation space, ``channels_last`` without image observations, or
        non-finite weights in the actor
    """

    low: th.Tensor
    high: th.Tensor
    span: th.Tensor

    def __init__(
        self,
        policy: BasePolicy,
        vec_normalize: VecNormalize | None = None,
        activation_params: bool = False,
        channels_last: bool = False,
    ) -> None:
        super().__init__()
        action_space = policy.action_space
        if not isinstance(action_space, spaces.Box):
            raise TypeError(f"export supports Box action spaces only, got {action_space!r}")
        self.specs = input_specs(policy.observation_space, channels_last)
        self.mode = deterministic_actor(policy)
        check_finite(self.mode.actor, prefix="actor.")
        self.activation_params = bool(activation_params)
        if self.activation_params and not has_param_head(self.mode.actor):
            raise ValueError(
                f"activation_params=True needs an actor with a parameterised head; {type(policy).__name__} has none"
            )
        self.action_shape = tuple(action_space.shape)
        self.squash_output = bool(policy.squash_output)
        self.clip = clips_after_unscale(policy) if self.squash_output else True
        low, high = action_space.low, action_space.high
        self.register_buffer("low", th.as_tensor(low))
        self.register_buffer("high", th.as_tensor(high))
        # numpy computes high - low in the bounds' dtype on every call; the same float32 constant here.
        self.register_buffer("span", th.as_tensor(high - low))
        self.normalizers = nn.ModuleDict(_normalizers(vec_normalize, policy.observation_space, self.specs))

    def _observation(self, tensors: Sequence[th.Tensor]) -> th.Tensor | dict[str, th.Tensor]:
        if len(tensors) != len(self.specs):
            raise ValueError(f"expected {len(self.specs)} observation tensors, got {len(tensors)}")
        obs = {}
        for spec, tensor in zip(self.specs, tensors):
            # VecNormalize sits below VecTransposeImage, so it sees (and its statistics have) the input layout.
            if spec.name in self.normalizers:
                tensor = self.normalizers[spec.name](tensor)
            obs[spec.name] = tensor.permute(0, 3, 1, 2) if spec.channels_last else tensor
        if self.specs[0].key is None:
            return obs[self.specs[0].name]
        return {str(spec.key): obs[spec.name] for spec in self.specs}

    def forward(self, *tensors: th.Tensor) -> th.Tensor | tuple[th.Tensor, th.Tensor, th.Tensor]:
        obs = self._observation(tensors)
        actions = self.mode(obs).reshape((-1, *self.action_shape))
        if self.squash_output:
            # BasePolicy.unscale_action, term by term: low + (0.5 * (scaled + 1.0) * (high - low)).
            actions = self.low + (0.5 * (actions + 1.0) * self.span)
        if self.clip:
            actions = th.clamp(actions, self.low, self.high)
        if not self.activation_params:
            return actions
        k, x0 = self.mode.actor.activation_parameters(obs)
        return actions, k, x0

    @property
    def output_names(self) -> list[str]:
        """Names of the outputs: ``action``, then ``k`` and ``x0`` with ``activation_params``."""
        return [ACTION_OUTPUT, *(ACTIVATION_OUTPUTS if self.activation_params else ())]

    def example_inputs(self, batch_size: int = 2, seed: int = 0) -> tuple[th.Tensor, ...]:
        """Random observations of the right shapes and dtypes, one tensor per input.

        :param batch_size: Batch size
        :param seed: Seed of the generator
        """
        rng = np.random.default_rng(seed)
        tensors = []
        for spec in self.specs:
            shape = (batch_size, *spec.shape)
            if np.issubdtype(np.dtype(spec.dtype), np.integer):
                array = rng.integers(0, 256, size=shape).astype(spec.dtype)
            else:
                array = rng.standard_normal(shape).astype(spec.dtype)
            tensors.append(th.as_tensor(array))
        return tuple(tensors)


def _normalizers(
    vec_normalize: VecNormalize | None, observation_space: spaces.Space, specs: list[InputSpec]
) -> dict[str, _ObsNormalizer]:
    if vec_normalize is None:
        return {}
    if not isinstance(vec_normalize, VecNormalize):
        raise TypeError(f"vec_normalize must be a stable_baselines3 VecNormalize or None, got {type(vec_normalize)}")
    if not vec_normalize.norm_obs:
        return {}
    normalizers = {}
    rms: Any
    for spec in specs:
        if spec.key is None:
            rms = vec_normalize.obs_rms
        elif spec.key in (vec_normalize.norm_obs_keys or []):
            rms = vec_normalize.obs_rms[spec.key]
        else:
            continue
        if tuple(np.shape(rms.mean)) != spec.shape:
            raise ValueError(
                f"vec_normalize's statistics have shape {np.shape(rms.mean)} but the observation "
                f"{spec.name!r} has shape {spec.shape}: not the VecNormalize of this model"
            )
        normalizers[spec.name] = _ObsNormalizer(rms.mean, rms.var, vec_normalize.epsilon, vec_normalize.clip_obs)
    if isinstance(observation_space, spaces.Dict) and isinstance(vec_normalize.obs_rms, dict):
        unknown = set(vec_normalize.obs_rms) - {spec.key for spec in specs}
        if unknown:
            raise ValueError(f"vec_normalize normalises keys {sorted(unknown)} that the observation space lacks")
    return normalizers
