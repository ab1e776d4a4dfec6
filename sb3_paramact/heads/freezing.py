"""Freezing part of a trained actor: its trunk (head-only fine-tuning) or its action head.

The paper's claim: when an actuator changes, fine-tuning only the parameterised activation layers (the
``k`` and ``x0`` branches) should suffice, instead of retraining the whole policy. :func:`freeze_trunk`
makes that possible on a trained model with a :class:`~sb3_paramact.td3.policies.ParamTanhPolicy` (or, for a
fair comparison, a :class:`~sb3_paramact.td3.policies.ClassicTanhPolicy`, whose two baseline head layers then
train: the same number of parameters as the ``k`` and ``x0`` branches). :func:`freeze_head` is the mirror
image, used by :class:`~sb3_paramact.heads.schedule.LockUnlockSchedule` to alternate the two.

Any off-policy model whose actor has an action head ``actor.head`` works (TD3 and DDPG with this package's
policies). What happens to a frozen part:

- actor: its parameters get ``requires_grad=False`` and no gradient. They stay in the actor's optimizer,
  which therefore keeps the layout SB3 built (so that ``model.save`` writes a file that loads), but
  torch's optimizers skip parameters without a gradient: no update, no weight decay, and their optimizer
  state (e.g. Adam's moments) stays as it was, to be used again after :func:`unfreeze`;
- actor target: with ``sync_target=True`` (the default) its part is set to the actor's once, at freezing;
  SB3's Polyak update ``t <- (1 - tau) t + tau a`` then keeps it equal to the actor's up to float32
  rounding (the update of two equal tensors is not exact; the error stays below about ``ulp / tau``).
  With ``sync_target=False`` it keeps following the actor by Polyak averaging, as in plain training;
- critic (and its target): always trainable. The critic is the actor's only learning signal, and it has to
  learn the values of the changed actuators; SB3's train step also back-propagates the critic loss, which
  fails if no critic parameter requires gradients.

With ``share_features_extractor=True`` the actor's features extractor *is* the critic's: if it has
parameters, freezing the trunk also freezes the features the critic reads, so :func:`freeze_trunk`
refuses unless ``freeze_shared_extractor=True``.

The ``requires_grad`` flags are not in a saved file: a loaded model trains everything until
:func:`freeze_trunk` or :func:`freeze_head` is called again (:class:`~sb3_paramact.heads.schedule.LockUnlockSchedule`
does so from ``model.num_timesteps``).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Literal

import torch as th
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from torch import nn

#: What :func:`frozen_part` reports: the actor's frozen part, or ``None`` when everything trains.
FrozenPart = Literal["trunk", "head"] | None


def _check_model(model: OffPolicyAlgorithm) -> nn.Module:
    """The model's actor, if the model is an SB3 off-policy model whose actor has an action head."""
    if not isinstance(model, OffPolicyAlgorithm):
        raise TypeError(
            f"model must be a stable_baselines3 off-policy model (TD3, DDPG, ...), got {type(model).__name__}"
        )
    actor = getattr(model, "actor", None)
    if not isinstance(actor, nn.Module) or not isinstance(getattr(actor, "head", None), nn.Module):
        raise TypeError(
            "freezing needs an actor with an action head (actor.head): a ParamTanhPolicy or ClassicTanhPolicy "
            f"actor (or their Cnn/MultiInput forms), got {type(actor).__name__} from {type(model.policy).__name__}"
        )
    return actor


def head_parameters(actor: nn.Module) -> list[nn.Parameter]:
    """The parameters of ``actor.head`` (the ``k``/``x0`` branches, or the classic head's two layers)."""
    return list(actor.head.parameters())  # type: ignore[union-attr,operator]


def trunk_parameters(actor: nn.Module) -> list[nn.Parameter]:
    """The actor's other parameters: features extractor and trunk ``mu`` (the observer and policy layers)."""
    head = {id(p) for p in head_parameters(actor)}
    return [p for p in actor.parameters() if id(p) not in head]


def trunk_state(actor: nn.Module) -> dict[str, th.Tensor]:
    """Copies of the trunk's parameters and buffers (CrossQ's normalisation statistics): what a frozen trunk keeps."""
    return {name: value.detach().clone() for name, value in actor.state_dict().items() if not name.startswith("head.")}


_PARTS = {"trunk": trunk_parameters, "head": head_parameters}


def _actors(model: OffPolicyAlgorithm) -> list[nn.Module]:
    """The actor and, if the algorithm has one, its target."""
    target = getattr(model, "actor_target", None)
    return [model.actor] if target is None else [model.actor, target]  # type: ignore[attr-defined]


def _freeze(model: OffPolicyAlgorithm, part: Literal["trunk", "head"], sync_target: bool) -> None:
    """Make ``part`` of the actor (and its target) frozen and the other part and the critic trainable."""
    other = "head" if part == "trunk" else "trunk"
    actors = _actors(model)
    if sync_target and len(actors) == 2:
        with th.no_grad():
            for parameter, target_parameter in zip(_PARTS[part](actors[0]), _PARTS[part](actors[1]), strict=True):
                target_parameter.copy_(parameter)
    for network in actors:
        for parameter in _PARTS[other](network):
            parameter.requires_grad_(True)
        for parameter in _PARTS[part](network):
            parameter.requires_grad_(False)
            parameter.grad = None  # an optimizer skips a parameter without a gradient: no step, no weight decay
    _set_critic_trainable(model)


