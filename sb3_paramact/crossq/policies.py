"""sb3-contrib's CrossQ with the stochastic head actors (:mod:`sb3_paramact.heads.stochastic`).

Imports ``sb3_contrib`` (the ``contrib`` extra: ``pip install "sb3-paramact[contrib]"``); ``import
sb3_paramact`` imports this module only when sb3-contrib is installed. CrossQ's actor is SAC's squashed
Gaussian with Batch Renormalization in its trunk (``latent_pi``); the head sits after the trunk, on the
Gaussian mean (or on the normalised last hidden layer, ``branch_from="features"``), so it has no
normalisation of its own and its parameters are those of the SAC head. The critic is CrossQ's own.

sb3-contrib registers only ``MlpPolicy`` on CrossQ. Here the Cnn forms are CrossQ's policy with ``NatureCNN`` as
features extractor, as for the other families; there are no MultiInput forms, and a ``Dict`` observation space
is refused: CrossQ's training step concatenates the observation tensors of a batch, which a ``Dict`` batch is not.
"""

from __future__ import annotations

from typing import Any

from gymnasium import spaces
from sb3_contrib.crossq.policies import Actor, CrossQPolicy
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

from sb3_paramact.heads.freezing import trunk_parameters
from sb3_paramact.heads.policy import ClassicHeadPolicy, ParamHeadPolicy, observation_forms
from sb3_paramact.heads.stochastic import StochasticClassicHead, StochasticParamHead


class _FrozenTrunkStatistics(Actor):  # type: ignore[misc]
    """CrossQ's actor whose frozen trunk also keeps its normalisation statistics.

    CrossQ puts the actor's Batch Renorm layers in training mode for the actor loss, which updates their
    running statistics and normalises by the batch's. With the trunk frozen (head-only fine-tuning,
    :func:`~sb3_paramact.heads.freezing.freeze_trunk`) the trunk must stay the function it was: its layers
    then stay in evaluation mode (running statistics, not updated).
    """

    def set_bn_training_mode(self, mode: bool) -> None:
        """Set the Batch Renorm layers' training mode; always ``False`` while the trunk is frozen."""
        frozen = not any(parameter.requires_grad for parameter in trunk_parameters(self))
        super().set_bn_training_mode(mode and not frozen)


class CrossQParamTanhActor(StochasticParamHead, _FrozenTrunkStatistics):  # type: ignore[misc]
    """CrossQ actor: ``u ~ N(mu, sigma)``, action ``tanh(k (u - x0))`` with learned ``k`` and ``x0`` per actuator.

    The arguments are sb3-contrib's CrossQ ``Actor``'s (``batch_norm``, ``renorm_warmup_steps``, ...), and a
    parameterised ``head_options``.
    """


class CrossQClassicTanhActor(StochasticClassicHead, _FrozenTrunkStatistics):  # type: ignore[misc]
    """CrossQ baseline actor: mean ``W_2 tanh(W_1 mu + c_1) + c_2``, ``u ~ N(mean, sigma)``, action ``tanh(u)``.

    The arguments are sb3-contrib's CrossQ ``Actor``'s, and a classic ``head_options``.
    """


class _CrossQHeadPolicy:
    """Refuses ``Dict`` observations, which CrossQ's training step cannot batch."""

    def _take_head_options(
        self,
        options: Any,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        features_extractor_class: type[BaseFeaturesExtractor] | None,
        net_arch: Any = None,
    ) -> type[BaseFeaturesExtractor]:
        if isinstance(observation_space, spaces.Dict):
            raise ValueError(
                f"{type(self).__name__}: CrossQ cannot train on a Dict observation space (its training step "
                "concatenates the batch's observation tensors); sb3-contrib's CrossQ has no MultiInputPolicy either"
            )
        return super()._take_head_options(  # type: ignore[misc,no-any-return]
            options, observation_space, action_space, features_extractor_class, net_arch
        )


class ParamTanhCrossQPolicy(_CrossQHeadPolicy, ParamHeadPolicy, CrossQPolicy):  # type: ignore[misc]
    """CrossQ policy whose actor squashes its Gaussian sample by ``tanh(k (u - x0))`` (``CrossQ("ParamTanhPolicy")``).

    The arguments are :class:`~sb3_paramact.heads.policy.ParamHeadPolicy`'s (``batch_norm``,
    ``renorm_warmup_steps`` and CrossQ's other arguments among ``kwargs``).
    """

    actor_class = CrossQParamTanhActor
    actor: CrossQParamTanhActor  # type: ignore[assignment]


class ClassicTanhCrossQPolicy(_CrossQHeadPolicy, ClassicHeadPolicy, CrossQPolicy):  # type: ignore[misc]
    """CrossQ policy with the matched baseline actor (``CrossQ("ClassicTanhPolicy", env)``).

    The arguments are :class:`~sb3_paramact.heads.policy.ClassicHeadPolicy`'s.
    """

    actor_class = CrossQClassicTanhActor
    actor: CrossQClassicTanhActor  # type: ignore[assignment]


CROSSQ_POLICY_ALIASES: dict[str, type[BasePolicy]] = observation_forms(
    ParamTanhCrossQPolicy, ClassicTanhCrossQPolicy, prefixes=("Cnn",)
)
CnnParamTanhCrossQPolicy = CROSSQ_POLICY_ALIASES["CnnParamTanhPolicy"]
CnnClassicTanhCrossQPolicy = CROSSQ_POLICY_ALIASES["CnnClassicTanhPolicy"]
