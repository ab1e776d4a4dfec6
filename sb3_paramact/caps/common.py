"""What every CAPS algorithm shares: the defaults, the distance, the nearby observations and the mixin.

Torch and SB3 only; the algorithms are in ``td3.py``, ``sac.py`` and ``tqc.py``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import NStepReplayBuffer
from stable_baselines3.common.type_aliases import PyTorchObs

CAPS_DEFAULTS: dict[str, float] = {
    "caps_temporal_weight": 1.0,
    "caps_spatial_weight": 1.0,
    "caps_spatial_std": 0.05,
}
"""Default ``lambda_T``, ``lambda_S`` and ``sigma_S`` (docs/caps.md gives their source)."""

CAPS_LOG_KEYS: tuple[str, str] = ("train/caps_temporal", "train/caps_spatial")
"""Logger keys of the unweighted ``L_T`` and ``L_S`` (means over the actor updates of one ``train`` call)."""


def mean_action_distance(actions: th.Tensor, other_actions: th.Tensor) -> th.Tensor:
    """Mean over the batch of the Euclidean distance between paired actions: CAPS's ``D``.

    :param actions: Actions, shape ``(batch, n_actions)``
    :param other_actions: Actions to compare with, same shape
    :return: A 0-d tensor, ``mean_i ||actions[i] - other_actions[i]||_2``
    """
    if actions.shape != other_actions.shape:
        raise ValueError(
            f"actions must have the same shape, got {tuple(actions.shape)} and {tuple(other_actions.shape)}"
        )
    # vector_norm's gradient at a zero difference is 0 (not NaN), so identical actions are safe.
    return th.linalg.vector_norm(actions - other_actions, ord=2, dim=-1).mean()


def perturb_observations(observations: PyTorchObs, observation_space: spaces.Space, std: float) -> PyTorchObs:
    """Draw CAPS's nearby observations ``s~ ~ N(s, std^2)`` from torch's global generator.

    Noise is added to every ``Box`` part of the observation, in the units the replay buffer returns
    (normalised ones under ``VecNormalize``; raw 0..255 pixel values for images, cast to float); other
    parts (``Discrete``, ``MultiBinary``, ...) are left as they are.

    :param observations: A batch of observations (a tensor, or a dict of tensors for a ``Dict`` space)
    :param observation_space: The model's observation space
    :param std: Standard deviation of the noise, in observation units
    """
    if isinstance(observation_space, spaces.Dict):
        assert isinstance(observations, dict)
        return {
            key: perturb_observations(value, observation_space[key], std)  # type: ignore[misc]
            for key, value in observations.items()
        }
    assert isinstance(observations, th.Tensor)
    if not isinstance(observation_space, spaces.Box):
        return observations
    observations = observations.float()
    return observations + std * th.randn_like(observations)


def _check_caps_argument(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a number, got {value!r}")
    positive = name == "caps_spatial_std"
    if not math.isfinite(value) or value < 0 or (positive and value == 0):
        raise ValueError(f"{name} must be a finite number {'> 0' if positive else '>= 0'}, got {value!r}")
    return float(value)


def check_caps_arguments(settings: Mapping[str, Any]) -> None:
    """Check the CAPS arguments present in ``settings``: weights finite and ``>= 0``, ``caps_spatial_std > 0``.

    :param settings: Constructor arguments or registry settings; other keys are ignored
    :raises TypeError: naming the first argument that is not a number
    :raises ValueError: naming the first argument out of range
    """
    for name in CAPS_DEFAULTS:
        if name in settings:
            _check_caps_argument(name, settings[name])


if TYPE_CHECKING:
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm as _MixinBase
else:
    _MixinBase = object


class CAPSMixin(_MixinBase):
    """The CAPS arguments and losses, for an off-policy algorithm that lists it before its SB3 class.

    A subclass defines :meth:`_caps_actions` (the deterministic action ``pi(s)`` in [-1, 1]) and adds
    :meth:`_caps_penalty` to its actor loss in its own ``train``.

    :param caps_temporal_weight: ``lambda_T``, weight of the temporal loss ``L_T`` (``>= 0``; 0 turns it off)
    :param caps_spatial_weight: ``lambda_S``, weight of the spatial loss ``L_S`` (``>= 0``; 0 turns it off)
    :param caps_spatial_std: ``sigma_S``, standard deviation of the nearby observations ``s~`` around ``s``,
        in observation units (``> 0``)
    """

    caps_temporal_weight: float
    caps_spatial_weight: float
    caps_spatial_std: float

    def __init__(
        self,
        *args: Any,
        caps_temporal_weight: float = CAPS_DEFAULTS["caps_temporal_weight"],
        caps_spatial_weight: float = CAPS_DEFAULTS["caps_spatial_weight"],
        caps_spatial_std: float = CAPS_DEFAULTS["caps_spatial_std"],
        **kwargs: Any,
    ) -> None:
        # Checked and set before the parent builds anything, so that a bad value fails early.
        self.caps_temporal_weight = _check_caps_argument("caps_temporal_weight", caps_temporal_weight)
        self.caps_spatial_weight = _check_caps_argument("caps_spatial_weight", caps_spatial_weight)
        self.caps_spatial_std = _check_caps_argument("caps_spatial_std", caps_spatial_std)
        super().__init__(*args, **kwargs)

    def _setup_model(self) -> None:
        super()._setup_model()
        if self.caps_temporal_weight > 0 and isinstance(self.replay_buffer, NStepReplayBuffer):
            raise ValueError(
                "caps_temporal_weight > 0 needs consecutive observations, but n-step returns "
                f"(n_steps={self.n_steps}, {type(self.replay_buffer).__name__}) give s_(t+n) as the next "
                "observation; use n_steps=1 or caps_temporal_weight=0"
            )

    @property
    def caps_active(self) -> bool:
        """Whether either CAPS term has a weight above 0 (if not, training is the plain algorithm's)."""
        return self.caps_temporal_weight > 0 or self.caps_spatial_weight > 0

    def _caps_actions(self, observations: PyTorchObs) -> th.Tensor:
        """The deterministic action ``pi(s)`` in [-1, 1] that CAPS smooths."""
        raise NotImplementedError

    def caps_losses(
        self, observations: PyTorchObs, next_observations: PyTorchObs, actions: th.Tensor | None = None
    ) -> tuple[th.Tensor | None, th.Tensor | None]:
        """Return the unweighted ``(L_T, L_S)`` of a batch, None for a term whose weight is 0.

        :param observations: Observations ``s_t`` of the batch
        :param next_observations: Next observations ``s_{t+1}`` of the same transitions
        :param actions: ``pi(observations)`` if already computed (reused with its graph)
        """
        if actions is None:
            actions = self._caps_actions(observations)
        temporal = spatial = None
        if self.caps_temporal_weight > 0:
            temporal = mean_action_distance(actions, self._caps_actions(next_observations))
        if self.caps_spatial_weight > 0:
            nearby = perturb_observations(observations, self.observation_space, self.caps_spatial_std)
            spatial = mean_action_distance(actions, self._caps_actions(nearby))
        return temporal, spatial

    def _caps_penalty(
        self,
        observations: PyTorchObs,
        next_observations: PyTorchObs,
        caps_logs: dict[str, list[float]],
        actions: th.Tensor | None = None,
    ) -> th.Tensor | None:
        """``lambda_T L_T + lambda_S L_S`` (None when both weights are 0); appends the terms to ``caps_logs``.

        :param observations: Observations ``s_t`` of the batch
        :param next_observations: Next observations ``s_{t+1}``
        :param caps_logs: ``{logger key: values}``, keys from :data:`CAPS_LOG_KEYS`
        :param actions: ``pi(observations)`` if already computed
        """
        if not self.caps_active:
            return None
        temporal, spatial = self.caps_losses(observations, next_observations, actions)
        penalty = None
        for key, loss, weight in zip(
            CAPS_LOG_KEYS, (temporal, spatial), (self.caps_temporal_weight, self.caps_spatial_weight)
        ):
            if loss is not None:
                caps_logs.setdefault(key, []).append(loss.item())
                penalty = weight * loss if penalty is None else penalty + weight * loss
        return penalty

    def _record_caps(self, caps_logs: dict[str, list[float]]) -> None:
        for key, values in caps_logs.items():
            if values:
                self.logger.record(key, np.mean(values))
