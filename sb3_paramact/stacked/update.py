"""SB3's TD3/DDPG gradient step for N seeds at once, over stacked parameters.

:class:`StackedTD3` holds the stacked actor, critic and their targets of N TD3 or DDPG models (DDPG is SB3's
TD3 with ``policy_delay=1`` and no target noise) and one optimizer of the models' class per network, over
the stacked tensors: Adam is elementwise, so one Adam over a stack is one Adam per seed. :meth:`StackedTD3.train`
does what ``TD3.train`` does for every model, in the same order and with each seed's own random streams, and
then writes the new weights back into the models, so that they can act, be evaluated and be saved as ordinary
SB3 models between two calls; each model's optimizer state follows when it is read (``state_dict``, as a save
reads it) and when the group is closed. :class:`StackedGroup` is what every algorithm's group shares (SAC's is
:class:`~sb3_paramact.stacked.sac_update.StackedSAC`); :func:`check_settings` the settings that all of them need.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from typing import Any, ClassVar

import numpy as np
import torch as th
from stable_baselines3 import TD3
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.type_aliases import TrainFreq, TrainFrequencyUnit

from sb3_paramact.stacked.collect import stacked_actions
from sb3_paramact.stacked.modules import NotStackable, StackedModule, actor_forward, critic_forward
from sb3_paramact.stacked.sampling import draw_batches
from sb3_paramact.stacked.settings import check_alike
from sb3_paramact.stacked.streams import SeedStreams


def _refusal(model: Any) -> str | None:
    """Why the engine cannot train ``model``'s settings, or None (its algorithm is its group's to check)."""
    if model.device.type != "cpu":
        return (
            f"the stacked engine runs on the CPU (each seed's random streams are the CPU generators' states), "
            f"the model is on {model.device}: build it with device='cpu'"
        )
    if type(model.replay_buffer) is not ReplayBuffer:
        return f"the stacked engine samples SB3's ReplayBuffer, got {type(model.replay_buffer).__name__}"
    if model.n_envs != 1:
        return f"the stacked engine trains one environment per seed, the model has n_envs={model.n_envs}"
    if not isinstance(model.train_freq, TrainFreq) or model.train_freq.unit != TrainFrequencyUnit.STEP:
        return f"the stacked engine needs train_freq in steps, the model has {model.train_freq}"
    if model.gradient_steps < 0:
        return (
            f"the stacked engine needs a fixed gradient_steps (>= 0), the model has {model.gradient_steps} "
            "(as many as the rollout's steps)"
        )
    batch_norm = ("actor_batch_norm_stats", "critic_batch_norm_stats", "batch_norm_stats")  # TD3's and SAC's
    if any(getattr(model, name, None) for name in batch_norm):
        return "the stacked engine does not run batch normalisation layers"
    if model.use_sde:
        return "the stacked engine does not run gSDE (use_sde=True): build the model with use_sde=False"
    return None


def check_settings(models: Sequence[Any], labels: Sequence[str] | None = None) -> None:
    """Raise :class:`NotStackable` (a ``TypeError``) or ``ValueError`` unless models of a stackable algorithm
    can train together: settings the engine runs, and alike.

    :param models: The models of one group
    :param labels: A name for each model in the messages (default: ``models[i]``), e.g. its seed
    """
    if not models:
        raise ValueError("models must hold at least one model")
    names = list(labels) if labels is not None else [f"models[{i}]" for i in range(len(models))]
    for name, model in zip(names, models, strict=False):
        refusal = _refusal(model)
        if refusal is not None:
            raise NotStackable(f"{refusal} ({name})")
    check_alike(models, labels)


def check_algorithm(model: Any, algorithm: type[OffPolicyAlgorithm], label: str = "the model") -> None:
    """Refuse a model that is not an ``algorithm`` (or subclass), or whose class has a ``train`` of its own (CAPS):
    a group runs ``algorithm``'s own ``train``.

    :raises NotStackable: naming the model's class
    """
    if not isinstance(model, algorithm):
        raise NotStackable(f"a group of {algorithm.__name__} models, got {label}: {type(model).__name__}")
    if type(model).train is not algorithm.train:
        raise NotStackable(
            f"the stacked engine runs {algorithm.__name__}'s own train(), and {type(model).__name__} "
            f"has a train() of its own ({label})"
        )


def _stacked_optimizer(optimizer: th.optim.Optimizer, stack: StackedModule) -> th.optim.Optimizer:
    """An optimizer of ``optimizer``'s class and settings over ``stack``'s trainable tensors, with no state yet."""
    if len(optimizer.param_groups) != 1:
        raise NotStackable("the stacked engine needs SB3's one-group optimizers")
    settings = {key: value for key, value in optimizer.param_groups[0].items() if key != "params"}
    if "foreach" in settings and settings["foreach"] is None and not settings.get("fused"):
        # torch's default for CPU tensors is its loop over tensors; the foreach form does the same arithmetic per
        # element (the same numbers) in fewer calls
        settings["foreach"] = True
    return type(optimizer)(list(stack.params.values()), **settings)


class _OptimizerSync:
    """Copies a stacked optimizer's state into each seed's own optimizer (per-element tensors sliced per seed)."""

    def __init__(self, stacked: th.optim.Optimizer, stack: StackedModule, own: Sequence[th.optim.Optimizer]) -> None:
        self.stacked, self.stack, self.own = stacked, stack, list(own)
        self._pairs: list[tuple[list[th.Tensor], list[th.Tensor]]] | None = None
        self._states = 0

    def load_from_models(self) -> None:
        """Stack the models' optimizer states into the stacked optimizer (a model loaded with its Adam moments)."""
        states = [opt.state for opt in self.own]
        if not any(states):
            return
        for index, (name, stacked) in enumerate(self.stack.params.items()):
            per_seed = [opt.state.get(self.stack.own(i)[index]) for i, opt in enumerate(self.own)]
            if any(s is None for s in per_seed):
                if any(s is not None for s in per_seed):
                    raise ValueError(f"only some models have optimizer state for {name}: train them alike first")
                continue
            state: dict[str, Any] = {}
            for key, first in per_seed[0].items():  # type: ignore[union-attr]
                values = [s[key] for s in per_seed]  # type: ignore[index]
                if isinstance(first, th.Tensor) and first.shape == self.stack.own(0)[index].shape and first.dim() > 0:
                    state[key] = th.stack(values)
                elif all(th.equal(th.as_tensor(v), th.as_tensor(first)) for v in values):
                    state[key] = first.clone() if isinstance(first, th.Tensor) else first
                else:
                    raise ValueError(
                        f"the models' optimizer states differ in {key!r} for {name}: train them alike first"
                    )
            self.stacked.state[stacked] = state

    def _build_pairs(self) -> list[tuple[list[th.Tensor], list[th.Tensor]]]:
        pairs: list[tuple[list[th.Tensor], list[th.Tensor]]] = [([], []) for _ in self.own]
        for index, stacked in enumerate(self.stack.params.values()):
            state = self.stacked.state.get(stacked)
            if not state:
                continue
            for i, opt in enumerate(self.own):
                param = self.stack.own(i)[index]
                mine = opt.state.setdefault(param, {})
                for key, value in state.items():
                    if not isinstance(value, th.Tensor):
                        mine[key] = value
                        continue
                    source = value[i] if value.shape == stacked.shape else value
                    if key not in mine or not isinstance(mine[key], th.Tensor) or mine[key].shape != source.shape:
                        mine[key] = source.detach().clone()
                    pairs[i][0].append(mine[key])
                    pairs[i][1].append(source)
        return pairs

    def copy_to_model(self, i: int) -> None:
        """Write the stacked state into model ``i``'s optimizer (made on first use, then copied in place)."""
        if self._pairs is None or self._states != len(self.stacked.state):  # a tensor's first step made its state
            self._pairs = self._build_pairs()
            self._states = len(self.stacked.state)
        own, source = self._pairs[i]
        if own:
            with th.no_grad():
                th._foreach_copy_(own, source)
        self.own[i].param_groups[0]["lr"] = self.stacked.param_groups[0]["lr"]


