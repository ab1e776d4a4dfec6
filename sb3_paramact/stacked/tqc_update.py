"""sb3-contrib's TQC gradient step for N seeds at once, over stacked parameters.

TQC's actor is SAC's squashed Gaussian and its entropy coefficient SAC's, so :class:`StackedTQC` is
:class:`~sb3_paramact.stacked.sac_update.StackedSAC` with TQC's critic: ``n_critics`` networks of ``n_quantiles``
outputs each, trained towards the next state's pooled and sorted target quantiles without the top
``top_quantiles_to_drop_per_net * n_critics``, by sb3-contrib's quantile Huber loss; the actor maximises the mean
over every critic's quantiles. The order of the steps and of each seed's draws is ``TQC.train``'s (SAC's).
"""

from __future__ import annotations

from typing import Any

import torch as th
from sb3_contrib import TQC
from torch import nn

from sb3_paramact.stacked.allocator import MMAP_THRESHOLD
from sb3_paramact.stacked.modules import Params, critic_forward
from sb3_paramact.stacked.sac_update import SAC_NOISE, StackedSAC
from sb3_paramact.stacked.sampling import draw_batches
from sb3_paramact.stacked.squashed import gaussian_forward
from sb3_paramact.stacked.update import _polyak


def quantiles_forward(critic: nn.Module, params: Params, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
    """Every seed's quantiles of TQC's critic, ``(N, B, n_critics, n_quantiles)`` (TQC's ``Critic.forward``)."""
    return th.stack(critic_forward(critic, params, obs, actions), dim=2)


def quantile_huber_loss(current: th.Tensor, target: th.Tensor, seeds_per_chunk: int | None = None) -> th.Tensor:
    """sb3-contrib's ``quantile_huber_loss(current, target, sum_over_quantiles=False)`` of each seed, ``(N,)``.

    The pairwise tensors hold ``B * n_critics * n_quantiles * n_target_quantiles`` floats per seed (2.4 MB at TQC's
    defaults), so they are built for a chunk of seeds at a time. Each chunk's blocks then stay below
    :data:`~sb3_paramact.stacked.allocator.MMAP_THRESHOLD` and come from the heap, not from fresh pages; each
    seed's loss is computed by the same operations either way.

    :param current: The quantiles ``(N, B, n_critics, n_quantiles)``
    :param target: The target quantiles ``(N, B, 1, n_target_quantiles)``
    :param seeds_per_chunk: Seeds per chunk (default: as many as keep one pairwise tensor below the threshold)
    """
    if seeds_per_chunk is None:
        pairwise_bytes = current[0].numel() * target.shape[-1] * current.element_size()
        seeds_per_chunk = max(1, MMAP_THRESHOLD // max(1, pairwise_bytes))
    if seeds_per_chunk < 1:
        raise ValueError(f"seeds_per_chunk must be at least 1, got {seeds_per_chunk}")
    if current.shape[0] <= seeds_per_chunk:
        return _quantile_huber_loss(current, target)
    chunks = zip(current.split(seeds_per_chunk), target.split(seeds_per_chunk), strict=True)
    return th.cat([_quantile_huber_loss(part, part_target) for part, part_target in chunks])


def _quantile_huber_loss(current: th.Tensor, target: th.Tensor) -> th.Tensor:
    """:func:`quantile_huber_loss` of the seeds in ``current`` and ``target``, in one piece."""
    return _QuantileHuberLoss.apply(current, target)  # type: ignore[no-any-return]


class _QuantileHuberLoss(th.autograd.Function):
    """Each seed's quantile Huber loss, with its gradient towards ``current`` computed in the forward pass.

    sb3-contrib's loss, autograd-differentiated, keeps half a dozen pairwise tensors for its backward pass and
    walks them all again there. Here the pairwise tensors live only inside the forward pass, which also sums
    their gradient terms, ``-|tau - 1{delta < 0}| clamp(delta, -1, 1)``, over the target quantiles; the backward
    pass scales that small sum. The loss is the same formula (``m (|delta| - m / 2)`` with ``m = min(|delta|, 1)``
    is the Huber loss of threshold 1), about five times faster on one core at N = 16.
    """

    @staticmethod
    def forward(ctx: Any, current: th.Tensor, target: th.Tensor) -> th.Tensor:
        if ctx.needs_input_grad[1]:
            raise ValueError("target must not require grad: TQC's target quantiles are computed without it")
        n_quantiles = current.shape[-1]
        cum_prob = ((th.arange(n_quantiles, device=current.device, dtype=current.dtype) + 0.5) / n_quantiles).view(
            n_quantiles, 1
        )
        delta = target.unsqueeze(-2) - current.unsqueeze(-1)  # (N, B, n_critics, n_quantiles, n_target_quantiles)
        weight = th.where(delta < 0, 1 - cum_prob, cum_prob)
        clamped = delta.clamp(-1, 1)
        count = delta[0].numel()
        small = clamped.abs()
        huber = delta.abs_().sub_(small, alpha=0.5).mul_(small)
        loss = huber.mul_(weight).sum(dim=tuple(range(1, huber.dim()))) / count
        ctx.save_for_backward(clamped.mul_(weight).sum(-1).div_(-count))
        return loss

    @staticmethod
    def backward(ctx: Any, grad_loss: th.Tensor) -> tuple[th.Tensor, None]:
        (grad_current,) = ctx.saved_tensors
        return grad_loss.view(-1, *[1] * (grad_current.dim() - 1)) * grad_current, None


class StackedTQC(StackedSAC):
    """The actor, quantile critics, critic target, entropy coefficients and optimizers of N TQC models, stacked.

    :param models: The models, built alike (:func:`~sb3_paramact.stacked.settings.check_alike`); their current
        weights, entropy coefficients and optimizer states are the starting point
    :param streams: The models' random streams
    :param seeds: The index in ``streams`` of each model (default: ``i`` for ``models[i]``)
    """

    algorithm = TQC  # type: ignore[assignment]

    def train(self, gradient_steps: int, batch_size: int) -> None:
        """``TQC.train(gradient_steps, batch_size)`` for every model; the models hold the results afterwards (their
        optimizer states once read through ``state_dict``, as a save reads them, or after ``close``)."""
        first = self.models[0]
        self._start()
        actor, critic = first.actor, first.critic
        target_entropy = float(first.target_entropy)
        kept = critic.quantiles_total - first.top_quantiles_to_drop_per_net * critic.n_critics
        fixed = self._ent_coefs()
        losses: dict[str, list[th.Tensor]] = {"actor": [], "critic": [], "ent_coef": [], "ent_coef_loss": []}
        steps = draw_batches(self.models, self.seeds, self.streams, gradient_steps, batch_size, SAC_NOISE)
        for gradient_step, step in enumerate(steps):
            actions_pi, log_prob, next_actions, next_log_prob = self._actor_samples(actor, step)
            ent_coef = self._entropy_step(log_prob, target_entropy, fixed, losses)
            with th.no_grad():
                next_quantiles = quantiles_forward(
                    critic, self.critic_target.params, step["next_observations"], next_actions
                )
                next_quantiles, _ = th.sort(next_quantiles.reshape(*next_quantiles.shape[:2], -1))
                target = next_quantiles[..., :kept] - ent_coef * next_log_prob
                discounts: th.Tensor | float = step.get("discounts", first.gamma)
                target = (step["rewards"] + (1 - step["dones"]) * discounts * target).unsqueeze(2)
            current = quantiles_forward(critic, self.critic.params, step["observations"], step["actions"])
            critic_loss = quantile_huber_loss(current, target)
            losses["critic"].append(critic_loss.detach())
            self.critic_optimizer.zero_grad()
            critic_loss.sum().backward()
            self.critic_optimizer.step()
            # The critic's weights are detached: TQC.train's actor loss also gives them gradients, which the next
            # critic step's zero_grad throws away; the actor's gradient is the same either way.
            frozen = {name: tensor.detach() for name, tensor in self.critic.params.items()}
            quantiles_pi = quantiles_forward(critic, frozen, step["observations"], actions_pi)
            q_pi = quantiles_pi.mean(dim=3).mean(dim=2, keepdim=True)
            actor_loss = (ent_coef * log_prob - q_pi).mean(dim=(1, 2))
            losses["actor"].append(actor_loss.detach())
            self.actor_optimizer.zero_grad()
            actor_loss.sum().backward()
            self.actor_optimizer.step()
            if gradient_step % first.target_update_interval == 0:
                _polyak(self.critic, self.critic_target, first.tau)
        self._log(gradient_steps, losses)
        self._finish()

    def probe(self, obs: th.Tensor) -> None:
        with th.no_grad():
            gaussian = gaussian_forward(self.actor.template, self.actor.params, obs)
            actions, _ = gaussian.sample(th.zeros_like(gaussian.mean))
            quantiles_forward(self.models[0].critic, self.critic.params, obs, actions)
