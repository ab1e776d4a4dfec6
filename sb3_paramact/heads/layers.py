"""Action heads for deterministic actors: the parameterised tanh and the matched classic baseline.

Torch only: nothing here knows about SB3 or gymnasium.

The heads are built from standard ``nn.Linear`` layers (layout 2): the k and x0 branches of
:class:`ParamTanh` are one ``nn.Linear(b, 2n)`` (one weight and one bias tensor, since in small-network RL
each extra parameter tensor costs time on every gradient step), the classic head two ``nn.Linear(n, n)``.
Layout 1, one packed tensor per head, is converted on load (``sb3_paramact.heads.layout``); the measurement
that chose the layout is in ``docs/performance.md``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import torch as th
from torch import nn

from sb3_paramact.heads.options import (
    DEFAULT_K_RANGE,
    K_MAX_LIMIT,
    K_MIN_LIMIT,
    SQUASHES,
    HeadOptions,
    Squash,
    check_k_range,
)


def param_tanh(x: th.Tensor, k: th.Tensor, x0: th.Tensor) -> th.Tensor:
    """Parameterised tanh ``tanh(k * x - k * x0)``, computed as ``tanh(k * (x - x0))``.

    The factored form avoids ``inf - inf`` when ``x`` and ``x0`` are both huge.
    """
    return th.tanh(k * (x - x0))


def param_sigmoid(x: th.Tensor, k: th.Tensor, x0: th.Tensor) -> th.Tensor:
    """Parameterised sigmoid ``sigmoid(k * x - k * x0)`` mapped from [0, 1] to [-1, 1].

    The mapping ``2 * sigmoid(z) - 1`` keeps the output in the range SB3 expects of a squashed actor.
    """
    return 2.0 * th.sigmoid(k * (x - x0)) - 1.0


SquashFn = Callable[[th.Tensor, th.Tensor, th.Tensor], th.Tensor]
#: Squash name (the heads' ``squash`` option) -> its function ``f(x, k, x0)``; the one map every module uses.
SQUASH_FUNCTIONS: dict[str, SquashFn] = {"tanh": param_tanh, "sigmoid": param_sigmoid}
assert tuple(SQUASH_FUNCTIONS) == SQUASHES


def _weight_normed(direction: th.Tensor, norm: th.Tensor) -> th.Tensor:
    """Weight normalisation ``w = g * v / ||v||``, one norm per output unit (the last dim holds the units)."""
    return direction * (norm / th.linalg.vector_norm(direction, dim=-2, keepdim=True))


def _affine(x: th.Tensor, weight_t: th.Tensor, bias: th.Tensor) -> th.Tensor:
    """``x @ weight_t + bias``, in one ``addmm`` for the usual 2-d batch."""
    return th.addmm(bias, x, weight_t) if x.dim() == 2 else th.matmul(x, weight_t) + bias


def _upgrade_layout_1(
    state_dict: dict[str, Any], prefix: str, split: Callable[[th.Tensor], dict[str, th.Tensor]]
) -> None:
    """Replace a layout-1 ``packed`` tensor under ``prefix`` by the tensors ``split`` makes of it (in place)."""
    if f"{prefix}packed" in state_dict:
        for name, tensor in split(state_dict.pop(f"{prefix}packed")).items():
            state_dict[f"{prefix}{name}"] = tensor


def _init_linear_(weight_t: th.Tensor, bias: th.Tensor) -> None:
    """Initialise a transposed weight ``(in, out)`` and its bias in place as torch initialises ``nn.Linear``."""
    nn.init.kaiming_uniform_(weight_t.t(), a=math.sqrt(5))
    bound = 1.0 / math.sqrt(weight_t.shape[0])
    nn.init.uniform_(bias, -bound, bound)


class ParamTanh(nn.Module):
    r"""Parameterised tanh action head ``a = tanh(k * x - k * x0)`` with ``k`` and ``x0`` learned per actuator.

    Two fully connected branches read the branch input ``b`` (the pre-action ``x`` itself, or the last
    hidden layer of the actor):

    .. math::
        k = k_{min} + (k_{max} - k_{min})\,\sigma(W_k b + c_k), \qquad x_0 = W_0 b + c_0,
        \qquad a = \tanh(k x - k x_0)

    With ``squash="sigmoid"`` the output is ``2 * sigmoid(k x - k x0) - 1``: the sigmoid's [0, 1] mapped
    to the [-1, 1] that SB3 expects of a squashed actor.

    At initialisation both branch weights are zero, ``c_0 = 0`` and ``c_k`` is set so that ``k = k_init``
    everywhere: the head is then exactly ``tanh(k_init * x)`` (plain ``tanh(x)`` for ``k_init=1``).

    Shapes: ``x`` is ``(*, n)``, the branch input ``(*, branch_features)``, the output ``(*, n)`` in [-1, 1].
    Without weight normalisation the parameters are ``branches``, one ``nn.Linear(branch_features, 2n)``: its
    rows ``0..n-1`` are the ``k`` branch (before the bounding sigmoid), rows ``n..2n-1`` the ``x0`` branch. With
    it they are ``direction`` (``V^T``, ``(branch_features, 2n)``), ``norm`` (``g``, ``(1, 2n)``) and ``bias``
    (``[c_k | c_0]``, ``(2n,)``).

    :param num_actuators: ``n``, the size of the pre-action ``x`` and of the output
    :param branch_features: Size of the branch input ``b``; ``None`` means ``n`` (branch from ``x``)
    :param k_range: ``(k_min, k_max)``, the bounds of the slope, with ``0 < k_min < k_init < k_max``
    :param k_init: The slope everywhere at initialisation
    :param squash: ``"tanh"`` or ``"sigmoid"``
    :param weight_norm: Weight-normalise both branches, ``W = g * V / ||V||`` per output row (the paper's
        remedy for exploding gradients); at initialisation ``g = 0``
    """

    _k_min: th.Tensor
    _k_span: th.Tensor
    #: Version of the parameter layout, saved in every state dict's metadata (``torch.nn.Module._version``):
    #: 1 was one packed ``(b + 1, 2n)`` tensor, 2 is ``branches = nn.Linear(b, 2n)``. Older ones load too.
    _version = 2

    def __init__(
        self,
        num_actuators: int,
        branch_features: int | None = None,
        k_range: tuple[float, float] = DEFAULT_K_RANGE,
        k_init: float = 1.0,
        squash: Squash = "tanh",
        weight_norm: bool = False,
        *,
        options: HeadOptions | None = None,
    ) -> None:
        super().__init__()
        if options is None:  # the head on its own: its arguments are checked here, once
            options = HeadOptions(weight_norm=weight_norm, k_range=k_range, k_init=k_init, squash=squash)
        self.num_actuators = num_actuators
        self.branch_features = num_actuators if branch_features is None else branch_features
        self.k_min, self.k_max = options.k_range
        self.k_init = options.k_init
        self.squash = options.squash
        self.weight_norm = options.weight_norm
        self.learned = options.learned
        self._squash_fn = SQUASH_FUNCTIONS[self.squash]
        # 0-d tensors: an op with a tensor operand is cheaper than one with a Python number (measured).
        self.register_buffer("_k_min", th.tensor(self.k_min), persistent=False)
        self.register_buffer("_k_span", th.tensor(self.k_max - self.k_min), persistent=False)
        inputs, units = self.branch_features, 2 * num_actuators
        if self.weight_norm:
            self.direction = nn.Parameter(th.empty(inputs, units))
            self.norm = nn.Parameter(th.empty(1, units))
            self.bias = nn.Parameter(th.empty(units))
        else:
            # skip_init: reset_parameters sets every value, so torch's random init would only use up RNG draws.
            self.branches = nn.utils.skip_init(nn.Linear, inputs, units)
        self.reset_parameters()

    @classmethod
    def from_options(cls, num_actuators: int, hidden_dim: int, options: HeadOptions) -> ParamTanh:
        """The head of an actor with ``num_actuators`` outputs and ``hidden_dim`` units in its last hidden layer.

        The branches read the pre-action (``num_actuators`` wide) or that hidden layer, as ``options.branch_from``
        says; ``options`` were validated when made and are not checked again.
        """
        branch_features = num_actuators if options.branch_from == "pre_action" else hidden_dim
        return cls(num_actuators, branch_features, options=options)

    def reset_parameters(self) -> None:
        """Reset both branches so that the head is ``tanh(k_init * x)`` (or its sigmoid form)."""
        n = self.num_actuators
        fraction = (self.k_init - self.k_min) / (self.k_max - self.k_min)
        with th.no_grad():
            if self.weight_norm:
                # w = g * v / ||v||: a zero norm g gives zero weights while v keeps a random direction.
                _init_linear_(self.direction, self.bias)
                self.norm.zero_()
                bias: th.Tensor = self.bias
            else:
                self.branches.weight.zero_()
                bias = self.branches.bias
            bias[:n] = math.log(fraction / (1.0 - fraction))
            bias[n:] = 0.0

    def branch_parameters(self) -> tuple[th.Tensor, th.Tensor]:
        """The effective ``(W, c)`` of both branches in ``nn.Linear``'s layout: ``W`` ``(2n, b)``, ``c`` ``(2n,)``.

        Rows ``0..n-1`` belong to the ``k`` branch, rows ``n..2n-1`` to the ``x0`` branch.
        """
        if self.weight_norm:
            return _weight_normed(self.direction, self.norm).t(), self.bias
        return self.branches.weight, self.branches.bias

    def activation_parameters(self, branch_input: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Return ``(k, x0)``, each of shape ``(*, n)``, for the given branch input."""
        if self.weight_norm:
            branches = _affine(branch_input, _weight_normed(self.direction, self.norm), self.bias)
        else:
            branches = self.branches(branch_input)
        return self.from_branches(branches)

    def from_branches(self, branches: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """``(k, x0)`` from the two branches' output ``(*, 2n)``, each fixed where :attr:`learned` says so.

        A fixed one ignores its branch: that branch's parameters get no gradient and keep their initial values.
        """
        k_logit, x0 = branches.chunk(2, dim=-1)
        k = th.full_like(x0, self.k_init) if self.learned == "shift" else self.bounded_slope(k_logit)
        return k, th.zeros_like(x0) if self.learned == "slope" else x0

    def bounded_slope(self, k_logit: th.Tensor) -> th.Tensor:
        """The slope ``k = k_min + (k_max - k_min) * sigmoid(k_logit)`` of the ``k`` branch's output."""
        return th.addcmul(self._k_min, th.sigmoid(k_logit), self._k_span)

    def squash_with(self, x: th.Tensor, k: th.Tensor, x0: th.Tensor) -> th.Tensor:
        """The head's squash (``squash``) of ``x`` with slope ``k`` and shift ``x0``."""
        return self._squash_fn(x, k, x0)

    def forward(self, x: th.Tensor, branch_input: th.Tensor | None = None) -> th.Tensor:
        """Squash the pre-action ``x``; ``branch_input`` defaults to ``x``."""
        k, x0 = self.activation_parameters(x if branch_input is None else branch_input)
        return self.squash_with(x, k, x0)

    @staticmethod
    def split_layout_1(packed: th.Tensor) -> dict[str, th.Tensor]:
        """Layout 1's ``packed`` ``(b + 1, 2n)`` tensor (or its optimizer state) as layout 2's tensors."""
        return {"branches.weight": packed[:-1].t().contiguous(), "branches.bias": packed[-1].clone()}

    def _load_from_state_dict(self, state_dict: dict[str, Any], prefix: str, *args: Any, **kwargs: Any) -> None:
        if not self.weight_norm:
            _upgrade_layout_1(state_dict, prefix, self.split_layout_1)
            if f"{prefix}k_layer.weight" in state_dict:  # two nn.Linear branches, as in tests.oracle
                for name in ("weight", "bias"):
                    parts = [state_dict.pop(f"{prefix}{branch}.{name}") for branch in ("k_layer", "x0_layer")]
                    state_dict[f"{prefix}branches.{name}"] = th.cat(parts)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def extra_repr(self) -> str:
        return (
            f"num_actuators={self.num_actuators}, branch_features={self.branch_features}, "
            f"k_range=({self.k_min}, {self.k_max}), k_init={self.k_init}, squash={self.squash!r}, "
            f"weight_norm={self.weight_norm}" + (f", learned={self.learned!r}" if self.learned != "both" else "")
        )


class ClassicTanh(nn.Module):
    """The paper's baseline head ``a = tanh(W_2 tanh(W_1 x + c_1) + c_2)``, with ``W_1, W_2`` of shape ``(n, n)``.

    It has exactly as many parameters as :class:`ParamTanh` branching from the pre-action, so that a
    comparison of the two is fair. Both layers are initialised as torch initialises ``nn.Linear``.

    Shapes: ``x`` is ``(*, n)``, the output ``(*, n)`` in [-1, 1]. Without weight normalisation the parameters
    are ``hidden`` and ``output``, the two ``nn.Linear(n, n)`` layers ``W_1`` and ``W_2``. With it they are
    ``direction`` (``V^T``, ``(2, n, n)``), ``norm`` (``g``, ``(2, 1, n)``) and ``bias`` (``c``, ``(2, n)``).

    :param num_actuators: ``n``, the size of the pre-action ``x`` and of the output
    :param weight_norm: Weight-normalise both layers per output row (to match a :class:`ParamTanh` with
        ``weight_norm``)
    """

    #: Version of the parameter layout (see :attr:`ParamTanh._version`): 1 was one packed ``(2, n + 1, n)``
    #: tensor, 2 is ``hidden`` and ``output``, two ``nn.Linear(n, n)``.
    _version = 2

    def __init__(self, num_actuators: int, weight_norm: bool = False) -> None:
        super().__init__()
        self.num_actuators = num_actuators
        self.weight_norm = weight_norm
        n = num_actuators
        if weight_norm:
            self.direction = nn.Parameter(th.empty(2, n, n))
            self.norm = nn.Parameter(th.empty(2, 1, n))
            self.bias = nn.Parameter(th.empty(2, n))
            self.reset_parameters()
        else:
            self.hidden, self.output = nn.Linear(n, n), nn.Linear(n, n)  # torch's own init

    def reset_parameters(self) -> None:
        """Reinitialise both layers as torch initialises ``nn.Linear`` (weight normalised: ``g = ||v||``)."""
        if not self.weight_norm:
            self.hidden.reset_parameters()
            self.output.reset_parameters()
            return
        with th.no_grad():
            for i in range(2):
                _init_linear_(self.direction[i], self.bias[i])
                self.norm[i] = th.linalg.vector_norm(self.direction[i], dim=0, keepdim=True)

    def layer_parameters(self) -> tuple[th.Tensor, th.Tensor]:
        """The effective ``(W, c)`` of both layers in ``nn.Linear``'s layout: ``W`` ``(2, n, n)``, ``c`` ``(2, n)``."""
        if self.weight_norm:
            return _weight_normed(self.direction, self.norm).transpose(1, 2), self.bias
        return th.stack([self.hidden.weight, self.output.weight]), th.stack([self.hidden.bias, self.output.bias])

    def logits(self, x: th.Tensor) -> th.Tensor:
        """The head before its final tanh, ``W_2 tanh(W_1 x + c_1) + c_2`` (the stochastic actors' Gaussian mean)."""
        if self.weight_norm:
            weights_t = _weight_normed(self.direction, self.norm)
            return _affine(th.tanh(_affine(x, weights_t[0], self.bias[0])), weights_t[1], self.bias[1])
        return self.output(th.tanh(self.hidden(x)))

    def forward(self, x: th.Tensor) -> th.Tensor:
        return th.tanh(self.logits(x))

    @staticmethod
    def split_layout_1(packed: th.Tensor) -> dict[str, th.Tensor]:
        """Layout 1's ``packed`` ``(2, n + 1, n)`` tensor (or its optimizer state) as layout 2's tensors."""
        split = {}
        for i, layer in enumerate(("hidden", "output")):
            split[f"{layer}.weight"] = packed[i, :-1].t().contiguous()
            split[f"{layer}.bias"] = packed[i, -1].clone()
        return split

    def _load_from_state_dict(self, state_dict: dict[str, Any], prefix: str, *args: Any, **kwargs: Any) -> None:
        if not self.weight_norm:
            _upgrade_layout_1(state_dict, prefix, self.split_layout_1)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def extra_repr(self) -> str:
        return f"num_actuators={self.num_actuators}, weight_norm={self.weight_norm}"


__all__ = [
    "DEFAULT_K_RANGE",
    "K_MAX_LIMIT",
    "K_MIN_LIMIT",
    "SQUASHES",
    "SQUASH_FUNCTIONS",
    "ClassicTanh",
    "ParamTanh",
    "Squash",
    "SquashFn",
    "check_k_range",
    "param_sigmoid",
    "param_tanh",
]
