r"""The squashed Gaussian of the stochastic actors (SAC, TQC), with a learned curve per actuator.

Given the state, the actor's Gaussian sample ``u ~ N(mu, sigma)`` goes through the parameterised squash

.. math::
    a = \tanh(k (u - x_0)) \qquad \text{or} \qquad a = 2\,\sigma(k (u - x_0)) - 1 = \tanh(k (u - x_0) / 2),

per actuator, with ``k > 0`` and ``x0`` functions of the state (the deterministic head's branches). Each
``a_i`` is a strictly increasing function of ``u_i`` alone, so the change of variables gives the exact density

.. math::
    \log p(a \mid s) = \log \mathcal{N}(u; \mu, \sigma) - \sum_i \log \left| \frac{da_i}{du_i} \right|,
    \qquad \frac{da}{du} = k (1 - a^2) \ \text{(tanh)}, \qquad \frac{da}{du} = \frac{k (1 - a^2)}{2} \ \text{(sigmoid)}.

The correction is computed from ``z = k (u - x0)``, never from ``a``, with
``log(1 - tanh(z)^2) = 2 (log 2 - z - softplus(-2 z))`` and ``log(s (1 - s)) = -softplus(z) - softplus(-z)``:
both are exact for every ``z``, also where ``a`` rounds to ``+-1`` in float32 (SB3's
``SquashedDiagGaussianDistribution`` uses ``log(1 - a^2 + 1e-6)`` there, which is off by up to
``log(1e-6)`` per saturated actuator). With ``k = 1`` and ``x0 = 0`` the action is SB3's ``tanh(u)``, and the
log-probability differs from SB3's only by that epsilon: ``log(1 - a^2) - log(1 - a^2 + 1e-6)`` per actuator.

Why ``k`` and ``x0`` are not random: with ``k`` and ``x0`` drawn from distributions of their own (the
paper's "distributions over k and x0"), the density of ``a`` would be the integral
``p(a | s) = E_{k, x0}[N(u(a; k, x0)) |du/da|]`` over them, with no closed form for the squash; SAC's entropy
term and automatic temperature would then see a Monte-Carlo estimate (or a bound), not the density. The noise
of ``k`` and ``x0`` would also be redundant: for fixed ``k`` and ``x0`` it amounts to noise on ``u``, which
the Gaussian already has. So they are deterministic functions of the state, and the density is exact.

gSDE (``use_sde=True``) changes only how ``u`` is drawn: SB3's ``StateDependentNoiseDistribution`` (without
its own tanh) gives ``u`` and its Gaussian log-density (the marginal over the exploration matrix, as in SB3),
and the same squash and correction apply.
"""

from __future__ import annotations

import math
from typing import Any, TypeVar

import torch as th
import torch.nn.functional as F
from stable_baselines3.common.distributions import (
    DiagGaussianDistribution,
    Distribution,
    StateDependentNoiseDistribution,
)
from torch import nn

from sb3_paramact.heads.layers import SQUASH_FUNCTIONS, SQUASHES

LOG_2 = math.log(2.0)

SelfParamSquashed = TypeVar("SelfParamSquashed", bound="ParamSquashedGaussianDistribution")


def _check_squash(squash: str) -> str:
    if squash not in SQUASHES:
        raise ValueError(f"squash must be one of {SQUASHES}, got {squash!r}")
    return squash


def squash_argument(u: th.Tensor, k: th.Tensor | None = None, x0: th.Tensor | None = None) -> th.Tensor:
    """``z = k (u - x0)``; ``k=None`` means 1 and ``x0=None`` means 0 (then ``z`` is ``u`` itself)."""
    z = u if x0 is None else u - x0
    return z if k is None else k * z


def squash_actions(
    u: th.Tensor, k: th.Tensor | None = None, x0: th.Tensor | None = None, squash: str = "tanh"
) -> th.Tensor:
    """The action ``tanh(k (u - x0))`` (or ``2 sigmoid(k (u - x0)) - 1``), as the deterministic head computes it."""
    if k is None or x0 is None:
        z = squash_argument(u, k, x0)
        return th.tanh(z) if squash == "tanh" else 2.0 * th.sigmoid(z) - 1.0
    return SQUASH_FUNCTIONS[squash](u, k, x0)


