"""SB3's SAC gradient step for N seeds at once, over stacked parameters.

:class:`StackedSAC` holds the stacked actor, twin critic and critic target of N SAC models, each seed's learned
entropy coefficient (``log_ent_coef``, stacked ``(N, 1)``) and one optimizer of the models' class per network,
as :class:`~sb3_paramact.stacked.update.StackedTD3` does for TD3. :meth:`StackedSAC.train` is ``SAC.train`` for
every model: the entropy coefficient's step, the critic's, the actor's and the Polyak update of the critic target
every ``target_update_interval`` steps, in SB3's order, each seed's actor samples drawn from its own torch stream
in the order SB3 draws them (the batch's observations first, then its next observations).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch as th
from stable_baselines3 import SAC

from sb3_paramact.stacked.collect import as_predicted
from sb3_paramact.stacked.modules import StackedModule, critic_forward
from sb3_paramact.stacked.sampling import NoiseDraws, draw_batches
from sb3_paramact.stacked.squashed import gaussian_forward
from sb3_paramact.stacked.streams import SeedStreams
from sb3_paramact.stacked.update import StackedGroup, _polyak


def _sac_noise(model: SAC, out: dict[str, th.Tensor], j: int, steps: int) -> None:
    for k in range(steps):  # SAC.train samples the actor at the observations, then at the next observations
        out["actor_noise"][k, j].normal_()
        out["next_actor_noise"][k, j].normal_()


#: SAC's two actor samples per gradient step.
SAC_NOISE = NoiseDraws(("actor_noise", "next_actor_noise"), _sac_noise)


class StackedSAC(StackedGroup):
    """The actor, critic, critic target, entropy coefficients and optimizers of N SAC models, stacked.

    :param models: The models, built alike (:func:`~sb3_paramact.stacked.settings.check_alike`); their current
        weights, entropy coefficients and optimizer states are the starting point
    :param streams: The models' random streams
    :param seeds: The index in ``streams`` of each model (default: ``i`` for ``models[i]``)
    """

    algorithm = SAC

    def __init__(self, models: Sequence[SAC], streams: SeedStreams, seeds: Sequence[int] | None = None) -> None:
        super().__init__(models, streams, seeds)
        self.actor = StackedModule([m.actor for m in models])
        self.critic = StackedModule([m.critic for m in models])
        self.critic_target = StackedModule([m.critic_target for m in models])
        self.stacks = [self.actor, self.critic, self.critic_target]
        self.actor_optimizer = self._follow_optimizers(self.actor, [m.actor.optimizer for m in models])
        self.critic_optimizer = self._follow_optimizers(self.critic, [m.critic.optimizer for m in models])
        self._stack_entropy_coefficients(models)

    def _stack_entropy_coefficients(self, models: Sequence[Any]) -> None:
        """Stack the models' learned entropy coefficients and follow their optimizers (nothing when fixed)."""
        #: The learned entropy coefficients' logarithms, ``params["log_ent_coef"]`` ``(N, 1)`` (None: fixed).
        self.log_ent_coef: StackedModule | None = None
        self.ent_coef_optimizer: th.optim.Optimizer | None = None
        if models[0].ent_coef_optimizer is not None:
            self.log_ent_coef = StackedModule.of_tensors([{"log_ent_coef": m.log_ent_coef} for m in models])  # type: ignore[dict-item]
            self.stacks.append(self.log_ent_coef)
            self.ent_coef_optimizer = self._follow_optimizers(
                self.log_ent_coef,
                [m.ent_coef_optimizer for m in models],  # type: ignore[misc]
            )

    def step_actions(self) -> Callable[[int], np.ndarray]:
        """``predict(obs, deterministic=False)`` of every model: one stacked pass for the Gaussians, and model
        ``j``'s sample drawn when its action is asked for (in seed ``j``'s streams)."""
        obs = th.as_tensor(np.stack([m._last_obs for m in self.models]))  # type: ignore[misc]
        with th.no_grad():
            gaussian = gaussian_forward(self.actor.template, self._actor_params(), obs)

        def action(j: int) -> np.ndarray:
            mine = gaussian.of_seed(j)
            with th.no_grad():
                noise = th.empty(mine.mean.shape, dtype=mine.mean.dtype).normal_()  # Normal.rsample's draw
                squashed, _ = mine.sample(noise)
            return as_predicted(self.models[j], squashed.cpu().numpy())

        return action

    def _actor_params(self) -> dict[str, th.Tensor]:
        """What the stacked actor's forward pass reads: its parameters (CrossQ's adds its running statistics)."""
        return self.actor.params

    def probe(self, obs: th.Tensor) -> None:
        with th.no_grad():
            gaussian = gaussian_forward(self.actor.template, self.actor.params, obs)
            actions, _ = gaussian.sample(th.zeros_like(gaussian.mean))
            critic_forward(self.models[0].critic, self.critic.params, obs, actions)

    def _ent_coefs(self) -> th.Tensor | None:
        """The fixed entropy coefficients ``(N, 1, 1)``, or None when they are learned."""
        if self.log_ent_coef is not None:
            return None
        return th.stack([m.ent_coef_tensor.reshape(1) for m in self.models]).unsqueeze(-1)

    def _entropy_step(
        self, log_prob: th.Tensor, target_entropy: float, fixed: th.Tensor | None, losses: dict[str, list[th.Tensor]]
    ) -> th.Tensor:
        """Every seed's entropy coefficient ``(N, 1, 1)`` for this step, after its own step when it is learned.

        :param log_prob: The actor samples' log-densities ``(N, B, 1)``
        :param target_entropy: The models' target entropy
        :param fixed: The fixed coefficients (:meth:`_ent_coefs`), or None when they are learned
        :param losses: Where the coefficient (and its loss, when learned) of the step are appended
        """
        ent_coef = self._entropy_coefficient(fixed)
        self._ent_coef_update(log_prob, target_entropy, losses)
        losses["ent_coef"].append(ent_coef.reshape(-1))
        return ent_coef

    def _entropy_coefficient(self, fixed: th.Tensor | None) -> th.Tensor:
        """Every seed's entropy coefficient ``(N, 1, 1)`` as it stands now (read before its step)."""
        if self.log_ent_coef is None:
            assert fixed is not None
            return fixed
        return th.exp(self.log_ent_coef.params["log_ent_coef"].detach()).unsqueeze(-1)

    def _ent_coef_update(self, log_prob: th.Tensor, target_entropy: float, losses: dict[str, list[th.Tensor]]) -> None:
        """One Adam step of every seed's learned ``log_ent_coef`` (none when the coefficients are fixed)."""
        if self.log_ent_coef is None or self.ent_coef_optimizer is None:
            return
        log_ent_coef = self.log_ent_coef.params["log_ent_coef"].unsqueeze(-1)
        ent_coef_loss = -(log_ent_coef * (log_prob + target_entropy).detach()).mean(dim=(1, 2))
        losses["ent_coef_loss"].append(ent_coef_loss.detach())
        self.ent_coef_optimizer.zero_grad()
        ent_coef_loss.sum().backward()
        self.ent_coef_optimizer.step()

    def _actor_samples(
        self, actor: Any, step: dict[str, th.Tensor]
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
        """The seeds' squashed actions and log-probabilities on the batch's observations (with gradients) and on
        its next observations (without), from the noise the batch drew for them in SAC's order."""
        gaussian = gaussian_forward(actor, self.actor.params, step["observations"])
        actions_pi, u = gaussian.sample(step["actor_noise"])
        log_prob = gaussian.log_prob(actions_pi, u).unsqueeze(-1)
        with th.no_grad():
            next_gaussian = gaussian_forward(actor, self.actor.params, step["next_observations"])
            next_actions, next_u = next_gaussian.sample(step["next_actor_noise"])
            next_log_prob = next_gaussian.log_prob(next_actions, next_u).unsqueeze(-1)
        return actions_pi, log_prob, next_actions, next_log_prob

    def _actor_update(
        self, ent_coef: th.Tensor, log_prob: th.Tensor, q_pi: th.Tensor, losses: dict[str, list[th.Tensor]]
    ) -> None:
        """One Adam step of every seed's actor on ``ent_coef * log_prob - min(q_pi)`` (the batch's mean, per seed),
        its loss recorded in ``losses["actor"]``; ``q_pi`` holds the critics' values side by side on its last axis."""
        min_q_pi, _ = th.min(q_pi, dim=-1, keepdim=True)
        actor_loss = (ent_coef * log_prob - min_q_pi).mean(dim=(1, 2))
        losses["actor"].append(actor_loss.detach())
        self.actor_optimizer.zero_grad()
        actor_loss.sum().backward()
        self.actor_optimizer.step()

    def train(self, gradient_steps: int, batch_size: int) -> None:
        """``SAC.train(gradient_steps, batch_size)`` for every model; the models hold the results afterwards (their
        optimizer states once read through ``state_dict``, as a save reads them, or after ``close``)."""
        first = self.models[0]
        # SAC.train also puts the policy in training mode: a no-op for the layers the engine runs.
        self._start()
        actor, critic = first.actor, first.critic
        target_entropy = float(first.target_entropy)
        fixed = self._ent_coefs()
        losses: dict[str, list[th.Tensor]] = {"actor": [], "critic": [], "ent_coef": [], "ent_coef_loss": []}
        steps = draw_batches(self.models, self.seeds, self.streams, gradient_steps, batch_size, SAC_NOISE)
        for gradient_step, step in enumerate(steps):
            actions_pi, log_prob, next_actions, next_log_prob = self._actor_samples(actor, step)
            ent_coef = self._entropy_step(log_prob, target_entropy, fixed, losses)
            with th.no_grad():
                next_q = th.cat(
                    critic_forward(critic, self.critic_target.params, step["next_observations"], next_actions), dim=-1
                )
                next_q, _ = th.min(next_q, dim=-1, keepdim=True)
                next_q = next_q - ent_coef * next_log_prob
                discounts: th.Tensor | float = step.get("discounts", first.gamma)
                target_q = step["rewards"] + (1 - step["dones"]) * discounts * next_q
            current_q = critic_forward(critic, self.critic.params, step["observations"], step["actions"])
            critic_loss = 0.5 * th.stack([((q - target_q) ** 2).mean(dim=(1, 2)) for q in current_q]).sum(dim=0)
            losses["critic"].append(critic_loss.detach())
            self.critic_optimizer.zero_grad()
            critic_loss.sum().backward()
            self.critic_optimizer.step()
            # The critic's weights are detached: SAC.train's actor loss also gives them gradients, which the next
            # critic step's zero_grad throws away; the actor's gradient is the same either way.
            frozen = {name: tensor.detach() for name, tensor in self.critic.params.items()}
            q_pi = th.cat(critic_forward(critic, frozen, step["observations"], actions_pi), dim=-1)
            self._actor_update(ent_coef, log_prob, q_pi, losses)
            if gradient_step % first.target_update_interval == 0:
                _polyak(self.critic, self.critic_target, first.tau)
        self._log(gradient_steps, losses)
        self._finish()

    def _log(self, gradient_steps: int, losses: dict[str, list[th.Tensor]]) -> None:
        """What ``SAC.train`` records, per model: its update count and the means of its losses over the steps."""
        means: dict[str, list[Any]] = {
            name: th.stack(values).double().mean(dim=0).tolist() if values else [] for name, values in losses.items()
        }
        for i, model in enumerate(self.models):
            model._n_updates += gradient_steps
            model.logger.record("train/n_updates", model._n_updates, exclude="tensorboard")
            if means["ent_coef"]:
                model.logger.record("train/ent_coef", float(means["ent_coef"][i]))
            if means["actor"]:
                model.logger.record("train/actor_loss", float(means["actor"][i]))
            if means["critic"]:
                model.logger.record("train/critic_loss", float(means["critic"][i]))
            if means["ent_coef_loss"]:
                model.logger.record("train/ent_coef_loss", float(means["ent_coef_loss"][i]))
