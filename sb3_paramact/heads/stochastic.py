"""The head of a squashed-Gaussian actor (SAC, TQC, CrossQ): what it adds to the family's own actor.

A family's stochastic actor is ``<Mixin>, <its SB3 Actor>`` (``StochasticParamTanhActor(StochasticParamHead,
sac.policies.Actor)``, and the same with sb3-contrib's CrossQ ``Actor``). The mixins need of that actor only
what SB3's SAC actor and sb3-contrib's CrossQ actor have in common: ``latent_pi``, ``mu``, ``log_std``,
``use_sde``, ``features_extractor`` and a Gaussian ``action_dist`` built in its ``__init__``.

- :class:`StochasticParamHead`: the Gaussian sample ``u`` is squashed by ``tanh(k (u - x0))`` instead of
  ``tanh(u)``, with ``k`` and ``x0`` from the deterministic head's branches
  (:class:`~sb3_paramact.heads.layers.ParamTanh`) reading the Gaussian mean (``branch_from="pre_action"``) or
  the last hidden layer (``"features"``). Its deterministic action is ``tanh(k (mu - x0))``; at initialisation
  (``k = 1``, ``x0 = 0``) the actor is the family's own.
- :class:`StochasticClassicHead`, the matched baseline: the classic head's two layers (``FC -> tanh -> FC``)
  between ``mu`` and the Gaussian mean, then ``tanh(u)``. Same parameter count as the ``pre_action``
  ParamTanh head, an exact density (the layers act on the mean, not on the sample).

Both log-probabilities are exact (:mod:`sb3_paramact.heads.distributions`). ``log_std`` (a layer, or gSDE's
parameter) belongs to the trunk: the head is the same module as in the deterministic actors, so head-only
fine-tuning (:mod:`sb3_paramact.heads.freezing`) trains the same ``2 (n^2 + n)`` numbers everywhere.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import torch as th
from stable_baselines3.common.distributions import StateDependentNoiseDistribution
from stable_baselines3.common.type_aliases import PyTorchObs
from stable_baselines3.sac.policies import LOG_STD_MAX, LOG_STD_MIN

from sb3_paramact.heads.distributions import ParamSquashedGaussianDistribution, squash_actions
from sb3_paramact.heads.layers import ClassicTanh, ParamTanh
from sb3_paramact.heads.policy import HeadActorMixin

if TYPE_CHECKING:
    from stable_baselines3.sac.policies import Actor as _ActorBase
else:
    _ActorBase = object


class StochasticHeadMixin(HeadActorMixin, _ActorBase):
    """A squashed-Gaussian actor whose distribution is :class:`ParamSquashedGaussianDistribution`.

    gSDE keeps SB3's ``StateDependentNoiseDistribution`` for ``u``, without its tanh. Placed before the
    family's actor, whose arguments it takes (and ``head_options``).
    """

    action_dist: ParamSquashedGaussianDistribution  # type: ignore[assignment]
    log_std: Any  # a layer, or gSDE's parameter

    def _fit_to_head(self) -> None:
        squash = self.head_options.squash if self.head_options.parameterised else "tanh"
        gaussian = None
        if isinstance(self.action_dist, StateDependentNoiseDistribution):
            gaussian = self.action_dist
            gaussian.bijector = None  # the head squashes instead (SB3 built mu and log_std with it: keep them)
        self.action_dist = ParamSquashedGaussianDistribution(self.num_actuators, squash, gaussian)

    def get_std(self) -> th.Tensor:
        """The standard deviation of gSDE's exploration weights (as SB3's actor; only with ``use_sde``)."""
        gaussian = self.action_dist.gaussian
        if not isinstance(gaussian, StateDependentNoiseDistribution):
            raise RuntimeError("get_std() is only available when using gSDE")
        return gaussian.get_std(self.log_std)

    def reset_noise(self, batch_size: int = 1) -> None:
        """Sample new weights for gSDE's exploration matrix (only with ``use_sde``)."""
        gaussian = self.action_dist.gaussian
        if not isinstance(gaussian, StateDependentNoiseDistribution):
            raise RuntimeError("reset_noise() is only available when using gSDE")
        gaussian.sample_weights(self.log_std, batch_size=batch_size)

    def _latent(self, obs: PyTorchObs) -> th.Tensor:
        return self.latent_pi(self.extract_features(obs, self.features_extractor))  # type: ignore[no-any-return]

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
            return mean_actions, self.log_std, dict(kwargs, latent_sde=latent_pi)
        log_std = th.clamp(self.log_std(latent_pi), LOG_STD_MIN, LOG_STD_MAX)
        return mean_actions, log_std, kwargs


class StochasticParamHead(StochasticHeadMixin):
    """``u ~ N(mu, sigma)``, action ``tanh(k (u - x0))`` with learned ``k`` and ``x0`` per actuator."""

    head: ParamTanh
    parameterised = True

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


class StochasticClassicHead(StochasticHeadMixin):
    """Mean ``W_2 tanh(W_1 mu + c_1) + c_2``, ``u ~ N(mean, sigma)``, action ``tanh(u)``."""

    head: ClassicTanh
    parameterised = False

    def _squash_params(self, pre_action: th.Tensor, latent_pi: th.Tensor) -> tuple[th.Tensor, dict[str, th.Tensor]]:
        return self.head.logits(pre_action), {}