def _set_critic_trainable(model: OffPolicyAlgorithm) -> None:
    """Every critic parameter trains, except a shared features extractor that the actor has frozen."""
    shared = _shared_extractor_parameters(model)
    frozen_shared = {id(p) for p in shared if not p.requires_grad}
    for network in (model.critic, getattr(model, "critic_target", None)):  # type: ignore[attr-defined]
        if network is not None:
            for parameter in network.parameters():
                if id(parameter) not in frozen_shared:
                    parameter.requires_grad_(True)


def _shared_extractor_parameters(model: OffPolicyAlgorithm) -> list[nn.Parameter]:
    if not getattr(model.policy, "share_features_extractor", False):
        return []
    return list(model.actor.features_extractor.parameters())  # type: ignore[attr-defined,union-attr]


def freeze_trunk(model: OffPolicyAlgorithm, *, freeze_shared_extractor: bool = False, sync_target: bool = True) -> None:
    """Freeze the features extractor and trunk of the actor and its target; only the head (and critic) train.

    :param model: A TD3 or DDPG model with a ParamTanh or ClassicTanh actor (any actor with ``head``)
    :param freeze_shared_extractor: With ``share_features_extractor=True``, also freeze the extractor the
        critic shares (otherwise that case raises if the extractor has parameters)
    :param sync_target: Set the target actor's trunk to the actor's now (it then stays equal to it)
    :raises TypeError: for another model or actor type
    :raises ValueError: for a shared features extractor with parameters, unless ``freeze_shared_extractor``
    """
    _check_model(model)
    if _shared_extractor_parameters(model) and not freeze_shared_extractor:
        raise ValueError(
            "the actor shares its features extractor with the critic (share_features_extractor=True), so "
            "freezing it would also freeze the features the critic reads; pass freeze_shared_extractor=True to do "
            "so, or train the model with share_features_extractor=False"
        )
    _freeze(model, "trunk", sync_target)


def freeze_head(model: OffPolicyAlgorithm, *, sync_target: bool = True) -> None:
    """Freeze the action head of the actor and its target; the trunk (with its features extractor) and critic train.

    :param model: A TD3 or DDPG model with a ParamTanh or ClassicTanh actor (any actor with ``head``)
    :param sync_target: Set the target actor's head to the actor's now (it then stays equal to it)
    :raises TypeError: for another model or actor type
    """
    _check_model(model)
    _freeze(model, "head", sync_target)


def unfreeze(model: OffPolicyAlgorithm) -> None:
    """Undo :func:`freeze_trunk` or :func:`freeze_head`: every actor and critic parameter trains.

    :param model: A TD3 or DDPG model with a ParamTanh or ClassicTanh actor (any actor with ``head``)
    """
    _check_model(model)
    for network in _actors(model):
        for parameter in network.parameters():
            parameter.requires_grad_(True)
    _set_critic_trainable(model)


def frozen_part(model: OffPolicyAlgorithm) -> FrozenPart:
    """``"trunk"`` or ``"head"`` if that part of the actor is frozen (none of it requires gradients), else ``None``."""
    actor = _check_model(model)
    for part, parameters in _PARTS.items():
        selected = parameters(actor)
        if selected and not any(p.requires_grad for p in selected):
            return part  # type: ignore[return-value]
    return None


def is_trunk_frozen(model: OffPolicyAlgorithm) -> bool:
    """Whether :func:`freeze_trunk` is in effect (no trunk parameter of the actor requires gradients)."""
    return frozen_part(model) == "trunk"


def is_head_frozen(model: OffPolicyAlgorithm) -> bool:
    """Whether :func:`freeze_head` is in effect (no head parameter of the actor requires gradients)."""
    return frozen_part(model) == "head"


def _updated_numel(optimizer: th.optim.Optimizer) -> int:
    return sum(p.numel() for group in optimizer.param_groups for p in group["params"] if p.requires_grad)


def _numel(parameters: Iterable[nn.Parameter]) -> int:
    return sum(p.numel() for p in parameters)


def trainable_parameter_counts(model: OffPolicyAlgorithm) -> dict[str, int]:
    """Numbers of scalar parameters that train and that are frozen, per network.

    :param model: A TD3 or DDPG model
    :return: ``actor_trainable``, ``actor_frozen``, ``actor_head``, ``actor_optimizer`` (those the actor's
        optimizer updates: held by it and trainable), ``critic_trainable``, ``critic_frozen``, ``critic_optimizer``
    """
    counts: dict[str, int] = {}
    for name, network in (("actor", model.actor), ("critic", model.critic)):  # type: ignore[attr-defined]
        counts[f"{name}_trainable"] = _numel(p for p in network.parameters() if p.requires_grad)
        counts[f"{name}_frozen"] = _numel(p for p in network.parameters() if not p.requires_grad)
        counts[f"{name}_optimizer"] = _updated_numel(network.optimizer)  # type: ignore[arg-type]
    head = getattr(model.actor, "head", None)  # type: ignore[attr-defined]
    counts["actor_head"] = _numel(head.parameters()) if isinstance(head, nn.Module) else 0
    return counts