def log_abs_det_jacobian(
    u: th.Tensor, k: th.Tensor | None = None, x0: th.Tensor | None = None, squash: str = "tanh"
) -> th.Tensor:
    """``log |da/du|`` per actuator, exact and finite for every ``u`` (also where ``a`` rounds to ``+-1``).

    :param u: Gaussian actions, ``(*, n)``
    :param k: Slopes ``(*, n)`` (positive), or None for 1
    :param x0: Shifts ``(*, n)``, or None for 0
    :param squash: ``"tanh"`` (``log k + log(1 - a^2)``) or ``"sigmoid"`` (``log k + log(1 - a^2) - log 2``)
    :return: A tensor of the shape of ``u``
    """
    z = squash_argument(u, k, x0)
    if squash == "tanh":
        log_derivative = 2.0 * (LOG_2 - z - F.softplus(-2.0 * z))
    else:  # d/dz (2 sigmoid(z) - 1) = 2 s (1 - s)
        log_derivative = LOG_2 - F.softplus(z) - F.softplus(-z)
    return log_derivative if k is None else log_derivative + th.log(k)


def unsquash_actions(
    actions: th.Tensor, k: th.Tensor | None = None, x0: th.Tensor | None = None, squash: str = "tanh"
) -> th.Tensor:
    """The Gaussian action ``u`` of ``actions``, the inverse of :func:`squash_actions`.

    Actions are clipped one float step inside ``(-1, 1)`` first (as SB3's ``TanhBijector.inverse`` does): a
    saturated action has lost its ``u``, so the log-probability of a saturated action given without its
    ``gaussian_actions`` is that of the clipped one.
    """
    eps = th.finfo(actions.dtype).eps
    clipped = actions.clamp(-1.0 + eps, 1.0 - eps)
    z = 0.5 * (clipped.log1p() - (-clipped).log1p())  # atanh
    if squash == "sigmoid":
        z = 2.0 * z  # 2 sigmoid(z) - 1 = tanh(z / 2)
    if k is not None:
        z = z / k
    return z if x0 is None else z + x0


