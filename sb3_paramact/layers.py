"""Action heads for deterministic actors: the parameterised tanh and the matched classic baseline.

Torch only: nothing here knows about SB3 or gymnasium.
"""

from __future__ import annotations

import math
from typing import Any, Literal

import torch as th
from torch import nn
from torch.nn.utils import parametrizations, parametrize

Squash = Literal["tanh", "sigmoid"]
SQUASHES: tuple[str, ...] = ("tanh", "sigmoid")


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


def check_k_range(k_range: tuple[float, float], k_init: float) -> tuple[float, float]:
    """Validate ``k_range`` and ``k_init`` and return ``k_range`` as a tuple of two floats.

    :raises TypeError: if ``k_range`` is not a pair of numbers.
    :raises ValueError: unless ``0 < k_min < k_init < k_max`` and all are finite.
    """
    try:
        k_min, k_max = (float(v) for v in k_range)
    except (TypeError, ValueError) as error:
        raise TypeError(f"k_range must be a pair of numbers (k_min, k_max), got {k_range!r}") from error
    try:
        k_init = float(k_init)
    except (TypeError, ValueError) as error:
        raise TypeError(f"k_init must be a number, got {k_init!r}") from error
    if not all(math.isfinite(v) for v in (k_min, k_max, k_init)):
        raise ValueError(f"k_range and k_init must be finite, got k_range={k_range!r}, k_init={k_init!r}")
    if not 0.0 < k_min < k_init < k_max:
        raise ValueError(
            f"k_range and k_init must satisfy 0 < k_min < k_init < k_max, got k_range={k_range!r}, k_init={k_init!r}"
        )
    return k_min, k_max


def _linear(in_features: int, out_features: int, weight_norm: bool) -> nn.Linear:
    layer = nn.Linear(in_features, out_features)
    return parametrizations.weight_norm(layer) if weight_norm else layer


def _is_weight_normed(layer: nn.Module) -> bool:
    return parametrize.is_parametrized(layer, "weight")


def _zero_weight(layer: nn.Linear) -> None:
    """Make ``layer``'s effective weight zero, also under weight normalisation.

    Under weight normalisation ``w = g * v / ||v||``; zeroing ``v`` would divide by zero, so the norm
    ``g`` is zeroed and the direction ``v`` keeps its random values.
    """
    with th.no_grad():
        if _is_weight_normed(layer):
            layer.parametrizations.weight.original0.zero_()  # type: ignore[union-attr,operator]
        else:
            layer.weight.zero_()


def _reset_linear(layer: nn.Linear) -> None:
    """Reinitialise ``layer`` as torch initialises ``nn.Linear``, also under weight normalisation."""
    if not _is_weight_normed(layer):
        layer.reset_parameters()
        return
    weight: Any = layer.parametrizations.weight  # type: ignore[union-attr]
    with th.no_grad():
        nn.init.kaiming_uniform_(weight.original1, a=math.sqrt(5))
        weight.original0.copy_(th.linalg.vector_norm(weight.original1, dim=1, keepdim=True))
        bound = 1.0 / math.sqrt(layer.in_features)
        nn.init.uniform_(layer.bias, -bound, bound)


