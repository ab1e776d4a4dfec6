"""SAC's, TQC's and CrossQ's squashed Gaussian actors on stacked weights: the Gaussian's parameters, the sample and its
log-density.

Three actors: SB3's own (or sb3-contrib's TQC or CrossQ actor, the same network: ``tanh(u)``, SB3's
``SquashedDiagGaussianDistribution`` with its ``1e-6`` in the log-density), and the package's two
(:mod:`sb3_paramact.heads.stochastic`: ``tanh(k (u - x0))`` with ``k`` and ``x0`` from the head's branches, or the
classic head's mean then ``tanh(u)``, both with the exact density of :mod:`sb3_paramact.heads.distributions`). The
noise of a sample is given, not drawn: each seed draws its own from its own stream, in the shape and order SB3
draws it (``torch.empty(shape).normal_()``, as ``Normal.rsample``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch as th
from stable_baselines3.sac.policies import LOG_STD_MAX, LOG_STD_MIN
from stable_baselines3.sac.policies import Actor as SACActor
from torch import nn

from sb3_paramact.heads.distributions import log_abs_det_jacobian, squash_actions
from sb3_paramact.heads.stochastic import StochasticClassicHead, StochasticParamHead
from sb3_paramact.stacked.modules import NotStackable, Params, _features, _sub, linear, sequential

_LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))


@dataclass(frozen=True)
class SquashedGaussian:
    """Every seed's squashed Gaussian for a batch, each tensor ``(N, B, n_actions)``.

    :param mean: The Gaussian's mean
    :param log_std: Its log standard deviation, clamped as SB3 clamps it
    :param k: The squash's slope (None: 1)
    :param x0: The squash's shift (None: 0)
    :param squash: ``"tanh"`` or ``"sigmoid"``
    :param epsilon: SB3's ``epsilon`` in ``log(1 - a^2 + epsilon)``, or None for the exact correction
    """

    mean: th.Tensor
    log_std: th.Tensor
    k: th.Tensor | None
    x0: th.Tensor | None
    squash: str
    epsilon: float | None

    def of_seed(self, j: int) -> SquashedGaussian:
        """Seed ``j``'s Gaussian alone: each tensor without its seed axis."""
        k = None if self.k is None else self.k[j]
        x0 = None if self.x0 is None else self.x0[j]
        return SquashedGaussian(self.mean[j], self.log_std[j], k, x0, self.squash, self.epsilon)

    def sample(self, noise: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """The squashed action of ``u = mean + noise * std`` and ``u`` itself (``Normal.rsample``'s arithmetic).

        :param noise: Standard normal noise of the shape of ``mean``
        """
        std = th.ones_like(self.mean) * self.log_std.exp()
        gaussian = self.mean + noise * std
        return squash_actions(gaussian, self.k, self.x0, self.squash), gaussian

    def log_prob(self, actions: th.Tensor, gaussian: th.Tensor) -> th.Tensor:
        """The log-density of ``actions`` (sampled as ``gaussian``), summed over actions: ``(N, B)``."""
        std = th.ones_like(self.mean) * self.log_std.exp()
        # torch's Normal.log_prob, written out: the same operations, without its argument checks
        log_prob = (-((gaussian - self.mean) ** 2) / (2 * std**2) - std.log() - _LOG_SQRT_2PI).sum(dim=-1)
        if self.epsilon is not None:
            return log_prob - th.log(1 - actions**2 + self.epsilon).sum(dim=-1)
        return log_prob - log_abs_det_jacobian(gaussian, self.k, self.x0, self.squash).sum(dim=-1)


def _no_weight_norm(head: nn.Module) -> None:
    if getattr(head, "weight_norm", False):
        raise NotStackable("the stacked engine does not run weight-normalised heads (weight_norm=True)")


def gaussian_forward(actor: nn.Module, params: Params, obs: th.Tensor) -> SquashedGaussian:
    """Every seed's squashed Gaussian of a SAC actor (SB3's or the package's two) for ``obs`` ``(N, B, *shape)``."""
    if getattr(actor, "use_sde", False) or not isinstance(getattr(actor, "mu", None), nn.Linear):
        raise NotStackable("the stacked engine does not run gSDE (use_sde=True): build the model with use_sde=False")
    latent = sequential(actor.latent_pi, _sub(params, "latent_pi"), _features(actor, obs))  # type: ignore[arg-type]
    pre_action = linear(_sub(params, "mu"), latent)
    log_std = th.clamp(linear(_sub(params, "log_std"), latent), LOG_STD_MIN, LOG_STD_MAX)
    if isinstance(actor, StochasticParamHead):
        _no_weight_norm(actor.head)
        branch_input = pre_action if actor.branch_from == "pre_action" else latent
        k, x0 = actor.head.from_branches(linear(_sub(params, "head.branches"), branch_input))
        return SquashedGaussian(pre_action, log_std, k, x0, actor.action_dist.squash, None)
    if isinstance(actor, StochasticClassicHead):
        _no_weight_norm(actor.head)
        hidden = th.tanh(linear(_sub(params, "head.hidden"), pre_action))
        mean = linear(_sub(params, "head.output"), hidden)
        return SquashedGaussian(mean, log_std, None, None, actor.action_dist.squash, None)
    if type(actor) in _sb3_actors():
        epsilon = float(actor.action_dist.epsilon)  # type: ignore[union-attr, arg-type]
        return SquashedGaussian(pre_action, log_std, None, None, "tanh", epsilon)
    raise NotStackable(
        "the stacked engine runs SB3's SAC actor, sb3-contrib's TQC and CrossQ actors and the package's "
        f"StochasticParamTanh/StochasticClassicTanh actors, got {type(actor).__name__}"
    )


def _sb3_actors() -> tuple[type[nn.Module], ...]:
    """SB3's SAC actor and, when sb3-contrib is installed, TQC's and CrossQ's (the same squashed Gaussian; CrossQ's
    trunk adds its ``BatchRenorm`` layers, which :func:`~sb3_paramact.stacked.modules.sequential` runs)."""
    try:
        from sb3_contrib.crossq.policies import Actor as CrossQActor
        from sb3_contrib.tqc.policies import Actor as TQCActor
    except ImportError:
        return (SACActor,)
    return (SACActor, TQCActor, CrossQActor)
