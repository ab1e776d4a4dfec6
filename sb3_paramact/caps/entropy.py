"""The training step SAC and TQC share (entropy coefficient, critic, actor, target update), with the CAPS terms.

SB3 2.9.2's ``SAC.train`` and sb3-contrib 2.9.2's ``TQC.train`` are the same loop around two different
critics; :class:`EntropyCAPSMixin` is that loop, step for step, and each algorithm supplies its critic's
loss and its estimate of ``Q(s, pi(s))``. With both CAPS weights 0 the training is the algorithm's own, bit
for bit.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.type_aliases import PyTorchObs, ReplayBufferSamples
from stable_baselines3.common.utils import polyak_update

from sb3_paramact.caps.common import CAPSMixin


class EntropyCAPSMixin(CAPSMixin):
    """CAPS for the maximum-entropy algorithms: placed before ``SAC`` or ``TQC``, with their attributes."""

    # The attributes of SAC and TQC that the loop uses (set by their constructors).
    actor: Any
    critic: Any
    critic_target: Any
    policy: Any
    replay_buffer: Any
    log_ent_coef: Any
    ent_coef_optimizer: Any
    ent_coef_tensor: Any
    target_entropy: Any
    target_update_interval: int
    batch_norm_stats: list[th.Tensor]
    batch_norm_stats_target: list[th.Tensor]
    gamma: float
    tau: float

    def _caps_actions(self, observations: PyTorchObs) -> th.Tensor:
        return self.actor(observations, deterministic=True)

    def _critic_loss(
        self, replay_data: ReplayBufferSamples, ent_coef: th.Tensor, discounts: Any, batch_size: int
    ) -> th.Tensor:
        """The critic's loss on ``replay_data`` (its soft target computed without gradients)."""
        raise NotImplementedError

    def _q_pi(self, observations: PyTorchObs, actions_pi: th.Tensor) -> th.Tensor:
        """The critic's estimate of ``Q(s, pi(s))`` that the actor maximises, shape ``(batch, 1)``."""
        raise NotImplementedError

    def _entropy_coefficient(self, log_prob: th.Tensor, losses: list[float]) -> th.Tensor:
        """This step's entropy coefficient; with automatic tuning, also its gradient step (loss appended)."""
        if self.ent_coef_optimizer is None or self.log_ent_coef is None:
            return self.ent_coef_tensor
        ent_coef = th.exp(self.log_ent_coef.detach())  # detached, so that the other losses do not change it
        ent_coef_loss = -(self.log_ent_coef * (log_prob + self.target_entropy).detach()).mean()
        losses.append(ent_coef_loss.item())
        self.ent_coef_optimizer.zero_grad()
        ent_coef_loss.backward()
        self.ent_coef_optimizer.step()
        return ent_coef

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        self.policy.set_training_mode(True)
        optimizers = [self.actor.optimizer, self.critic.optimizer]
        if self.ent_coef_optimizer is not None:
            optimizers += [self.ent_coef_optimizer]
        self._update_learning_rate(optimizers)  # type: ignore[attr-defined]

        ent_coef_losses: list[float] = []
        ent_coefs, actor_losses, critic_losses = [], [], []
        caps_logs: dict[str, list[float]] = {}
        for gradient_step in range(gradient_steps):
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[attr-defined]
            discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
            if self.use_sde:  # type: ignore[attr-defined]
                self.actor.reset_noise()
            actions_pi, log_prob = self.actor.action_log_prob(replay_data.observations)
            log_prob = log_prob.reshape(-1, 1)
            ent_coef = self._entropy_coefficient(log_prob, ent_coef_losses)
            ent_coefs.append(ent_coef.item())

            critic_loss = self._critic_loss(replay_data, ent_coef, discounts, batch_size)
            critic_losses.append(critic_loss.item())
            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            self.critic.optimizer.step()

            actor_loss = (ent_coef * log_prob - self._q_pi(replay_data.observations, actions_pi)).mean()
            penalty = self._caps_penalty(replay_data.observations, replay_data.next_observations, caps_logs)
            if penalty is not None:
                actor_loss = actor_loss + penalty
            actor_losses.append(actor_loss.item())
            self.actor.optimizer.zero_grad()
            actor_loss.backward()
            self.actor.optimizer.step()

            if gradient_step % self.target_update_interval == 0:
                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                # Copy running stats, see SB3 issue #996
                polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)

        self._n_updates += gradient_steps  # type: ignore[attr-defined]
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")  # type: ignore[attr-defined]
        self.logger.record("train/ent_coef", np.mean(ent_coefs))  # type: ignore[attr-defined]
        self.logger.record("train/actor_loss", np.mean(actor_losses))  # type: ignore[attr-defined]
        self.logger.record("train/critic_loss", np.mean(critic_losses))  # type: ignore[attr-defined]
        if len(ent_coef_losses) > 0:
            self.logger.record("train/ent_coef_loss", np.mean(ent_coef_losses))  # type: ignore[attr-defined]
        self._record_caps(caps_logs)
