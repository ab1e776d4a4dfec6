"""CAPS for sb3-contrib's TQC: its training step with the CAPS terms, on the mean action, in the actor loss.

Needs sb3-contrib (``pip install "sb3-paramact[contrib]"``; rl-zoo3 installs it too).
"""

from __future__ import annotations

from typing import Any, TypeVar

import torch as th
from sb3_contrib import TQC
from sb3_contrib.common.utils import quantile_huber_loss
from stable_baselines3.common.type_aliases import MaybeCallback, PyTorchObs, ReplayBufferSamples

from sb3_paramact.caps.entropy import EntropyCAPSMixin

SelfCAPSTQC = TypeVar("SelfCAPSTQC", bound="CAPSTQC")


class CAPSTQC(EntropyCAPSMixin, TQC):
    """TQC with CAPS smoothness regularisation of the actor (Mysore et al., 2021).

    Takes every argument of :class:`sb3_contrib.TQC`, plus those of
    :class:`~sb3_paramact.caps.common.CAPSMixin`. As for :class:`~sb3_paramact.caps.CAPSSAC`, ``pi(s)`` is
    the deterministic (mean) action; the loss is TQC's plus ``lambda_T L_T + lambda_S L_S``, and with both
    weights 0 the training is TQC's, bit for bit.
    """

    def learn(
        self: SelfCAPSTQC,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "CAPSTQC",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfCAPSTQC:
        return super().learn(total_timesteps, callback, log_interval, tb_log_name, reset_num_timesteps, progress_bar)

    def _critic_loss(
        self, replay_data: ReplayBufferSamples, ent_coef: th.Tensor, discounts: Any, batch_size: int
    ) -> th.Tensor:
        # sb3-contrib 2.9.2's TQC.train: the truncated mixture of quantiles as the soft target.
        with th.no_grad():
            next_actions, next_log_prob = self.actor.action_log_prob(replay_data.next_observations)
            next_quantiles = self.critic_target(replay_data.next_observations, next_actions)
            # Sort and drop the top quantiles of each net, against overestimation
            n_target_quantiles = (
                self.critic.quantiles_total - self.top_quantiles_to_drop_per_net * self.critic.n_critics
            )
            next_quantiles, _ = th.sort(next_quantiles.reshape(batch_size, -1))
            next_quantiles = next_quantiles[:, :n_target_quantiles]
            target_quantiles = next_quantiles - ent_coef * next_log_prob.reshape(-1, 1)
            target_quantiles = replay_data.rewards + (1 - replay_data.dones) * discounts * target_quantiles
            target_quantiles.unsqueeze_(dim=1)
        current_quantiles = self.critic(replay_data.observations, replay_data.actions)
        return quantile_huber_loss(current_quantiles, target_quantiles, sum_over_quantiles=False)

    def _q_pi(self, observations: PyTorchObs, actions_pi: th.Tensor) -> th.Tensor:
        return self.critic(observations, actions_pi).mean(dim=2).mean(dim=1, keepdim=True)
