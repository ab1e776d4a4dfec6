"""Files saved with the heads' layout 1 (one packed tensor per head) load into layout 2 (``nn.Linear``).

Each head converts its own weights in ``_load_from_state_dict`` (``ParamTanh.split_layout_1``,
``ClassicTanh.split_layout_1``). SB3 also saves the actor's optimizer, whose state lists one entry per
parameter tensor: :func:`upgrade_optimizer_on_load` converts that too, so that a layout-1 model resumes
training with its Adam moments rather than failing with a parameter-group size mismatch.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch as th
from torch import nn

from sb3_paramact.heads.layers import ClassicTanh, ParamTanh

Split = Callable[[th.Tensor], dict[str, th.Tensor]]


@dataclass(frozen=True)
class _OldParameter:
    """One parameter tensor of layout 1, and the layout-2 tensors it became (``split`` is None if unchanged)."""

    names: tuple[str, ...]
    split: Split | None = None


def _layout_1_parameters(module: nn.Module, names: list[str]) -> list[_OldParameter]:
    """``names`` (``module``'s parameters in optimizer order) regrouped as layout 1 had them."""
    heads = {
        prefix: head
        for prefix, head in module.named_modules()
        if isinstance(head, ParamTanh | ClassicTanh) and not head.weight_norm
    }
    own = {
        prefix: tuple(f"{prefix}.{n}" if prefix else n for n, _ in head.named_parameters())
        for prefix, head in heads.items()
    }
    head_of = {name: prefix for prefix, parts in own.items() for name in parts}  # parameter name -> its head
    old: list[_OldParameter] = []
    listed: set[str] = set()
    for name in names:
        prefix = head_of.get(name)
        if prefix is None:
            old.append(_OldParameter((name,)))
        elif prefix not in listed:  # a head's tensors become one packed tensor, listed with its first one
            parts = tuple(n for n in names if head_of.get(n) == prefix)
            start = names.index(parts[0])
            if parts != own[prefix] or tuple(names[start : start + len(parts)]) != parts:
                return []  # the head's tensors are not together and in order in this optimizer: not SB3's layout
            old.append(_OldParameter(parts, heads[prefix].split_layout_1))
            listed.add(prefix)
    return old


def _split_state(state: dict[str, Any], old: _OldParameter) -> list[dict[str, Any]]:
    """One layout-2 optimizer state per tensor in ``old.names``: per-element tensors split, the rest copied."""
    assert old.split is not None
    parts: list[dict[str, Any]] = [{} for _ in old.names]
    for key, value in state.items():
        if isinstance(value, th.Tensor) and value.dim() >= 2:
            pieces = list(old.split(value).values())
        else:
            pieces = [value.clone() if isinstance(value, th.Tensor) else value for _ in old.names]
        for part, piece in zip(parts, pieces, strict=True):
            part[key] = piece
    return parts


def upgrade_optimizer_state(state_dict: dict[str, Any], optimizer: th.optim.Optimizer, module: nn.Module) -> Any:
    """``state_dict`` converted to layout 2 when it was saved with layout 1; otherwise ``None`` (load as is).

    Only the one-group optimizer SB3 builds over ``module.parameters()`` is converted; any other shape is
    left to torch's own checks.
    """
    if len(optimizer.param_groups) != 1 or len(state_dict.get("param_groups", ())) != 1:
        return None
    names_of = {id(p): name for name, p in module.named_parameters()}
    params = optimizer.param_groups[0]["params"]
    if any(id(p) not in names_of for p in params):
        return None
    old = _layout_1_parameters(module, [names_of[id(p)] for p in params])
    saved_group = state_dict["param_groups"][0]
    if not old or len(old) == len(params) or len(saved_group["params"]) != len(old):
        return None
    state: dict[int, Any] = {}
    new_ids: list[int] = []
    for saved_id, parameter in zip(saved_group["params"], old, strict=True):
        saved = state_dict["state"].get(saved_id)
        if saved is None:
            parts: list[Any] = [None] * len(parameter.names)
        elif parameter.split is None:
            parts = [saved]
        else:
            parts = _split_state(saved, parameter)
        for part in parts:
            if part is not None:
                state[len(new_ids)] = part
            new_ids.append(len(new_ids))
    return {"state": state, "param_groups": [{**saved_group, "params": new_ids}]}


def upgrade_optimizer_on_load(optimizer: th.optim.Optimizer, module: nn.Module) -> None:
    """Make ``optimizer.load_state_dict`` accept a layout-1 state of ``module``'s parameters."""

    def hook(opt: th.optim.Optimizer, state_dict: dict[str, Any]) -> Any:
        return upgrade_optimizer_state(state_dict, opt, module)

    optimizer.register_load_state_dict_pre_hook(hook)
