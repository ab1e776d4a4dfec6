"""Plain layer-by-layer versions of the two heads: the specification the fused heads are tested against.

They have the same parameters as :class:`~sb3_paramact.heads.layers.ParamTanh` and
:class:`~sb3_paramact.heads.layers.ClassicTanh` (in separate ``nn.Linear`` layers) and compute the same function
with ordinary autograd; ``benchmarks/throughput.py`` uses them to show what the fusion saves.
"""

from __future__ import annotations

import torch as th
from torch import nn

from sb3_paramact.heads.layers import SQUASH_FUNCTIONS, ClassicTanh, ParamTanh


class PlainParamTanh(nn.Module):
    """``tanh(k * (x - x0))`` with ``k`` and ``x0`` from two ``nn.Linear`` branches (no weight normalisation).

    :param head: The fused head whose options and current weights are copied
    """

    def __init__(self, head: ParamTanh) -> None:
        super().__init__()
        if head.weight_norm:
            raise ValueError("PlainParamTanh mirrors heads without weight_norm")
        n, b = head.num_actuators, head.branch_features
        self.num_actuators, self.k_min, self.k_max, self.squash = n, head.k_min, head.k_max, head.squash
        self.k_layer, self.x0_layer = nn.Linear(b, n), nn.Linear(b, n)
        weight, bias = head.branch_parameters()
        with th.no_grad():
            for layer, rows in ((self.k_layer, slice(0, n)), (self.x0_layer, slice(n, 2 * n))):
                layer.weight.copy_(weight[rows])
                layer.bias.copy_(bias[rows])

    def activation_parameters(self, branch_input: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        k = self.k_min + (self.k_max - self.k_min) * th.sigmoid(self.k_layer(branch_input))
        return k, self.x0_layer(branch_input)

    def forward(self, x: th.Tensor, branch_input: th.Tensor | None = None) -> th.Tensor:
        k, x0 = self.activation_parameters(x if branch_input is None else branch_input)
        return SQUASH_FUNCTIONS[self.squash](x, k, x0)


class PlainClassicTanh(nn.Module):
    """``tanh(fc2(tanh(fc1(x))))`` with two ``nn.Linear`` layers (no weight normalisation).

    :param head: The fused head whose current weights are copied
    """

    def __init__(self, head: ClassicTanh) -> None:
        super().__init__()
        if head.weight_norm:
            raise ValueError("PlainClassicTanh mirrors heads without weight_norm")
        n = head.num_actuators
        self.fc1, self.fc2 = nn.Linear(n, n), nn.Linear(n, n)
        weight, bias = head.layer_parameters()
        with th.no_grad():
            for i, layer in enumerate((self.fc1, self.fc2)):
                layer.weight.copy_(weight[i])
                layer.bias.copy_(bias[i])

    def forward(self, x: th.Tensor) -> th.Tensor:
        return th.tanh(self.fc2(th.tanh(self.fc1(x))))