class StackedGroup:
    """What the stacked update of every algorithm shares: the models, their streams, the stacked optimizers that
    follow the models' own, and the writing back into the models.

    A subclass stacks its networks (:attr:`stacks`, each written back after an update), makes its optimizers
    with :meth:`_follow_optimizers`, and brackets each update by :meth:`_start` and :meth:`_finish`.

    :param models: The models, built alike (:func:`~sb3_paramact.stacked.settings.check_alike`); their current
        weights and optimizer states are the starting point
    :param streams: The models' random streams
    :param seeds: The index in ``streams`` of each model (default: ``i`` for ``models[i]``)
    """

    #: The algorithm whose ``train`` the group runs (and its subclasses).
    algorithm: ClassVar[type[OffPolicyAlgorithm]]
    #: Whether its actions draw nothing (TD3's, DDPG's): :meth:`predicted_actions` gives them all at once.
    deterministic_actions: ClassVar[bool] = False

    def __init__(self, models: Sequence[Any], streams: SeedStreams, seeds: Sequence[int] | None = None) -> None:
        for i, model in enumerate(models):
            check_algorithm(model, self.algorithm, f"models[{i}]")
        check_settings(models)
        self.seeds = list(range(len(models))) if seeds is None else list(seeds)
        if len(self.seeds) != len(models) or not all(0 <= i < len(streams) for i in self.seeds):
            raise ValueError(f"seeds {self.seeds} do not index {len(models)} models' streams in {len(streams)}")
        self.models = list(models)
        self.streams = streams
        #: Every stacked network, written back into the models after each update.
        self.stacks: list[StackedModule] = []
        #: The stacks that an optimizer trains (their ``requires_grad`` follows the models').
        self.trained: list[StackedModule] = []
        self._optimizer_syncs: list[_OptimizerSync] = []
        self._own_optimizers: list[list[th.optim.Optimizer]] = [[] for _ in self.models]
        # The models' optimizer states are written when something reads them (``state_dict``: a save) or the group
        # closes: nothing else reads them between two updates, and they are most of the tensors to copy.
        self._stale: set[int] = set()
        self._hooks: list[Any] = []

    def _follow_optimizers(self, stack: StackedModule, own: Sequence[th.optim.Optimizer]) -> th.optim.Optimizer:
        """The stacked optimizer of ``stack``, of ``own[0]``'s class and settings, started from the models' states
        (``own[i]`` is model ``i``'s), whose state reaches them when read or when the group closes."""
        optimizer = _stacked_optimizer(own[0], stack)
        sync = _OptimizerSync(optimizer, stack, own)
        sync.load_from_models()
        self._optimizer_syncs.append(sync)
        self.trained.append(stack)
        for i, mine in enumerate(own):
            self._own_optimizers[i].append(mine)
            self._hooks.append(mine.register_state_dict_pre_hook(functools.partial(self._write_optimizers, i)))
        return optimizer

    def _write_optimizers(self, i: int, *_: Any) -> None:
        """Bring model ``i``'s optimizers up to date with the stack (a no-op when they are)."""
        if i in self._stale:
            for sync in self._optimizer_syncs:
                sync.copy_to_model(i)
            self._stale.discard(i)

    def close(self) -> None:
        """Write everything into the models and stop following their reads; the group trains no more."""
        self.copy_to_models()
        for hook in self._hooks:
            hook.remove()
        self._hooks = []

    def _start(self) -> None:
        """Before an update: the models' learning rates (as ``train`` sets them) into the stacked optimizers, their
        ``requires_grad`` flags and any weight a callback changed into the stacks."""
        for model, own in zip(self.models, self._own_optimizers, strict=True):
            model._update_learning_rate(own)
        for sync in self._optimizer_syncs:
            sync.stacked.param_groups[0]["lr"] = sync.own[0].param_groups[0]["lr"]
        for stack in self.trained:  # a lock schedule may change them
            stack.follow_requires_grad()
        for stack in self.stacks:
            stack.copy_from_modules()  # as in train, a change a callback made to a model's weights counts

    def _finish(self) -> None:
        """After an update: the weights into the models; their optimizer states follow when read."""
        for stack in self.stacks:
            stack.copy_to_modules()
        self._stale = set(range(len(self.models)))  # their learning rates are set: _start

    def copy_to_models(self) -> None:
        """Write the stacked weights and optimizer states into the models."""
        for stack in self.stacks:
            stack.copy_to_modules()
        for i in range(len(self.models)):
            self._write_optimizers(i)

    def train(self, gradient_steps: int, batch_size: int) -> None:
        """The algorithm's ``train(gradient_steps, batch_size)`` for every model."""
        raise NotImplementedError

    def step_actions(self) -> Callable[[int], np.ndarray]:
        """The actions of one collection step: one stacked pass for every model's last observation; the result
        gives model ``j``'s action as ``predict`` returns it, ``(1, *shape)``, called in seed ``j``'s streams."""
        raise NotImplementedError

    def predicted_actions(self) -> np.ndarray:
        """Every model's deterministic action as ``predict`` returns it, ``(N, 1, *shape)``, unscaled in one call
        (for models that :func:`~sb3_paramact.stacked.batched.batched_collection` accepts). Only where
        :attr:`deterministic_actions`."""
        raise NotImplementedError

    def probe(self, obs: th.Tensor) -> None:
        """One stacked pass of the actor and the critic on ``obs`` ``(N, B, *obs_shape)`` (raises what cannot run)."""
        raise NotImplementedError


