"""N networks of one structure as one: their parameters stacked on a leading seed axis, run with batched products.

The forward pass walks the package's own modules (SB3's ``mlp`` layers, the actors' heads, SB3's critics) and
runs each layer on the stacked weights: an ``nn.Linear`` becomes one ``baddbmm`` for all seeds, an elementwise
activation is applied as it is, a head calls its own squash. Seed ``i``'s slice of every result is what its own
module computes, up to float32 rounding of a batched product against a single one.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch as th
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.td3.policies import Actor
from torch import nn

from sb3_paramact.heads.layers import ClassicTanh, ParamTanh
from sb3_paramact.stacked.batch_renorm import batch_renorm, is_renorm
from sb3_paramact.td3.policies import ClassicTanhActor, ParamTanhActor

Params = dict[str, th.Tensor]

#: Layers without parameters that act elementwise, so that a seed axis in front changes nothing.
ELEMENTWISE: tuple[type[nn.Module], ...] = (
    nn.ReLU, nn.Tanh, nn.LeakyReLU, nn.ELU, nn.SELU, nn.GELU, nn.SiLU, nn.Sigmoid, nn.Softplus, nn.Mish,
    nn.Identity, nn.Hardtanh, nn.ReLU6, nn.CELU, nn.Tanhshrink,
)  # fmt: skip


class NotStackable(TypeError):
    """A module the stacked forward pass does not know; the message names it and what is supported."""


def _sub(params: Params, prefix: str) -> Params:
    """The entries of ``params`` under ``prefix.``, with the prefix taken off."""
    start = f"{prefix}."
    return {name[len(start) :]: tensor for name, tensor in params.items() if name.startswith(start)}


def linear(params: Params, x: th.Tensor) -> th.Tensor:
    """``nn.Linear`` for every seed at once: ``x`` ``(N, B, in)``, weight ``(N, out, in)``, bias ``(N, out)``."""
    weight = params["weight"].transpose(1, 2)
    if "bias" in params:
        return th.baddbmm(params["bias"].unsqueeze(1), x, weight)
    return th.bmm(x, weight)


def sequential(module: nn.Module | list[tuple[str, nn.Module]], params: Params, x: th.Tensor) -> th.Tensor:
    """An ``nn.Sequential`` (or some of its named layers) of ``nn.Linear``, elementwise layers and sb3-contrib's
    ``BatchRenorm`` (CrossQ's; ``params`` then holds its running statistics too), SB3's ``create_mlp``, on stacked
    weights."""
    layers = list(module.named_children()) if isinstance(module, nn.Module) else module
    for name, layer in layers:
        if isinstance(layer, nn.Linear):
            x = linear(_sub(params, name), x)
        elif isinstance(layer, ELEMENTWISE):
            x = layer(x)
        elif is_renorm(layer):
            x = batch_renorm(layer, _sub(params, name), x)
        else:
            raise NotStackable(
                "the stacked engine runs nn.Linear and elementwise activations "
                f"({', '.join(c.__name__ for c in ELEMENTWISE)}) and CrossQ's BatchRenorm in an actor's or critic's "
                "layers, "
                f"got {type(layer).__name__}"
            )
    return x


def _features(module: nn.Module, obs: th.Tensor) -> th.Tensor:
    """The flat features of a stacked batch of observations ``(N, B, *obs_shape)`` (``FlattenExtractor`` only)."""
    extractor = getattr(module, "features_extractor", None)
    if not isinstance(extractor, FlattenExtractor):
        raise NotStackable(
            "the stacked engine needs flat (Box) observations with SB3's FlattenExtractor, "
            f"got {type(extractor).__name__}"
        )
    space: Any = module.observation_space
    processed = preprocess_obs(obs, space, normalize_images=bool(module.normalize_images))
    assert isinstance(processed, th.Tensor)
    return processed.reshape(*obs.shape[:2], -1).float()


def param_head(head: ParamTanh, params: Params, x: th.Tensor, branch_input: th.Tensor) -> th.Tensor:
    """The parameterised head on stacked weights: ``head``'s own slope bound and squash."""
    if head.weight_norm:
        raise NotStackable("the stacked engine does not run weight-normalised heads (weight_norm=True)")
    k, x0 = head.from_branches(linear(_sub(params, "branches"), branch_input))
    return head.squash_with(x, k, x0)


def classic_head(head: ClassicTanh, params: Params, x: th.Tensor) -> th.Tensor:
    """The classic head ``tanh(W_2 tanh(W_1 x + c_1) + c_2)`` on stacked weights."""
    if head.weight_norm:
        raise NotStackable("the stacked engine does not run weight-normalised heads (weight_norm=True)")
    return th.tanh(linear(_sub(params, "output"), th.tanh(linear(_sub(params, "hidden"), x))))


def actor_forward(actor: nn.Module, params: Params, obs: th.Tensor) -> th.Tensor:
    """The deterministic action of every seed's TD3/DDPG actor, ``(N, B, n_actions)`` in [-1, 1]."""
    features = _features(actor, obs)
    mu_params = _sub(params, "mu")
    if isinstance(actor, ParamTanhActor):
        layers = list(actor.mu.named_children())
        if actor.branch_from == "pre_action":
            x = sequential(actor.mu, mu_params, features)
            return param_head(actor.head, _sub(params, "head"), x, x)
        hidden = sequential(layers[:-1], mu_params, features)
        x = sequential(layers[-1:], mu_params, hidden)
        return param_head(actor.head, _sub(params, "head"), x, hidden)
    if isinstance(actor, ClassicTanhActor):
        return classic_head(actor.head, _sub(params, "head"), sequential(actor.mu, mu_params, features))
    if type(actor) is Actor:  # SB3's own MlpPolicy actor: its mu ends in nn.Tanh
        return sequential(actor.mu, mu_params, features)
    raise NotStackable(
        "the stacked engine runs SB3's TD3 actor and the package's ParamTanh/ClassicTanh actors, "
        f"got {type(actor).__name__}"
    )


def critic_forward(
    critic: nn.Module, params: Params, obs: th.Tensor, actions: th.Tensor, first_only: bool = False
) -> list[th.Tensor]:
    """Every seed's Q-values, one ``(N, B, 1)`` tensor per Q-network of SB3's ``ContinuousCritic``.

    :param first_only: Only the first Q-network (the actor's loss, as SB3's ``q1_forward``)
    """
    with th.set_grad_enabled(th.is_grad_enabled() and not critic.share_features_extractor):  # type: ignore[attr-defined]
        features = _features(critic, obs)
    q_input = th.cat([features, actions], dim=-1)
    q_networks: list[nn.Module] = list(critic.q_networks)  # type: ignore[arg-type]
    nets = q_networks[:1] if first_only else q_networks
    names = {id(module): name for name, module in critic.named_children()}  # SB3 registers them as qf0, qf1, ...
    return [sequential(net, _sub(params, names[id(net)]), q_input) for net in nets]


class StackedModule:
    """The parameters of N modules with one structure, stacked along a leading seed axis.

    :param modules: The N modules (seed ``i`` is ``modules[i]``); their parameters are copied, not shared
    :raises ValueError: if the modules' parameter names or shapes differ
    """

    def __init__(self, modules: Sequence[nn.Module]) -> None:
        if not modules:
            raise ValueError("modules must hold at least one module")
        self.modules = list(modules)
        self.template = self.modules[0]
        self._stack([dict(m.named_parameters()) for m in self.modules])

    @classmethod
    def of_tensors(cls, tensors: Sequence[Params]) -> StackedModule:
        """The stack of N seeds' named tensors that belong to no module (SAC's ``log_ent_coef``).

        :param tensors: Seed ``i``'s tensors by name, ``tensors[i]``; they are copied, not shared
        :raises ValueError: if ``tensors`` is empty or their names or shapes differ
        """
        if not tensors:
            raise ValueError("tensors must hold at least one seed's tensors")
        stack = cls.__new__(cls)
        stack.modules, stack.template = [], nn.Module()
        stack._stack([dict(named) for named in tensors])
        return stack

    def _stack(self, named: list[Params]) -> None:
        shapes = {name: p.shape for name, p in named[0].items()}
        for i, params in enumerate(named[1:], start=1):
            if {name: p.shape for name, p in params.items()} != shapes:
                raise ValueError(f"modules[{i}] does not have the parameters of modules[0]: {sorted(shapes)}")
        self.names = list(shapes)
        with th.no_grad():
            self.params: Params = {
                name: th.stack([params[name].detach() for params in named]).requires_grad_(named[0][name].requires_grad)
                for name in self.names
            }
        #: Seed i's own parameters, in ``names`` order, and the stacked slices they are synced from.
        self._own: list[list[th.Tensor]] = [[params[name] for name in self.names] for params in named]
        self._count = len(named)
        self._slices = [[self.params[name][i] for name in self.names] for i in range(self._count)]
        #: Every seed's own parameters and slices in one list each: one copy call for the whole stack.
        self._all_own = [tensor for own in self._own for tensor in own]
        self._all_slices = [tensor for slices in self._slices for tensor in slices]
        #: The versions of ``_all_own``'s tensors when the stack and the modules were last made equal.
        self._written = self._versions()
        self._flags: list[bool] | None = None

    def __len__(self) -> int:
        return self._count

    def trainable(self) -> list[th.Tensor]:
        """The stacked tensors that require a gradient (an optimizer's parameters)."""
        return [t for t in self.params.values() if t.requires_grad]

    def seed_slices(self, i: int) -> list[th.Tensor]:
        """Seed ``i``'s slice of each stacked tensor, in ``names`` order (views: they follow in-place updates)."""
        return self._slices[i]

    def own(self, i: int) -> list[th.Tensor]:
        """Seed ``i``'s module's own parameters, in ``names`` order."""
        return self._own[i]

    def follow_requires_grad(self) -> None:
        """Give each stacked tensor its modules' ``requires_grad`` (a lock schedule may change it).

        :raises ValueError: if a tensor trains in some modules and not in others
        """
        flags = [tensor.requires_grad for tensor in self._all_own]
        if flags == self._flags:
            return
        per_seed = len(self.names)
        for index, (name, tensor) in enumerate(self.params.items()):
            column = set(flags[index::per_seed])
            if len(column) > 1:
                raise ValueError(f"{name} trains in some models and not in others: a group trains alike")
            tensor.requires_grad_(column.pop())
        self._flags = flags

    def _versions(self) -> list[int]:
        # torch counts every in-place change of a tensor in its version counter.
        return [tensor._version for tensor in self._all_own]

    def copy_from_modules(self) -> None:
        """Write into the stack the modules' values that changed since :meth:`copy_to_modules` (a callback's work).

        Each module's tensors are compared by torch's version counter, which every in-place change advances, so
        modules that nothing touched cost no copy.
        """
        now = self._versions()
        if now == self._written:
            return
        per_seed = len(self.names)
        with th.no_grad():
            for i in range(len(self)):
                part = slice(i * per_seed, (i + 1) * per_seed)
                if now[part] != self._written[part]:
                    th._foreach_copy_(self._slices[i], self._own[i])
        self._written = now

    def copy_to_modules(self) -> None:
        """Write the stacked values into the modules."""
        if self._all_own:  # a stack of no tensors: CrossQ's statistics without BatchRenorm layers
            with th.no_grad():
                th._foreach_copy_(self._all_own, self._all_slices)
        self._written = self._versions()
