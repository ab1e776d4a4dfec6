"""CAPS for SAC: SB3's SAC training step with the CAPS terms, on the mean action, in the actor loss."""

from __future__ import annotations

from typing import Any, TypeVar

import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.type_aliases import MaybeCallback, PyTorchObs, ReplayBufferSamples
from torch.nn import functional as F

from sb3_paramact.caps.entropy import EntropyCAPSMixin

SelfCAPSSAC = TypeVar("SelfCAPSSAC", bound="CAPSSAC")


class CAPSSAC(EntropyCAPSMixin, SAC):
    """SAC with CAPS smoothness regularisation of the actor (Mysore et al., 2021).

    Takes every argument of :class:`~stable_baselines3.SAC`, plus those of
    :class:`~sb3_paramact.caps.common.CAPSMixin`. ``pi(s)`` is the deterministic (mean) action
    ``tanh(mu(s))``, so the regulariser draws no action and does not act on
    ``log_std``. The loss is SAC's ``(alpha log pi - min Q).mean()`` plus ``lambda_T L_T + lambda_S L_S``;
    with both weights 0 the training is SAC's, bit for bit. Episode ends, n-step returns and logging as in
    :class:`~sb3_paramact.caps.CAPSTD3`.
    """

    def learn(
        self: SelfCAPSSAC,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "CAPSSAC",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfCAPSSAC:
        return super().learn(total_timesteps, callback, log_interval, tb_log_name, reset_num_timesteps, progress_bar)

    def _critic_loss(
        self, replay_data: ReplayBufferSamples, ent_coef: th.Tensor, discounts: Any, batch_size: int
    ) -> th.Tensor:
        # SB3 2.9.2's SAC.train: the soft target of the clipped double Q.
        with th.no_grad():
            next_actions, next_log_prob = self.actor.action_log_prob(replay_data.next_observations)
            next_q_values = th.cat(self.critic_target(replay_data.next_observations, next_actions), dim=1)
            next_q_values, _ = th.min(next_q_values, dim=1, keepdim=True)
            next_q_values = next_q_values - ent_coef * next_log_prob.reshape(-1, 1)
            target_q_values = replay_data.rewards + (1 - replay_data.dones) * discounts * next_q_values
        current_q_values = self.critic(replay_data.observations, replay_data.actions)
        critic_loss = 0.5 * sum(F.mse_loss(current_q, target_q_values) for current_q in current_q_values)
        assert isinstance(critic_loss, th.Tensor)
        return critic_loss

    def _q_pi(self, observations: PyTorchObs, actions_pi: th.Tensor) -> th.Tensor:
        min_qf_pi, _ = th.min(th.cat(self.critic(observations, actions_pi), dim=1), dim=1, keepdim=True)
        return min_qf_pi