class StackedTD3(StackedGroup):
    """The actor, critic, targets and optimizers of N TD3/DDPG models, stacked, and their common update.

    :param models: The models, built alike (:func:`~sb3_paramact.stacked.settings.check_alike`); their current
        weights and optimizer states are the starting point
    :param streams: The models' random streams
    :param seeds: The index in ``streams`` of each model (default: ``i`` for ``models[i]``)
    """

    algorithm = TD3
    deterministic_actions = True

    def __init__(self, models: Sequence[TD3], streams: SeedStreams, seeds: Sequence[int] | None = None) -> None:
        super().__init__(models, streams, seeds)
        self.actor = StackedModule([m.actor for m in models])
        self.actor_target = StackedModule([m.actor_target for m in models])
        self.critic = StackedModule([m.critic for m in models])
        self.critic_target = StackedModule([m.critic_target for m in models])
        self.stacks = [self.actor, self.actor_target, self.critic, self.critic_target]
        self.actor_optimizer = self._follow_optimizers(self.actor, [m.actor.optimizer for m in models])
        self.critic_optimizer = self._follow_optimizers(self.critic, [m.critic.optimizer for m in models])

    def step_actions(self) -> Callable[[int], np.ndarray]:
        return stacked_actions(self.models, self.actor).__getitem__  # type: ignore[no-any-return]

    def predicted_actions(self) -> np.ndarray:
        return stacked_actions(self.models, self.actor, together=True)

    def probe(self, obs: th.Tensor) -> None:
        with th.no_grad():
            actions = actor_forward(self.actor.template, self.actor.params, obs)
            critic_forward(self.models[0].critic, self.critic.params, obs, actions)

    def train(self, gradient_steps: int, batch_size: int) -> None:
        """``TD3.train(gradient_steps, batch_size)`` for every model; the models hold the results afterwards (their
        optimizer states once read through ``state_dict``, as a save reads them, or after :meth:`close`)."""
        first = self.models[0]
        # TD3.train also puts the policy in training mode: a no-op for the layers the engine runs (no batch
        # normalisation, no dropout), and a walk over every module per seed and step, so it is left out.
        self._start()
        actor, critic = first.actor, first.critic
        clip, delay = first.target_noise_clip, first.policy_delay
        actor_losses, critic_losses = [], []
        n_updates = first._n_updates
        for step in draw_batches(self.models, self.seeds, self.streams, gradient_steps, batch_size):
            n_updates += 1
            with th.no_grad():
                noise = step["noise"].clamp(-clip, clip)
                next_actions = (
                    actor_forward(actor, self.actor_target.params, step["next_observations"]) + noise
                ).clamp(-1, 1)
                next_q = th.cat(
                    critic_forward(critic, self.critic_target.params, step["next_observations"], next_actions), dim=-1
                )
                next_q, _ = th.min(next_q, dim=-1, keepdim=True)
                discounts: th.Tensor | float = step.get("discounts", first.gamma)
                target_q = step["rewards"] + (1 - step["dones"]) * discounts * next_q
            current_q = critic_forward(critic, self.critic.params, step["observations"], step["actions"])
            critic_loss = th.stack([((q - target_q) ** 2).mean(dim=(1, 2)) for q in current_q]).sum(dim=0)
            critic_losses.append(critic_loss.detach())
            self.critic_optimizer.zero_grad()
            critic_loss.sum().backward()
            self.critic_optimizer.step()
            if n_updates % delay == 0:
                actions = actor_forward(actor, self.actor.params, step["observations"])
                # The critic's weights are detached here: TD3.train's actor loss also gives them gradients, which
                # the next critic step's zero_grad throws away; the actor's gradient is the same either way.
                frozen = {name: tensor.detach() for name, tensor in self.critic.params.items()}
                actor_loss = -critic_forward(critic, frozen, step["observations"], actions, first_only=True)[0].mean(
                    dim=(1, 2)
                )
                actor_losses.append(actor_loss.detach())
                self.actor_optimizer.zero_grad()
                actor_loss.sum().backward()
                self.actor_optimizer.step()
                _polyak(self.critic, self.critic_target, first.tau)
                _polyak(self.actor, self.actor_target, first.tau)
        self._log(n_updates, actor_losses, critic_losses)
        self._finish()

    def _log(self, n_updates: int, actor_losses: list[th.Tensor], critic_losses: list[th.Tensor]) -> None:
        critic_means = th.stack(critic_losses).double().mean(dim=0).tolist() if critic_losses else []
        actor_means = th.stack(actor_losses).double().mean(dim=0).tolist() if actor_losses else []
        for i, model in enumerate(self.models):
            model._n_updates = n_updates
            model.logger.record("train/n_updates", n_updates, exclude="tensorboard")
            if actor_means:
                model.logger.record("train/actor_loss", float(np.float64(actor_means[i])))
            if critic_means:
                model.logger.record("train/critic_loss", float(np.float64(critic_means[i])))


def _polyak(source: StackedModule, target: StackedModule, tau: float) -> None:
    """SB3's ``polyak_update`` (the same two in-place operations per tensor), on the stacked tensors at once."""
    targets = list(target.params.values())
    with th.no_grad():
        th._foreach_mul_(targets, 1 - tau)
        th._foreach_add_(targets, [source.params[name] for name in target.params], alpha=tau)
