"""sb3-contrib's CrossQ gradient step for N seeds at once, over stacked parameters and normalisation statistics.

CrossQ's actor is SAC's squashed Gaussian and its entropy coefficient SAC's, but it has no target networks: the
critic runs the batch's ``(obs, actions)`` and ``(next_obs, next_actions)`` in one joint batch through its
``BatchRenorm`` layers (:mod:`~sb3_paramact.stacked.batch_renorm`), whose running statistics are stacked per seed
beside the weights. :meth:`StackedCrossQ.train` is ``CrossQ.train`` for every model: the layers' training and
evaluation modes are switched on the first model's networks where CrossQ switches them (the stacked pass reads
them there), and the actor and entropy coefficient step every ``policy_delay``-th update, counted as CrossQ counts.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch as th
from sb3_contrib import CrossQ

from sb3_paramact.stacked.modules import Params, StackedModule, critic_forward
from sb3_paramact.stacked.sac_update import StackedSAC
from sb3_paramact.stacked.sampling import NoiseDraws, draw_batches
from sb3_paramact.stacked.squashed import gaussian_forward
from sb3_paramact.stacked.streams import SeedStreams
from sb3_paramact.stacked.update import StackedGroup


def _crossq_noise(model: CrossQ, out: dict[str, th.Tensor], j: int, steps: int) -> None:
    for k in range(steps):  # the next observations' sample each update; the actor's only on its delayed updates
        out["next_actor_noise"][k, j].normal_()
        if (model._n_updates + k + 1) % model.policy_delay == 0:
            out["actor_noise"][k, j].normal_()


#: CrossQ's actor samples per gradient step, in its order.
CROSSQ_NOISE = NoiseDraws(("next_actor_noise", "actor_noise"), _crossq_noise)


class StackedCrossQ(StackedSAC):
    """The actor, critic, their normalisation statistics, entropy coefficients and optimizers of N CrossQ models.

    :param models: The models, built alike (:func:`~sb3_paramact.stacked.settings.check_alike`); their current
        weights, statistics, entropy coefficients and optimizer states are the starting point
    :param streams: The models' random streams
    :param seeds: The index in ``streams`` of each model (default: ``i`` for ``models[i]``)
    """

    algorithm = CrossQ  # type: ignore[assignment]

    def __init__(self, models: Sequence[CrossQ], streams: SeedStreams, seeds: Sequence[int] | None = None) -> None:
        StackedGroup.__init__(self, models, streams, seeds)  # SAC's stacks include a critic target: CrossQ has none
        self.actor = StackedModule([m.actor for m in models])
        self.critic = StackedModule([m.critic for m in models])
        #: The BatchRenorm layers' running statistics (``ra_mean``, ``ra_var``, ``steps``), per seed.
        self.actor_statistics = StackedModule.of_tensors([dict(m.actor.named_buffers()) for m in models])
        self.critic_statistics = StackedModule.of_tensors([dict(m.critic.named_buffers()) for m in models])
        self.stacks = [self.actor, self.critic, self.actor_statistics, self.critic_statistics]
        self.actor_optimizer = self._follow_optimizers(self.actor, [m.actor.optimizer for m in models])
        self.critic_optimizer = self._follow_optimizers(self.critic, [m.critic.optimizer for m in models])
        self._stack_entropy_coefficients(models)

    def _actor_params(self) -> Params:
        return {**self.actor.params, **self.actor_statistics.params}

    def _critic_params(self, detached: bool = False) -> Params:
        """The critic's stacked weights (``detached``: without their gradient) and running statistics."""
        weights = self.critic.params
        if detached:
            weights = {name: tensor.detach() for name, tensor in weights.items()}
        return {**weights, **self.critic_statistics.params}

    def step_actions(self) -> Callable[[int], np.ndarray]:
        # predict puts the policy in evaluation mode: the actor normalises by its running statistics
        self.models[0].policy.set_training_mode(False)
        return super().step_actions()

    def probe(self, obs: th.Tensor) -> None:
        self.models[0].policy.set_training_mode(False)
        with th.no_grad():
            gaussian = gaussian_forward(self.actor.template, self._actor_params(), obs)
            actions, _ = gaussian.sample(th.zeros_like(gaussian.mean))
            critic_forward(self.models[0].critic, self._critic_params(), obs, actions)

    def _entropy_step(
        self, log_prob: th.Tensor, target_entropy: float, fixed: th.Tensor | None, losses: dict[str, list[th.Tensor]]
    ) -> th.Tensor:
        """The learned coefficients' step on a delayed update (none when they are fixed); returns the seeds'
        coefficients of the step, read before it, as CrossQ reads them."""
        ent_coef = self._entropy_coefficient(fixed)
        self._ent_coef_update(log_prob, target_entropy, losses)
        return ent_coef

    def _critic_step(self, step: dict[str, th.Tensor], ent_coef: th.Tensor, losses: dict[str, list[th.Tensor]]) -> None:
        """CrossQ's critic update: the next actions in evaluation mode, then one joint pass in training mode."""
        first = self.models[0]
        actor, critic = first.actor, first.critic
        with th.no_grad():
            actor.set_bn_training_mode(False)
            next_gaussian = gaussian_forward(actor, self._actor_params(), step["next_observations"])
            next_actions, next_u = next_gaussian.sample(step["next_actor_noise"])
            next_log_prob = next_gaussian.log_prob(next_actions, next_u).unsqueeze(-1)
        # One pass over both halves: the layers' batch statistics are those of the mixture, as in CrossQ.
        all_obs = th.cat([step["observations"], step["next_observations"]], dim=1)
        all_actions = th.cat([step["actions"], next_actions], dim=1)
        critic.set_bn_training_mode(True)
        all_q = th.cat(critic_forward(critic, self._critic_params(), all_obs, all_actions), dim=-1)
        critic.set_bn_training_mode(False)
        current_q, next_q = th.split(all_q, step["actions"].shape[1], dim=1)
        with th.no_grad():
            next_q, _ = th.min(next_q, dim=-1, keepdim=True)
            next_q = next_q - ent_coef * next_log_prob
            discounts: th.Tensor | float = step.get("discounts", first.gamma)
            target_q = step["rewards"] + (1 - step["dones"]) * discounts * next_q
        critic_loss = 0.5 * ((current_q - target_q) ** 2).mean(dim=1).sum(dim=-1)
        losses["critic"].append(critic_loss.detach())
        self.critic_optimizer.zero_grad()
        critic_loss.sum().backward()
        self.critic_optimizer.step()

    def _actor_step(
        self,
        step: dict[str, th.Tensor],
        target_entropy: float,
        fixed: th.Tensor | None,
        losses: dict[str, list[th.Tensor]],
    ) -> None:
        """CrossQ's delayed update: the actor's sample in training mode, the entropy step, then the actor's loss
        through the critic in evaluation mode."""
        first = self.models[0]
        actor, critic = first.actor, first.critic
        actor.set_bn_training_mode(True)
        gaussian = gaussian_forward(actor, self._actor_params(), step["observations"])
        actions_pi, u = gaussian.sample(step["actor_noise"])
        log_prob = gaussian.log_prob(actions_pi, u).unsqueeze(-1)
        actor.set_bn_training_mode(False)
        ent_coef = self._entropy_step(log_prob, target_entropy, fixed, losses)
        critic.set_bn_training_mode(False)
        # The critic's weights are detached: CrossQ's actor loss also gives them gradients, which the next critic
        # step's zero_grad throws away; the actor's gradient is the same either way.
        q_pi = th.cat(critic_forward(critic, self._critic_params(detached=True), step["observations"], actions_pi), -1)
        self._actor_update(ent_coef, log_prob, q_pi, losses)

    def train(self, gradient_steps: int, batch_size: int) -> None:
        """``CrossQ.train(gradient_steps, batch_size)`` for every model; the models hold the results afterwards
        (their optimizer states once read through ``state_dict``, as a save reads them, or after ``close``)."""
        first = self.models[0]
        first.policy.set_training_mode(True)  # the stacked pass reads the first model's layers' modes
        self._start()
        target_entropy = float(first.target_entropy)  # type: ignore[arg-type]
        fixed = self._ent_coefs()
        losses: dict[str, list[th.Tensor]] = {"actor": [], "critic": [], "ent_coef": [], "ent_coef_loss": []}
        n_updates = first._n_updates
        for step in draw_batches(self.models, self.seeds, self.streams, gradient_steps, batch_size, CROSSQ_NOISE):
            n_updates += 1
            ent_coef = self._entropy_coefficient(fixed)
            losses["ent_coef"].append(ent_coef.reshape(-1))
            self._critic_step(step, ent_coef, losses)
            if n_updates % first.policy_delay == 0:
                self._actor_step(step, target_entropy, fixed, losses)
        self._log(gradient_steps, losses)
        self._finish()
