"""sb3-contrib's ``BatchRenorm`` (CrossQ's normalisation layer) for every seed at once, with per-seed statistics.

A layer's parameters (``scale``, ``bias``) and running statistics (``ra_mean``, ``ra_var`` and the ``steps``
counter that ends the warm-up) are stacked on a leading seed axis. In training mode each seed normalises by its own
batch's statistics (renormalised towards its running ones once its warm-up is over) and updates its running
statistics in place; in evaluation mode it normalises by its running statistics. The layer's own ``training``
flag picks the mode, as in sb3-contrib.
"""

from __future__ import annotations

import functools
from typing import Any

import torch as th
from torch import nn

Params = dict[str, th.Tensor]

#: A stacked layer's running statistics, the names of the layer's buffers.
STATISTICS: tuple[str, ...] = ("ra_mean", "ra_var", "steps")


@functools.cache
def renorm_class() -> type[nn.Module] | None:
    """sb3-contrib's ``BatchRenorm`` when sb3-contrib (an optional extra) is installed, else None."""
    try:
        from sb3_contrib.common.torch_layers import BatchRenorm
    except ImportError:
        return None
    return BatchRenorm  # type: ignore[no-any-return]


def is_renorm(layer: nn.Module) -> bool:
    """Whether ``layer`` is an sb3-contrib ``BatchRenorm`` layer."""
    renorm = renorm_class()
    return renorm is not None and isinstance(layer, renorm)


def _renormalised(layer: Any, params: Params, mean: th.Tensor, var: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """The mean and variance that seeds past their warm-up normalise by (``BatchRenorm.forward``'s ``r``/``d``).

    :param mean: Each seed's batch mean ``(N, F)``
    :param var: Each seed's batch variance ``(N, F)``
    """
    past = (params["steps"] > layer.warmup_steps).unsqueeze(-1)
    if not bool(past.any()):
        return mean, var
    # A seed still in its warm-up takes variance 1 here, so that sqrt's gradient at 0 cannot reach it as 0 * inf.
    var_past = th.where(past, var, th.ones_like(var))
    running_std = (params["ra_var"] + layer.eps).sqrt()
    r = ((var_past + layer.eps).sqrt() / running_std).detach().clamp(1 / layer.rmax, layer.rmax)
    d = ((mean - params["ra_mean"]) / running_std).detach().clamp(-layer.dmax, layer.dmax)
    custom_mean = mean - d * var_past.sqrt() / r
    custom_var = var_past / (r**2)
    return th.where(past, custom_mean, mean), th.where(past, custom_var, var)


def batch_renorm(layer: Any, params: Params, x: th.Tensor) -> th.Tensor:
    """``layer`` (a ``BatchRenorm``) on stacked weights and statistics: ``x`` ``(N, B, F)``.

    In training mode the stacked running statistics in ``params`` are updated in place, as the layer updates its
    own.

    :param layer: The template layer: its settings and its ``training`` flag
    :param params: The stacked ``scale`` and ``bias`` ``(N, F)``, ``ra_mean`` and ``ra_var`` ``(N, F)``, ``steps``
        ``(N,)``
    :param x: The seeds' inputs
    """
    if layer.training:
        batch_mean = x.mean(dim=1)
        batch_var = x.var(dim=1)
        mean, var = _renormalised(layer, params, batch_mean, batch_var)
        with th.no_grad():
            params["ra_mean"] += layer.momentum * (batch_mean.detach() - params["ra_mean"])
            params["ra_var"] += layer.momentum * (batch_var.detach() - params["ra_var"])
            params["steps"] += 1
    else:
        mean, var = params["ra_mean"], params["ra_var"]
    x = (x - mean.unsqueeze(1)) / (var.unsqueeze(1) + layer.eps).sqrt()
    if layer.affine:
        x = params["scale"].unsqueeze(1) * x + params["bias"].unsqueeze(1)
    return x