class ParamTanh(nn.Module):
    r"""Parameterised tanh action head ``a = tanh(k * x - k * x0)`` with ``k`` and ``x0`` learned per actuator.

    Two fully connected branches read the branch input ``b`` (the pre-action ``x`` itself, or the last
    hidden layer of the actor):

    .. math::
        k = k_{min} + (k_{max} - k_{min})\,\sigma(W_k b + b_k), \qquad x_0 = W_0 b + b_0,
        \qquad a = \tanh(k x - k x_0)

    With ``squash="sigmoid"`` the output is ``2 * sigmoid(k x - k x0) - 1``: the sigmoid's [0, 1] mapped
    to the [-1, 1] that SB3 expects of a squashed actor.

    At initialisation both branch weights are zero, ``b_0 = 0`` and ``b_k`` is set so that ``k = k_init``
    everywhere: the head is then exactly ``tanh(k_init * x)`` (plain ``tanh(x)`` for ``k_init=1``).

    Args:
        num_actuators: ``n``, the size of the pre-action ``x`` and of the output.
        branch_features: size of the branch input ``b``; ``None`` means ``n`` (branch from ``x``).
        k_range: ``(k_min, k_max)``, the bounds of the slope, with ``0 < k_min < k_init < k_max``.
        k_init: the slope everywhere at initialisation.
        squash: ``"tanh"`` or ``"sigmoid"``.
        weight_norm: weight-normalise both branch layers (the paper's remedy for exploding gradients).

    Shape:
        - x: ``(*, n)``; branch input: ``(*, branch_features)``; output: ``(*, n)`` in [-1, 1].

    Attributes:
        k_layer: the ``branch_features -> n`` layer feeding the bounded slope.
        x0_layer: the ``branch_features -> n`` layer giving the shift.
    """

    def __init__(
        self,
        num_actuators: int,
        branch_features: int | None = None,
        k_range: tuple[float, float] = (0.1, 25.0),
        k_init: float = 1.0,
        squash: Squash = "tanh",
        weight_norm: bool = False,
    ) -> None:
        super().__init__()
        if squash not in SQUASHES:
            raise ValueError(f"squash must be one of {SQUASHES}, got {squash!r}")
        self.num_actuators = num_actuators
        self.branch_features = num_actuators if branch_features is None else branch_features
        self.k_min, self.k_max = check_k_range(k_range, k_init)
        self.k_init = float(k_init)
        self.squash = squash
        self.weight_norm = weight_norm
        self.k_layer = _linear(self.branch_features, num_actuators, weight_norm)
        self.x0_layer = _linear(self.branch_features, num_actuators, weight_norm)
        self._squash_fn = param_tanh if squash == "tanh" else param_sigmoid
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Reset both branches so that the head is ``tanh(k_init * x)`` (or its sigmoid form)."""
        fraction = (self.k_init - self.k_min) / (self.k_max - self.k_min)
        for layer in (self.k_layer, self.x0_layer):
            _zero_weight(layer)
        with th.no_grad():
            self.k_layer.bias.fill_(math.log(fraction / (1.0 - fraction)))
            self.x0_layer.bias.zero_()

    def activation_parameters(self, branch_input: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Return ``(k, x0)``, each of shape ``(*, n)``, for the given branch input."""
        k = self.k_min + (self.k_max - self.k_min) * th.sigmoid(self.k_layer(branch_input))
        return k, self.x0_layer(branch_input)

    def forward(self, x: th.Tensor, branch_input: th.Tensor | None = None) -> th.Tensor:
        """Squash the pre-action ``x``; ``branch_input`` defaults to ``x``."""
        k, x0 = self.activation_parameters(x if branch_input is None else branch_input)
        return self._squash_fn(x, k, x0)

    def extra_repr(self) -> str:
        return (
            f"num_actuators={self.num_actuators}, branch_features={self.branch_features}, "
            f"k_range=({self.k_min}, {self.k_max}), k_init={self.k_init}, squash={self.squash!r}, "
            f"weight_norm={self.weight_norm}"
        )


class ClassicTanh(nn.Module):
    """The paper's baseline head ``a = tanh(W_2 tanh(W_1 x + b_1) + b_2)``, with ``W_1, W_2`` of shape ``(n, n)``.

    It has exactly as many parameters as :class:`ParamTanh` branching from the pre-action, so that a
    comparison of the two is fair. Both layers keep torch's default initialisation.

    Args:
        num_actuators: ``n``, the size of the pre-action ``x`` and of the output.
        weight_norm: weight-normalise both layers (to match a :class:`ParamTanh` with ``weight_norm``).

    Shape:
        - x: ``(*, n)``; output: ``(*, n)`` in [-1, 1].
    """

    def __init__(self, num_actuators: int, weight_norm: bool = False) -> None:
        super().__init__()
        self.num_actuators = num_actuators
        self.weight_norm = weight_norm
        self.fc1 = _linear(num_actuators, num_actuators, weight_norm)
        self.fc2 = _linear(num_actuators, num_actuators, weight_norm)

    def reset_parameters(self) -> None:
        """Reinitialise both layers as torch initialises ``nn.Linear``."""
        for layer in (self.fc1, self.fc2):
            _reset_linear(layer)

    def forward(self, x: th.Tensor) -> th.Tensor:
        return th.tanh(self.fc2(th.tanh(self.fc1(x))))

    def extra_repr(self) -> str:
        return f"num_actuators={self.num_actuators}, weight_norm={self.weight_norm}"
