"""TD3/DDPG actors and policies whose last activation is the parameterised tanh or the classic baseline."""

from __future__ import annotations

import torch as th
from stable_baselines3.common.type_aliases import PyTorchObs
from stable_baselines3.td3.policies import Actor, TD3Policy
from torch import nn

from sb3_paramact.heads.layers import ClassicTanh, ParamTanh
from sb3_paramact.heads.policy import ClassicHeadPolicy, HeadActorMixin, ParamHeadPolicy, observation_forms


class _HeadActor(HeadActorMixin, Actor):
    """SB3's TD3 actor with its final ``nn.Tanh`` replaced by an action head.

    ``mu`` is SB3's own MLP (same layers, same initialisation) without the final ``Tanh``, so it produces
    the pre-action ``x`` and its weights are interchangeable with those of an ``MlpPolicy`` actor.
    """

    def _fit_to_head(self) -> None:
        # Drop the final nn.Tanh that create_mlp(squash_output=True) appended: the head replaces it.
        self.mu = nn.Sequential(*list(self.mu)[:-1])


class ParamTanhActor(_HeadActor):
    """TD3/DDPG actor whose action is ``tanh(k * x - k * x0)`` with learned ``k`` and ``x0`` per actuator.

    The arguments are SB3's TD3 ``Actor``'s, and a parameterised ``head_options``.
    """

    head: ParamTanh
    parameterised = True

    def _pre_action_and_branch_input(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        if self.branch_from == "pre_action":
            x = self.mu(features)
            return x, x
        hidden = features
        for layer in list(self.mu)[:-1]:
            hidden = layer(hidden)
        return self.mu[-1](hidden), hidden

    def forward(self, obs: th.Tensor) -> th.Tensor:
        features = self.extract_features(obs, self.features_extractor)
        x, branch_input = self._pre_action_and_branch_input(features)
        return self.head(x, branch_input)

    def activation_parameters(self, obs: PyTorchObs) -> tuple[th.Tensor, th.Tensor]:
        """Return the learned ``(k, x0)`` for a batch of (preprocessed) observations.

        :param obs: Observations as the actor's ``forward`` takes them
        :return: Two tensors of shape ``(batch, n_actuators)``
        """
        features = self.extract_features(obs, self.features_extractor)  # type: ignore[arg-type]
        _, branch_input = self._pre_action_and_branch_input(features)
        return self.head.activation_parameters(branch_input)


class ClassicTanhActor(_HeadActor):
    """TD3/DDPG actor with the paper's baseline head: ``x -> FC(n, n) -> tanh -> FC(n, n) -> tanh``.

    It has exactly as many parameters as a :class:`ParamTanhActor` with ``branch_from="pre_action"``.
    The arguments are :class:`ParamTanhActor`'s, with a classic ``head_options``.

    The arguments are SB3's TD3 ``Actor``'s, and a classic ``head_options``.
    """

    head: ClassicTanh
    parameterised = False

    def forward(self, obs: th.Tensor) -> th.Tensor:
        features = self.extract_features(obs, self.features_extractor)
        return self.head(self.mu(features))


class ParamTanhPolicy(ParamHeadPolicy, TD3Policy):
    """TD3/DDPG policy whose actor ends in the parameterised activation ``tanh(k * x - k * x0)``.

    Use it as ``TD3("ParamTanhPolicy", env)`` or ``DDPG("ParamTanhPolicy", env)`` after
    ``import sb3_paramact``. The head options go into ``policy_kwargs`` and are saved with the model; the
    arguments are :class:`~sb3_paramact.heads.policy.ParamHeadPolicy`'s (``TD3Policy``'s among ``kwargs``).
    """

    actor_class = ParamTanhActor
    actor: ParamTanhActor
    actor_target: ParamTanhActor


class ClassicTanhPolicy(ClassicHeadPolicy, TD3Policy):
    """TD3/DDPG policy with the paper's baseline actor head ``x -> FC -> tanh -> FC -> tanh``.

    Same parameter count as :class:`ParamTanhPolicy` with ``branch_from="pre_action"``; the arguments are
    :class:`~sb3_paramact.heads.policy.ClassicHeadPolicy`'s.
    """

    actor_class = ClassicTanhActor
    actor: ClassicTanhActor
    actor_target: ClassicTanhActor


POLICY_ALIASES: dict[str, type[TD3Policy]] = observation_forms(ParamTanhPolicy, ClassicTanhPolicy)
CnnParamTanhPolicy = POLICY_ALIASES["CnnParamTanhPolicy"]
MultiInputParamTanhPolicy = POLICY_ALIASES["MultiInputParamTanhPolicy"]
CnnClassicTanhPolicy = POLICY_ALIASES["CnnClassicTanhPolicy"]
MultiInputClassicTanhPolicy = POLICY_ALIASES["MultiInputClassicTanhPolicy"]