class ParamSquashedGaussianDistribution(Distribution):
    """A diagonal Gaussian (or gSDE) in ``u``, squashed per actuator by ``tanh(k (u - x0))``; exact log-probability.

    SB3's ``Distribution`` API, as ``SquashedDiagGaussianDistribution`` has it, with the squash's ``k`` and
    ``x0`` as extra parameters of :meth:`proba_distribution` (None: ``k = 1``, ``x0 = 0``, i.e. SB3's ``tanh(u)``).

    :param action_dim: Dimension of the action space
    :param squash: ``"tanh"`` or ``"sigmoid"`` (``2 sigmoid(.) - 1``)
    :param gaussian: The distribution of ``u``: a ``DiagGaussianDistribution`` (default) or a
        ``StateDependentNoiseDistribution`` without a squash of its own (``bijector`` None)
    """

    gaussian_actions: th.Tensor | None

    def __init__(
        self,
        action_dim: int,
        squash: str = "tanh",
        gaussian: DiagGaussianDistribution | StateDependentNoiseDistribution | None = None,
    ) -> None:
        super().__init__()
        self.action_dim = action_dim
        self.squash = _check_squash(squash)
        if gaussian is None:
            gaussian = DiagGaussianDistribution(action_dim)
        if isinstance(gaussian, StateDependentNoiseDistribution) and gaussian.bijector is not None:
            raise ValueError("gaussian must not squash its samples itself (StateDependentNoiseDistribution.bijector)")
        if not isinstance(gaussian, (DiagGaussianDistribution, StateDependentNoiseDistribution)):
            raise TypeError(
                f"gaussian must be a DiagGaussianDistribution or StateDependentNoiseDistribution, got {gaussian!r}"
            )
        self.gaussian = gaussian
        self.use_sde = isinstance(gaussian, StateDependentNoiseDistribution)
        self.k: th.Tensor | None = None
        self.x0: th.Tensor | None = None
        self.gaussian_actions = None

    def proba_distribution_net(self, *args: Any, **kwargs: Any) -> nn.Module | tuple[nn.Module, nn.Parameter]:
        """The layers of the Gaussian's own distribution (delegated to ``gaussian``).

        SB3's SAC actor builds a state-dependent ``log_std`` layer instead, and so do the actors here.
        """
        return self.gaussian.proba_distribution_net(*args, **kwargs)

    def proba_distribution(
        self: SelfParamSquashed,
        mean_actions: th.Tensor,
        log_std: th.Tensor,
        k: th.Tensor | None = None,
        x0: th.Tensor | None = None,
        latent_sde: th.Tensor | None = None,
    ) -> SelfParamSquashed:
        """Set the Gaussian's ``mean_actions``, ``log_std`` (gSDE: and ``latent_sde``), the squash's ``k``, ``x0``."""
        if isinstance(self.gaussian, StateDependentNoiseDistribution):
            if latent_sde is None:
                raise ValueError("latent_sde is required with gSDE")
            self.gaussian.proba_distribution(mean_actions, log_std, latent_sde)
        else:
            self.gaussian.proba_distribution(mean_actions, log_std)
        self.k, self.x0 = k, x0
        return self

    def log_prob(self, actions: th.Tensor, gaussian_actions: th.Tensor | None = None) -> th.Tensor:
        """Log-density of ``actions``, summed over actuators.

        :param actions: Squashed actions in [-1, 1]
        :param gaussian_actions: Their ``u`` (kept by :meth:`sample`); recovered from ``actions`` if None,
            which is exact only for actions that are not saturated (see :func:`unsquash_actions`)
        """
        if gaussian_actions is None:
            gaussian_actions = unsquash_actions(actions, self.k, self.x0, self.squash)
        log_prob = self.gaussian.log_prob(gaussian_actions)
        return log_prob - log_abs_det_jacobian(gaussian_actions, self.k, self.x0, self.squash).sum(dim=-1)

    def entropy(self) -> th.Tensor | None:
        """None: there is no closed form; SAC estimates the entropy by ``-log_prob``."""
        return None

    def sample(self) -> th.Tensor:
        """Draw ``u`` with the reparameterisation trick (kept in ``gaussian_actions``) and squash it."""
        self.gaussian_actions = self.gaussian.sample()
        return squash_actions(self.gaussian_actions, self.k, self.x0, self.squash)

    def mode(self) -> th.Tensor:
        """The deterministic action ``tanh(k (mu - x0))``."""
        self.gaussian_actions = self.gaussian.mode()
        return squash_actions(self.gaussian_actions, self.k, self.x0, self.squash)

    def actions_from_params(
        self,
        mean_actions: th.Tensor,
        log_std: th.Tensor,
        k: th.Tensor | None = None,
        x0: th.Tensor | None = None,
        latent_sde: th.Tensor | None = None,
        deterministic: bool = False,
    ) -> th.Tensor:
        """Set the parameters (see :meth:`proba_distribution`) and return sampled or deterministic actions."""
        self.proba_distribution(mean_actions, log_std, k, x0, latent_sde)
        return self.get_actions(deterministic=deterministic)

    def log_prob_from_params(
        self,
        mean_actions: th.Tensor,
        log_std: th.Tensor,
        k: th.Tensor | None = None,
        x0: th.Tensor | None = None,
        latent_sde: th.Tensor | None = None,
    ) -> tuple[th.Tensor, th.Tensor]:
        """Sample actions and return them with their exact log-probability (from the sampled ``u``)."""
        actions = self.actions_from_params(mean_actions, log_std, k, x0, latent_sde)
        return actions, self.log_prob(actions, self.gaussian_actions)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(action_dim={self.action_dim}, squash={self.squash!r}, use_sde={self.use_sde})"
